"""PX4's jerk-limited setpoint smoothing for the automatic modes, for N vehicles at once.

PX4's FlightTaskAuto (flight_mode_manager) does not hand the navigator's waypoint to the position
controller: it feeds it through PositionSmoothing (lib/motion_planning), which turns "go to this
point" into a velocity target that can still stop at the point (computeMaxSpeedFromDistance, limited
by MPC_XY_CRUISE, MPC_ACC_HOR, MPC_JERK_AUTO and the vertical limits), and then through one
VelocitySmoothing per axis: a minimum-time jerk-limited profile (jerk, then constant acceleration,
then jerk back to zero) re-planned every cycle from the trajectory's own state and integrated by one
step. The three axes are stretched to the same duration (timeSynchronization) so the vehicle flies a
straight line, and the trajectory slows down when the vehicle lags behind it by up to MPC_XY_ERR_MAX.
The position controller then tracks the trajectory's position, with its velocity and acceleration
as feed-forward. This module is that pipeline on (N, 3) numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.params import ParamLookup

_EPS = 1.1920929e-07  # FLT_EPSILON, as PX4 compares in float


def max_speed_from_distance(
    jerk: np.ndarray, accel: np.ndarray, dist: np.ndarray, final_speed: np.ndarray | float = 0.0
) -> np.ndarray:
    """TrajMath computeMaxSpeedFromDistance: the speed from which `dist` still suffices to slow
    down to `final_speed` at `accel`, allowing 2*accel/jerk to build the deceleration up."""
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * dist - np.square(final_speed)
    return np.maximum(0.5 * (-b + np.sqrt(b * b - 4.0 * c)), final_speed)


def _sat_t1(a0: np.ndarray, j: np.ndarray, t1: np.ndarray, amax: np.ndarray) -> np.ndarray:
    acc_t1 = a0 + j * t1
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.where(acc_t1 > amax, (amax - a0) / j, t1)
        t1 = np.where(acc_t1 < -amax, (-amax - a0) / j, t1)
    return t1


class Smoother:
    """VelocitySmoothing for every axis of every vehicle: arrays of shape (N, 3)."""

    def __init__(self, n: int) -> None:
        self.a = np.zeros((n, 3))
        self.v = np.zeros((n, 3))
        self.x = np.zeros((n, 3))
        self.max_jerk = np.full((n, 3), 4.0)
        self.max_accel = np.full((n, 3), 3.0)
        self.max_vel = np.full((n, 3), 12.0)

    def reset(self, i: int, acc: np.ndarray, vel: np.ndarray, pos: np.ndarray) -> None:
        self.a[i] = acc
        self.v[i] = vel
        self.x[i] = pos

    def _durations(self, vel_sp: np.ndarray) -> tuple[np.ndarray, ...]:
        """updateDurations (minimum total time): T1, T2, T3 and the direction of each axis."""
        a0, v0, jmax = self.a, self.v, self.max_jerk
        vsp = np.clip(vel_sp, -self.max_vel, self.max_vel)
        v_zero_acc = v0 + 0.5 * a0 * np.abs(a0) / jmax  # velocity when a0 is jerked back to 0
        d = np.sign(vsp - v_zero_acc)
        d = np.where(d == 0, np.sign(a0), d)
        moving = d != 0
        j = np.where(moving, d * jmax, 1.0)  # 1.0: any non-zero value for idle axes
        dv = vsp - v0
        delta = 2.0 * a0 * a0 + 4.0 * j * dv
        sq = np.sqrt(np.maximum(delta, 0.0))
        t1p = (-a0 + 0.5 * sq) / j
        t1m = (-a0 - 0.5 * sq) / j
        t1 = np.where(
            (t1p >= 0) & (a0 / j + t1p >= 0),
            t1p,
            np.where((t1m >= 0) & (a0 / j + t1m >= 0), t1m, 0.0),
        )
        t1 = np.where(delta < 0, 0.0, t1)
        t1 = np.maximum(_sat_t1(a0, j, t1, self.max_accel), 0.0)
        t3 = np.maximum(a0 / j + t1, 0.0)
        den = a0 + j * t1
        with np.errstate(divide="ignore", invalid="ignore"):
            t2 = (
                -0.5 * t1 * t1 * j - t1 * t3 * j - t1 * a0 + 0.5 * t3 * t3 * j - t3 * a0 + dv
            ) / den
        t2 = np.where(np.abs(den) > _EPS, np.maximum(t2, 0.0), 0.0)
        zero = ~moving
        t1, t2, t3 = (np.where(zero, 0.0, t) for t in (t1, t2, t3))
        return t1, t2, t3, d, j, dv

    def step(self, vel_sp: np.ndarray, dt: float, stretch: np.ndarray) -> None:
        """Plan every axis toward vel_sp from its current state, synchronise the axes of each
        vehicle to the slowest one, and advance the plan by dt * stretch (stretch: (N,))."""
        t1, t2, t3, d, j, dv = self._durations(vel_sp)
        total = t1 + t2 + t3
        longest = total.max(axis=1, keepdims=True)
        sync = (total < longest) & (longest > _EPS) & (d != 0)
        if sync.any():
            a0 = self.a
            big_t = np.broadcast_to(longest, total.shape)
            aa = -j
            b = j * big_t - a0
            delta = big_t * big_t * j * j + 2.0 * big_t * a0 * j - a0 * a0 - 4.0 * j * dv
            sq = np.sqrt(np.maximum(delta, 0.0))
            t1p = np.maximum((-b + sq) / (2.0 * aa), 0.0)
            t1m = np.maximum((-b - sq) / (2.0 * aa), 0.0)
            t3p = a0 / j + t1p
            t3m = a0 / j + t1m
            s1 = np.where(
                (t3p >= 0) & (t1p + t3p <= big_t),
                t1p,
                np.where((t3m >= 0) & (t1m + t3m <= big_t), t1m, 0.0),
            )
            s1 = np.where(delta < 0, 0.0, s1)
            s1 = _sat_t1(a0, j, s1, self.max_accel)
            s3 = np.maximum(a0 / j + s1, 0.0)
            s2 = np.maximum(big_t - s1 - s3, 0.0)
            t1 = np.where(sync, s1, t1)
            t2 = np.where(sync, s2, t2)
            t3 = np.where(sync, s3, t3)
        # updateTraj: integrate the three phases over the elapsed time
        t = np.broadcast_to((dt * stretch)[:, None], total.shape)
        jd = np.where(d != 0, d * self.max_jerk, 0.0)
        a, v, x = self.a, self.v, self.x
        p = np.minimum(t, t1)
        x = x + v * p + 0.5 * a * p * p + jd * p * p * p / 6.0
        v = v + a * p + 0.5 * jd * p * p
        a = a + jd * p
        rem = t - p
        p = np.clip(rem, 0.0, t2)
        x = x + v * p + 0.5 * a * p * p
        v = v + a * p
        rem = rem - p
        p = np.clip(rem, 0.0, t3)
        x = x + v * p + 0.5 * a * p * p - jd * p * p * p / 6.0
        v = v + a * p - 0.5 * jd * p * p
        a = a - jd * p
        rem = rem - p
        tail = rem > 0
        x = x + np.where(tail, v * rem, 0.0)
        a = np.where(tail, 0.0, a)
        self.a, self.v, self.x = a, v, x


def clamp_norms(vel: np.ndarray, xy_max: np.ndarray, z_max: np.ndarray) -> np.ndarray:
    """clampToXYNorm then clampToZNorm (accuracy 0.5): scale the whole 3-D vector down."""
    xy = np.hypot(vel[:, 0], vel[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(xy > _EPS, xy_max / xy, 1.0)
    tiny = (xy_max < 0.5) & (xy < 0.5)
    s = np.minimum(s, 1.0)
    vel = vel.copy()
    vel[:, :2] *= s[:, None]
    vel[:, 2] *= np.where(tiny, 1.0, s)
    z = np.abs(vel[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.minimum(np.where(z > _EPS, z_max / z, 1.0), 1.0)
    tiny = (z_max < 0.5) & (z < 0.5)
    vel[:, 2] *= s
    vel[:, :2] *= np.where(tiny, 1.0, s)[:, None]
    return vel


class PositionSmoothing:
    """FlightTaskAuto + PositionSmoothing toward one target per vehicle.

    target (N, 3) NED; NaN z = vertical velocity mode (landing: `ff_vel_z` is the velocity target).
    Limits per vehicle (FlightTaskAuto::_updateTrajConstraints): cruise (MPC_XY_CRUISE), acc_xy
    (MPC_ACC_HOR), jerk (MPC_JERK_AUTO), vmax_xy (MPC_XY_VEL_MAX), upwards acc_up/vz_up
    (MPC_ACC_UP_MAX, MPC_Z_V_AUTO_UP) or, in a takeoff below MPC_LAND_ALT1, tko_acc/tko_speed
    (MPC_TKO_SPEED / MPC_TKO_RAMP_T, MPC_TKO_SPEED), downwards acc_dn/vz_dn; err_max MPC_XY_ERR_MAX.
    """

    def __init__(self, n: int) -> None:
        self.traj = Smoother(n)
        self.cruise = np.full(n, 5.0)
        self.acc_xy = np.full(n, 3.0)
        self.jerk = np.full(n, 4.0)
        self.vmax_xy = np.full(n, 12.0)
        self.acc_up = np.full(n, 4.0)
        self.acc_dn = np.full(n, 3.0)
        self.vz_up = np.full(n, 3.0)
        self.vz_dn = np.full(n, 1.5)
        self.tko_acc = np.full(n, 0.5)
        self.tko_speed = np.full(n, 1.5)
        self.land_alt1 = np.full(n, 10.0)
        self.err_max = np.full(n, 2.0)
        self.unsmoothed = np.zeros((n, 3))

    def configure(
        self,
        i: int,
        p: ParamLookup,
        cruise: float | None = None,
        up: float | None = None,
        down: float | None = None,
    ) -> None:
        """Limits of vehicle i from its parameters (FlightTaskAuto::_updateTrajConstraints);
        cruise/up/down: a DO_CHANGE_SPEED override of MPC_XY_CRUISE / MPC_Z_V_AUTO_UP / _DN."""
        self.cruise[i] = min(cruise or p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"])
        self.acc_xy[i] = p["MPC_ACC_HOR"]
        self.jerk[i] = p["MPC_JERK_AUTO"]
        self.vmax_xy[i] = p["MPC_XY_VEL_MAX"]
        self.vz_up[i] = min(up or p["MPC_Z_V_AUTO_UP"], p["MPC_Z_VEL_MAX_UP"])
        self.vz_dn[i] = min(down or p["MPC_Z_V_AUTO_DN"], p["MPC_Z_VEL_MAX_DN"])
        self.acc_up[i] = p["MPC_ACC_UP_MAX"]
        self.acc_dn[i] = p["MPC_ACC_DOWN_MAX"]
        self.tko_speed[i] = min(p["MPC_TKO_SPEED"], p["MPC_Z_VEL_MAX_UP"])
        ramp = p["MPC_TKO_RAMP_T"]
        self.tko_acc[i] = min(
            p["MPC_ACC_UP_MAX"], self.tko_speed[i] / ramp if ramp > 0 else math.inf
        )
        self.land_alt1[i] = max(p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"])
        self.err_max[i] = p["MPC_XY_ERR_MAX"]

    def step(
        self,
        target: np.ndarray,
        ff_vel_z: np.ndarray,
        pos: np.ndarray,
        dt: float,
        takeoff: np.ndarray,
    ) -> None:
        """One FlightTaskAuto cycle; `takeoff` (N,): takeoff waypoint below MPC_LAND_ALT1."""
        tr = self.traj
        up = self.unsmoothed[:, 2] < 0.0  # the constraints follow last cycle's direction
        tko = takeoff & up
        acc_z = np.where(
            up, np.where(tko, np.minimum(self.acc_up, self.tko_acc), self.acc_up), self.acc_dn
        )
        vmax_z = np.where(up, np.where(tko, self.tko_speed, self.vz_up), self.vz_dn)
        if tko.any():  # keep the altitude setpoint at the vehicle during the initial ramp
            tr.x[tko, 2] = pos[tko, 2]
        d = target - tr.x
        d = np.where(np.isnan(d), 0.0, d)
        z_mode = np.isnan(target[:, 2])
        dxy = np.hypot(d[:, 0], d[:, 1])
        dz = np.abs(d[:, 2])
        dist = np.sqrt(dxy * dxy + dz * dz)
        xy_speed = np.minimum(self.cruise, max_speed_from_distance(self.jerk, self.acc_xy, dxy))
        z_speed = np.minimum(vmax_z, max_speed_from_distance(self.jerk, acc_z, dz))
        # 3-D: one direction, scaled so that the slower of the two limits sets the speed
        with np.errstate(divide="ignore", invalid="ignore"):
            u3 = np.where(dist[:, None] > _EPS, d / dist[:, None], 0.0)
            u2 = np.where(dxy[:, None] > _EPS, d[:, :2] / dxy[:, None], 0.0)
        vel3 = clamp_norms(
            u3 * np.sqrt(xy_speed * xy_speed + z_speed * z_speed)[:, None], xy_speed, z_speed
        )
        vel = vel3
        vel[z_mode, :2] = (u2 * xy_speed[:, None])[z_mode]
        vel[z_mode, 2] = ff_vel_z[z_mode]
        self.unsmoothed = vel
        # the vertical limits depend on the direction of travel (set by the caller per axis)
        tr.max_accel[:, 0] = tr.max_accel[:, 1] = self.acc_xy
        tr.max_accel[:, 2] = acc_z
        tr.max_jerk[:] = self.jerk[:, None]
        tr.max_vel[:, 0] = tr.max_vel[:, 1] = self.vmax_xy
        tr.max_vel[:, 2] = np.maximum(vmax_z, np.abs(ff_vel_z) * z_mode)
        # slow the trajectory down while the vehicle lags behind it (not when it is ahead)
        lag = tr.x[:, :2] - pos[:, :2]
        err = np.hypot(lag[:, 0], lag[:, 1])
        ahead = (lag * tr.v[:, :2]).sum(axis=1) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            stretch = 1.0 - np.clip(err / self.err_max, 0.0, 1.0)
        stretch = np.where(ahead | (self.err_max <= _EPS), 1.0, stretch)
        tr.step(vel, dt, stretch)
