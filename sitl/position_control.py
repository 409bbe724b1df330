"""PX4's multicopter position controller (mc_pos_control) for N vehicles at once.

Two pieces, after PX4's own (src/modules/mc_pos_control, docs/sitl.md "Position control"):
- `Takeoff` (TakeoffHandling): disarmed -> spool-up -> ready -> ramp-up -> flight. During the
  ramp (MPC_TKO_RAMP_T) the upward velocity limit rises from -g / MPC_Z_VEL_P_ACC (pushing down)
  to its normal value, so a vehicle leaves the ground smoothly whatever its setpoint.
- `PositionControl`: the position P loop (MPC_XY_P, MPC_Z_P) whose output plus the velocity
  feed-forward is limited to MPC_XY_VEL_MAX / the vertical limits (position part first); the
  velocity PID (MPC_*_VEL_P/I/D_ACC) in acceleration units with PX4's anti-windup; the
  acceleration -> thrust mapping with the hover thrust, MPC_TILTMAX_AIR/LND, MPC_THR_MIN and the
  horizontal thrust margin. It works on the *estimated* state, as PX4 does.
NaN in a setpoint component means "not controlled" (PX4's trajectory_setpoint convention).
"""

from __future__ import annotations

import math

import numpy as np

from sitl.params import ParamLookup

G = 9.80665
VELD_LP_HZ = 5.0  # MPC_VELD_LP
HOVER_THRUST = 0.5  # MPC_THR_HOVER, where the hover thrust estimator starts
TAU_HTE = 10.0  # s, hover thrust estimator (MPC_USE_HTE): slow, it learns the hover thrust
THR_MIN = 0.12  # MPC_THR_MIN
# takeoff states (mc_pos_control Takeoff.hpp)
TKO_DISARMED, TKO_SPOOLUP, TKO_READY, TKO_RAMPUP, TKO_FLIGHT = range(5)


class Takeoff:
    """TakeoffHandling of every vehicle: `state` (TKO_*), progress through the ramp."""

    def __init__(self, n: int) -> None:
        self.state = np.zeros(n, dtype=np.int8)
        self.progress = np.zeros(n)
        self.ramp_t = np.full(n, 3.0)  # MPC_TKO_RAMP_T

    def update(
        self,
        dt: float,
        armed: np.ndarray,
        spooled: np.ndarray,
        want: np.ndarray,
        idle: np.ndarray,
        landed: np.ndarray,
    ) -> None:
        """One cycle: `want` is the setpoint asking to leave the ground (takeoff requested)."""
        st = self.state
        st = np.where(~armed, TKO_DISARMED, st)
        st = np.where((st == TKO_DISARMED) & armed, TKO_SPOOLUP, st)
        st = np.where((st == TKO_SPOOLUP) & spooled, TKO_READY, st)
        start = (st == TKO_READY) & want & ~idle
        self.progress = np.where(start, 0.0, self.progress)
        st = np.where(start, TKO_RAMPUP, st)
        ramp = st == TKO_RAMPUP
        self.progress = np.where(
            ramp, self.progress + dt / np.maximum(self.ramp_t, dt), self.progress
        )
        st = np.where(ramp & (self.progress >= 1.0), TKO_FLIGHT, st)
        st = np.where((st == TKO_FLIGHT) & landed, TKO_READY, st)
        self.state = st.astype(np.int8)

    def up_limit(self, up: np.ndarray, kv_z: np.ndarray) -> np.ndarray:
        """updateRamp: the upward velocity limit while ramping (m/s, positive up)."""
        ramp_init = -G / np.maximum(kv_z, 0.01)
        st = self.state
        return np.where(
            st < TKO_RAMPUP,
            ramp_init,
            np.where(st == TKO_RAMPUP, ramp_init + self.progress * (up - ramp_init), up),
        )

    def reset(self, i: int) -> None:
        self.state[i] = TKO_DISARMED


class PositionControl:
    """PositionControl of every vehicle: gains, limits and the loop state, arrays over vehicles."""

    def __init__(self, n: int) -> None:
        self.n = n
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.thr_sp = z3()  # thrust setpoint, normalised NED (hover = self.hover)
        self.acc_sp = z3()  # acceleration setpoint of the velocity controller (telemetry)
        self.integ = z3()  # velocity integrator (acceleration units, as PX4's _vel_int)
        self._veld = z3()  # low-passed derivative of the estimated velocity (the D term)
        self._vel_prev = z3()
        self.hover = np.full(n, HOVER_THRUST)  # hover thrust estimate
        # limits (constraints) and gains, set from parameters by `configure`
        self.vmax_xy = np.full(n, 12.0)
        self.vmax_up = np.full(n, 3.0)
        self.vmax_dn = np.full(n, 1.5)
        self.z_vel_max_up = np.full(n, 3.0)  # MPC_Z_VEL_MAX_UP (caps the takeoff ramp's target)
        self.tilt_max = np.full(n, math.radians(45.0))
        self.tilt_lnd = np.full(n, math.radians(12.0))
        self.kp = np.tile([0.95, 0.95, 1.0], (n, 1))
        self.kv = np.tile([1.8, 1.8, 4.0], (n, 1))
        self.ki = np.tile([0.4, 0.4, 2.0], (n, 1))
        self.kd = np.tile([0.2, 0.2, 0.0], (n, 1))
        self.land_speed = np.full(n, 0.7)  # MPC_LAND_SPEED (the z_deriv blend below)

    def configure(self, i: int, p: ParamLookup, auto: bool) -> None:
        """Gains and limits of vehicle i from its parameters; `auto`: FlightTaskAuto's wider
        vertical constraints (1.2 x MPC_Z_V_AUTO_*) instead of MPC_Z_VEL_MAX_*."""
        self.vmax_xy[i] = p["MPC_XY_VEL_MAX"]
        self.z_vel_max_up[i] = p["MPC_Z_VEL_MAX_UP"]
        if auto:
            self.vmax_up[i] = max(p["MPC_Z_VEL_MAX_UP"], 1.2 * p["MPC_Z_V_AUTO_UP"])
            self.vmax_dn[i] = max(p["MPC_Z_VEL_MAX_DN"], 1.2 * p["MPC_Z_V_AUTO_DN"])
        else:
            self.vmax_up[i] = p["MPC_Z_VEL_MAX_UP"]
            self.vmax_dn[i] = p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max[i] = math.radians(p["MPC_TILTMAX_AIR"])
        self.tilt_lnd[i] = math.radians(min(p["MPC_TILTMAX_LND"], p["MPC_TILTMAX_AIR"]))
        self.kp[i] = (p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"])
        self.kv[i] = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"])
        self.ki[i] = (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"])
        self.kd[i] = (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"])
        self.land_speed[i] = min(p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"])

    def reset(self, i: int) -> None:
        for a in (self.integ, self.thr_sp, self.acc_sp, self._veld):
            a[i] = 0.0
        self.hover[i] = HOVER_THRUST

    def update(
        self,
        dt: float,
        sp_pos: np.ndarray,
        sp_vel: np.ndarray,
        sp_acc: np.ndarray,
        est_pos: np.ndarray,
        est_vel: np.ndarray,
        z_deriv: np.ndarray,
        takeoff: Takeoff,
        flying: np.ndarray,
        no_thrust: np.ndarray,
        motors: np.ndarray,
    ) -> np.ndarray:
        """One control cycle; returns the thrust setpoint (N, 3), normalised, NED.

        z_deriv (N,): the derivative of the height estimate; flying: takeoff done (the
        MPC_THR_MIN floor and the air tilt limit apply); no_thrust: vehicles asked for zero
        thrust (on the ground, idle); motors: spooled up."""
        n = self.n
        est_vel = self._vertical_state(sp_pos[:, 2], sp_vel[:, 2], est_vel, z_deriv)
        # vertical limits: the takeoff ramp raises the upward limit from -g/MPC_Z_VEL_P_ACC
        up = takeoff.up_limit(np.minimum(self.vmax_up, self.z_vel_max_up), self.kv[:, 2])
        up = np.minimum(up, self.z_vel_max_up)
        down = np.maximum(self.vmax_dn, 0.0)
        # position control (P)
        vsp_pos = self.kp * (sp_pos - est_pos)  # NaN where position is not controlled
        vsp = np.where(np.isnan(sp_vel), vsp_pos, sp_vel + nan_to_zero(vsp_pos))
        # constrain xy, prioritising the position component over the feed-forward
        vpx = nan_to_zero(vsp_pos[:, :2])
        vff = nan_to_zero(vsp[:, :2]) - vpx
        vsp_xy = constrain_xy(vpx, vff, self.vmax_xy)
        vsp[:, :2] = np.where(np.isnan(vsp[:, :2]), np.nan, vsp_xy)
        vsp[:, 2] = clip(vsp[:, 2], -up, down)
        # velocity control (PID)
        veld = (est_vel - self._vel_prev) / dt
        self._vel_prev = est_vel.copy()
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * VELD_LP_HZ))
        self._veld += alpha * (veld - self._veld)
        ev = vsp - est_vel
        acc_v = self.kv * ev + self.integ - self.kd * self._veld  # NaN where vsp is NaN
        acc = np.where(np.isnan(sp_acc), acc_v, np.where(np.isnan(acc_v), sp_acc, sp_acc + acc_v))
        acc = np.where(no_thrust[:, None], np.array([0.0, 0.0, 100.0]), acc)
        acc = nan_to_zero(acc)  # uncontrolled axes: no demand (the failsafe of PX4 aside)
        self.acc_sp = acc
        # acceleration -> thrust (MPC_ACC_DECOUPLE 1: attitude from horizontal demand and g)
        bz = np.empty((n, 3))
        bz[:, 0], bz[:, 1], bz[:, 2] = -acc[:, 0], -acc[:, 1], G
        bz /= np.sqrt((bz * bz).sum(axis=1))[:, None]
        bz = limit_tilt(bz, np.where(flying, self.tilt_max, self.tilt_lnd))
        hover = self.hover
        thr_z = acc[:, 2] * (hover / G) - hover
        collective = np.minimum(thr_z / bz[:, 2], -np.where(flying, THR_MIN, 0.0))
        thr = bz * collective[:, None]  # collective < 0: the thrust points up, along -body_z
        lim_min = np.where(flying, THR_MIN, 0.0)
        sat_low = thr[:, 2] >= -lim_min
        sat_high = thr[:, 2] <= -1.0
        thr[:, 2] = clip(thr[:, 2], -1.0, -lim_min)
        thr_xy_max = np.sqrt(np.maximum(1.0 - thr[:, 2] ** 2, 0.0))
        nxy = np.hypot(thr[:, 0], thr[:, 1])
        s = np.where(nxy > thr_xy_max, thr_xy_max / np.maximum(nxy, 1e-9), 1.0)
        thr[:, 0] *= s
        thr[:, 1] *= s
        self.thr_sp = thr
        # integrator: vertical anti-windup at the thrust limits, horizontal tracking ARW
        ev = nan_to_zero(ev)
        ev[:, 2] = np.where(
            (sat_low & (ev[:, 2] >= 0)) | (sat_high & (ev[:, 2] <= 0)), 0.0, ev[:, 2]
        )
        produced = thr[:, :2] * (G / hover)[:, None]
        want = acc[:, :2]
        lim_xy = np.where(
            (want**2).sum(1, keepdims=True) > (produced**2).sum(1, keepdims=True), produced, want
        )
        ev[:, :2] -= (2.0 / np.maximum(self.kv[:, :1], 1e-3)) * (want - lim_xy)
        self.integ += ev * self.ki * dt
        self.integ[:, 2] = clip(self.integ[:, 2], -G, G)
        reset = no_thrust[:, None] | ~motors[:, None]
        self.integ = np.where(reset, 0.0, self.integ)
        # xy uncontrolled (no velocity or position setpoint): PX4 resets the xy integrator
        xy_free = np.isnan(vsp[:, 0]) | np.isnan(vsp[:, 1])
        self.integ[xy_free, :2] = 0.0
        return thr

    def _vertical_state(
        self, sp_z: np.ndarray, sp_vz: np.ndarray, est_vel: np.ndarray, z_deriv: np.ndarray
    ) -> np.ndarray:
        """mc_pos_control: a vertical speed demanded with the height uncontrolled is flown on
        the height's derivative ("it has less bias" than EKF2's vz), blended in over
        0..MPC_LAND_SPEED so that it starts without a step."""
        use = np.isnan(sp_z) & np.isfinite(sp_vz) & (np.abs(sp_vz) > 1e-6)
        if not use.any():
            return est_vel
        w = np.where(use, np.minimum(np.abs(nan_to_zero(sp_vz)) / self.land_speed, 1.0), 0.0)
        vel = est_vel.copy()
        vel[:, 2] = w * z_deriv + (1.0 - w) * est_vel[:, 2]
        return vel

    def learn_hover(self, dt: float, airborne: np.ndarray, acc_z: np.ndarray) -> None:
        """Hover thrust estimator: the vertical thrust that would hold altitude, while flying.

        A new estimate changes how the controller scales its thrust, not the thrust: the
        vertical integrator takes up the difference, as PX4's PositionControl::updateHoverThrust
        does (a_sp' = (a_sp - g) Th / Th' + g, the difference added to _vel_int(2)). Without
        it, the estimate's drift toward the thrust of a steady climb (drag, which the estimator
        does not model) became extra thrust: the 3 m/s climb's thrust crept from 0.64 to 0.69
        over its 3 s, where PX4 v1.16 SIH's stays at 0.63 from 0.6 s on (ULog:
        vehicle_thrust_setpoint; hover_thrust_estimate 0.499 -> 0.505 meanwhile), and the
        ideal 10-90 % rise of the 2 and 3 m/s climbs was 0.63 / 0.73 s instead of 0.54 / 0.60."""
        if airborne.any():
            h_meas = -self.thr_sp[:, 2] / np.maximum(1.0 - acc_z / G, 0.1)
            new = np.where(
                airborne,
                self.hover + (dt / TAU_HTE) * (clip(h_meas, 0.1, 0.8) - self.hover),
                self.hover,
            )
            acc = self.acc_sp[:, 2]
            self.integ[:, 2] += np.where(airborne, (acc - G) * self.hover / new + G - acc, 0.0)
            self.hover = new


def clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """np.clip at half its cost on these small arrays (its argument handling dominates)."""
    return np.minimum(np.maximum(x, lo), hi)


def nan_to_zero(x: np.ndarray) -> np.ndarray:
    """NaN -> 0 (a copy). np.nan_to_num does the same here at ~10x the cost on these small
    arrays (35 us a call on this machine, six calls a tick); it also maps +-inf, which cannot
    occur: the receiver rejects setpoints that are not finite or beyond 1e6."""
    return np.where(np.isnan(x), 0.0, x)


def constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """ControlMath::constrainXY: v0 + v1 limited to vmax, v0 (the position part) first."""
    s = v0 + v1
    ns = np.hypot(s[:, 0], s[:, 1])
    n0 = np.hypot(v0[:, 0], v0[:, 1])
    out = s.copy()
    over = ns > vmax
    if not over.any():
        return out
    # v0 alone too long: scale it; else add as much of v1 as fits (solve |v0 + k v1| = vmax)
    big = over & (n0 >= vmax)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[big] = (v0[big] / n0[big, None]) * vmax[big, None]
        rest = over & ~big
        if rest.any():
            a = (v1[rest] ** 2).sum(1)
            b = 2.0 * (v0[rest] * v1[rest]).sum(1)
            c = (v0[rest] ** 2).sum(1) - vmax[rest] ** 2
            k = np.where(
                a > 1e-12,
                (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * np.maximum(a, 1e-12)),
                0.0,
            )
            out[rest] = v0[rest] + k[:, None] * v1[rest]
    return out


def limit_tilt(bz: np.ndarray, max_angle: np.ndarray) -> np.ndarray:
    """ControlMath::limitTilt: rotate body z towards vertical until within max_angle."""
    cos_t = clip(bz[:, 2], -1.0, 1.0)
    over = cos_t < np.cos(max_angle)
    if not over.any():
        return bz
    out = bz.copy()
    h = np.hypot(bz[over, 0], bz[over, 1])
    ang = max_angle[over]
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = np.where(h > 1e-9, bz[over, 0] / h, 0.0)
        uy = np.where(h > 1e-9, bz[over, 1] / h, 0.0)
    out[over, 0] = ux * np.sin(ang)
    out[over, 1] = uy * np.sin(ang)
    out[over, 2] = np.cos(ang)
    return out
