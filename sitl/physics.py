"""Vectorised multirotor simulation of every vehicle at once: what one PX4 SIH instance runs.

Each step runs, for all N vehicles in a handful of numpy operations (docs/sitl.md, "Physics"),
the same chain as PX4 SITL, each stage in the module named after PX4's:
- sitl.estimator: EKF2's estimate, truth plus a coloured error (off with `--ideal`);
- sitl.trajectory: flight_mode_manager's FlightTaskAuto (jerk-limited PositionSmoothing) in the
  automatic modes;
- sitl.position_control: mc_pos_control (takeoff ramp, position P, velocity PID, thrust), flown
  on the estimate as in PX4;
- here: the attitude and rate loops as lags of the thrust vector and a second-order yaw response,
  and SIH's rigid-body translation (thrust, gravity, linear drag SIH_KDV / SIH_MASS on the
  air-relative velocity, ground contact);
- sitl.land_detector: MulticopterLandDetector on the estimate.

Positions are local NED about each vehicle's own home. The commander writes per-vehicle setpoints
and limits into the arrays; NaN in a setpoint component means "not controlled" (the PX4 convention
for trajectory_setpoint).
"""

from __future__ import annotations

import math

import numpy as np

from sitl.estimator import PX4_SIH_ESTIMATOR, Estimator, EstimatorModel
from sitl.land_detector import LandDetector
from sitl.position_control import TKO_FLIGHT, TKO_RAMPUP, G, PositionControl, Takeoff, clip
from sitl.trajectory import PositionSmoothing

__all__ = ["PX4_SIH_ESTIMATOR", "EstimatorModel", "G", "Physics", "quaternion"]

DRAG = 1.0  # SIH_KDV / SIH_MASS (1 N/(m/s) on 1 kg), 1/s
TAU_TILT = 0.1  # s, each of the two lags from thrust-vector setpoint to thrust (attitude + rates)
TAU_MOTOR = 0.05  # s, SIH_T_TAU
TAU_YAWRATE = 0.37  # s, yaw rate response (MC_YAWRATE_P on SIH's yaw inertia)
SIH_HOVER = G / 20.0  # SIH: 1 kg on 4 x SIH_T_MAX 5 N hovers at 0.49
RANGE_LOST_AFTER_S = 0.4  # s on the ground under power until EKF2 drops the range (_range)


class Physics:
    """State and control of N vehicles; `step(dt)` advances all of them together."""

    def __init__(
        self,
        n: int,
        rng: np.random.Generator | None = None,
        estimator: EstimatorModel | None = PX4_SIH_ESTIMATOR,
    ) -> None:
        self.n = n
        self.rng = rng if rng is not None else np.random.default_rng(0)
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.pos, self.vel = z3(), z3()  # truth
        self.acc = z3()  # true acceleration of the last step
        self.thrust = z3()  # specific force of the propellers, NED, m/s^2 (what SIH applies)
        self._thrust_mid = z3()  # first of the two attitude lags
        self.estimator = Estimator(n, self.rng, estimator)
        self.control = PositionControl(n)
        self.takeoff = Takeoff(n)
        self.land_detector = LandDetector(n)
        self.yaw = np.zeros(n)
        self.yawspeed = np.zeros(n)
        self.roll = np.zeros(n)
        self.pitch = np.zeros(n)
        self.rollspeed = np.zeros(n)
        self.pitchspeed = np.zeros(n)
        self.thrust_on = np.zeros(n, dtype=bool)  # armed and spooled up (motors running)
        self.armed = np.zeros(n, dtype=bool)
        self.on_ground = np.ones(n, dtype=bool)  # physically resting on the ground
        # EKF2's dist_bottom_valid for SIH's range sensor: lost on the ground under power
        self.range_valid = np.ones(n, dtype=bool)
        self._grounded_since = np.full(n, np.inf)
        # trajectory setpoint (NaN = not controlled); in auto mode the flight task writes it
        self.sp_pos = np.full((n, 3), np.nan)
        self.sp_vel = np.full((n, 3), np.nan)
        self.sp_acc = np.full((n, 3), np.nan)
        self.sp_yaw = np.full(n, np.nan)
        self.sp_yawrate = np.full(n, np.nan)
        self.idle = np.ones(n, dtype=bool)  # WaypointType::idle: zero thrust requested
        # automatic modes: flight task toward target (NaN z: vertical velocity ff_vz)
        self.auto = np.zeros(n, dtype=bool)
        self.task = PositionSmoothing(n)
        self.target = np.full((n, 3), np.nan)
        self.ff_vz = np.zeros(n)
        self.takeoff_task = np.zeros(n, dtype=bool)  # WaypointType::takeoff
        self.yawrate_auto = np.full(n, math.radians(45.0))
        self._yaw_sp_auto = np.zeros(n)
        self._yaw_rate_ff = np.zeros(n)
        # attitude control (mc_att_control's yaw)
        self.yaw_p = np.full(n, 2.8)
        self.yawrate_max = np.full(n, math.radians(200.0))
        # environment
        self.wind_mean = np.zeros(3)
        self.gust_sigma = 0.0
        self.gust = np.zeros((n, 3))
        self.noise_sigma = 0.0  # --gps-noise: extra Gauss-Markov error on reported positions
        self.noise = np.zeros((n, 3))
        self.time = 0.0

    # ------------------------------------------------------------------ views
    @property
    def est_pos(self) -> np.ndarray:
        return self.estimator.est_pos

    @property
    def est_vel(self) -> np.ndarray:
        return self.estimator.est_vel

    @property
    def landed(self) -> np.ndarray:
        return self.land_detector.landed

    @property
    def maybe_landed(self) -> np.ndarray:
        return self.land_detector.maybe_landed

    @property
    def ground_contact(self) -> np.ndarray:
        return self.land_detector.ground_contact

    @property
    def thr_sp(self) -> np.ndarray:
        return self.control.thr_sp

    # ------------------------------------------------------------------ helpers
    def set_wind(self, speed: float, from_deg: float, gust: float = 0.0) -> None:
        """Steady wind blowing FROM from_deg (meteorological), plus gusts of std `gust` m/s."""
        d = math.radians(from_deg)
        self.wind_mean = np.array([-speed * math.cos(d), -speed * math.sin(d), 0.0])
        self.gust_sigma = float(gust)

    def reported_pos(self) -> np.ndarray:
        """Position as the estimator reports it (plus the optional --gps-noise error)."""
        return self.est_pos + self.noise if self.noise_sigma > 0 else self.est_pos

    def reset_vehicle(self, i: int) -> None:
        """Motors off, controller state cleared (boot, reboot)."""
        for a in (self.vel, self.thrust, self._thrust_mid):
            a[i] = 0.0
        self.control.reset(i)
        self.takeoff.reset(i)
        self.thrust_on[i] = False

    def start_task(self, i: int, on_ground: bool) -> None:
        """FlightTaskAuto::activate (from the last setpoint) or, on the ground, reActivate."""
        tr = self.task.traj
        if on_ground:
            tr.reset(i, np.zeros(3), np.array([0.0, 0.0, 0.7]), self.est_pos[i])
            return
        pos = np.where(np.isnan(self.sp_pos[i]), self.est_pos[i], self.sp_pos[i])
        vel = np.where(np.isnan(self.sp_vel[i]), self.est_vel[i], self.sp_vel[i])
        acc = np.where(np.isnan(self.sp_acc[i]), 0.0, self.sp_acc[i])
        tr.reset(i, acc, vel, pos)
        self._yaw_sp_auto[i] = self.sp_yaw[i] if not math.isnan(self.sp_yaw[i]) else self.yaw[i]

    # --------------------------------------------------------------------- step
    def step(self, dt: float) -> None:
        n = self.n
        if not self.armed.any() and self.on_ground.all() and not self.vel.any():
            self.estimator.update(self.pos, self.vel, dt, yaw=self.yaw)  # all parked
            self._range(self.on_ground)
            self._finish(dt)
            return
        if self.auto.any():
            self._flight_task(dt)
        self.takeoff.update(
            dt, self.armed, self.thrust_on, self._wants_takeoff(), self.idle, self.landed
        )
        tko = self.takeoff.state
        flying = tko == TKO_FLIGHT
        no_thrust = (tko < TKO_RAMPUP) | (flying & self.ground_contact) | self.idle
        thr = self.control.update(
            dt,
            self.sp_pos,
            self.sp_vel,
            self.sp_acc,
            self.est_pos,
            self.est_vel,
            self.estimator.pos_deriv[:, 2],
            self.takeoff,
            flying,
            no_thrust,
            self.thrust_on,
        )
        # ------------------------------------------------------------ attitude & motors
        cmd = np.where(self.thrust_on[:, None], thr * (G / SIH_HOVER), 0.0)
        k_tilt = dt / TAU_TILT
        k_mot = dt / TAU_MOTOR
        self._thrust_mid[:, :2] += k_tilt * (cmd[:, :2] - self._thrust_mid[:, :2])
        self.thrust[:, :2] += k_tilt * (self._thrust_mid[:, :2] - self.thrust[:, :2])
        self._thrust_mid[:, 2] = cmd[:, 2]
        self.thrust[:, 2] += k_mot * (cmd[:, 2] - self.thrust[:, 2])
        self._yaw(dt)
        # ------------------------------------------------------------------- dynamics
        if self.gust_sigma > 0:
            tau = 2.0
            self.gust += (-self.gust / tau) * dt + self.gust_sigma * math.sqrt(
                2.0 * dt / tau
            ) * self.rng.standard_normal((n, 3))
            self.gust[:, 2] *= 0.3
        wind = self.wind_mean + self.gust
        vel, pos = self.vel, self.pos
        a = self.thrust - DRAG * (vel - wind)  # specific force the accelerometer measures
        a[:, 2] += G
        vel += a * dt
        pos += vel * dt
        below = pos[:, 2] >= 0.0  # ground at z = 0 of the local frame
        pos[below, 2] = 0.0
        vel[below & (vel[:, 2] > 0.0), 2] = 0.0
        grounded = below & (a[:, 2] >= -1e-3)  # no net lift: the ground and friction hold it
        vel[grounded] = 0.0
        self.on_ground = grounded
        self._range(grounded)
        self.acc = np.where(grounded[:, None], 0.0, a)
        self.control.learn_hover(dt, flying & ~grounded, self.acc[:, 2])
        self.estimator.update(pos, vel, dt, self.yaw)
        # --------------------------------------------- attitude from the thrust direction
        th = self.thrust
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        a_fwd = cy * th[:, 0] + sy * th[:, 1]
        a_right = -sy * th[:, 0] + cy * th[:, 1]
        lift = np.maximum(-th[:, 2], 1e-3)
        # on the ground too while the motors run: SIH lets the vehicle tilt under the position
        # controller's demand (PX4's logs: 2-4.5 deg between touchdown and ground contact, then
        # level within 0.2 s at 26-47 deg/s, above LNDMC_ROT_MAX, which restarts maybe landed)
        on = self.thrust_on
        new_pitch = np.where(on, -np.arctan2(a_fwd, lift), 0.0)
        new_roll = np.where(on, np.arctan2(a_right, lift), 0.0)
        self.pitchspeed = (new_pitch - self.pitch) / dt
        self.rollspeed = (new_roll - self.roll) / dt
        self.pitch, self.roll = new_pitch, new_roll
        self._finish(dt)

    # ---------------------------------------------------------------- stages
    def _range(self, grounded: np.ndarray) -> None:
        """Whether EKF2 has a valid distance from SIH's range sensor (dist_bottom_valid).

        In PX4 v1.16 SIH's logs it goes invalid 0-1 s after touchdown (0.37 s on average over
        seven landings: bench/landing_fidelity.py, docs/sitl.md) and comes back once the motors
        idle, landed. Without it the landing leaves its crawl speed for MPC_LAND_SPEED and the
        land detector's stages take three times as long."""
        powered = grounded & self.armed & self.thrust_on & ~self.idle
        self._grounded_since = np.where(
            powered, np.minimum(self._grounded_since, self.time), np.inf
        )
        self.range_valid = self.time - self._grounded_since < RANGE_LOST_AFTER_S

    def _finish(self, dt: float) -> None:
        """End of a step: the --gps-noise error, the clock, the land detector."""
        self._step_noise(dt)
        self.time += dt
        thrust = np.where(self.thrust_on, np.sqrt((self.thr_sp**2).sum(axis=1)), 0.0)
        self.land_detector.update(
            self.time,
            self.armed,
            thrust,
            self.control.hover,
            self.sp_vel[:, 2],
            -self.pos[:, 2],
            self.range_valid,
            self.est_vel,
            self.estimator.pos_deriv[:, 2],
            np.hypot(self.rollspeed, self.pitchspeed),
        )

    def _wants_takeoff(self) -> np.ndarray:
        """FlightTask::_checkTakeoff on the smoothed setpoint (auto), or an offboard setpoint
        above the vehicle / climbing (mc_pos_control)."""
        auto = self.auto
        margin = np.where(auto, 0.2, 0.0)
        vlim = np.where(auto, -0.3, 0.0)
        want = self.sp_pos[:, 2] < self.est_pos[:, 2] - margin  # NaN compares False, quietly
        want |= self.sp_vel[:, 2] < vlim
        want |= (self.sp_acc[:, 2] < 0.0) & ~auto
        return want

    def _flight_task(self, dt: float) -> None:
        """FlightTaskAuto: smooth toward the target, write the trajectory setpoint."""
        task, auto = self.task, self.auto
        tr = task.traj
        task.step(self.target, self.ff_vz, self.est_pos, dt, auto & self.takeoff_task)
        sp_p = tr.x.copy()
        sp_p[:, 2] = np.where(np.isnan(self.target[:, 2]), np.nan, sp_p[:, 2])
        self.sp_pos = np.where(auto[:, None], sp_p, self.sp_pos)
        self.sp_vel = np.where(auto[:, None], tr.v, self.sp_vel)
        self.sp_acc = np.where(auto[:, None], tr.a, self.sp_acc)
        # yaw: PX4 limits the rate of the yaw setpoint to MPC_YAWRAUTO_MAX in auto modes
        want = np.where(np.isnan(self.sp_yaw), self._yaw_sp_auto, self.sp_yaw)
        dyaw = _wrap(want - self._yaw_sp_auto)
        step = clip(dyaw, -self.yawrate_auto * dt, self.yawrate_auto * dt)
        self._yaw_sp_auto = np.where(auto, _wrap(self._yaw_sp_auto + step), self._yaw_sp_auto)
        self._yaw_rate_ff = np.where(auto, step / dt, 0.0)

    def _yaw(self, dt: float) -> None:
        auto = self.auto
        yaw_sp = np.where(auto, self._yaw_sp_auto, self.sp_yaw)
        ff = np.where(
            auto, self._yaw_rate_ff, np.where(np.isnan(self.sp_yawrate), 0.0, self.sp_yawrate)
        )
        err = np.where(np.isnan(yaw_sp), 0.0, _wrap(yaw_sp - self.yaw))
        rate_sp = np.where(
            np.isnan(self.sp_yaw) & ~auto & ~np.isnan(self.sp_yawrate),
            self.sp_yawrate,
            self.yaw_p * err + ff,
        )
        rate_sp = clip(rate_sp, -self.yawrate_max, self.yawrate_max)
        live = self.thrust_on & ~self.on_ground
        rate = self.yawspeed + (dt / TAU_YAWRATE) * (rate_sp - self.yawspeed)
        self.yawspeed = np.where(live, rate, 0.0)
        self.yaw = _wrap(self.yaw + self.yawspeed * dt)

    def _step_noise(self, dt: float) -> None:
        """--gps-noise: Gauss-Markov (tau 3 s), applied only to what is reported."""
        if self.noise_sigma > 0:
            tau = 3.0
            self.noise += (-self.noise / tau) * dt + self.noise_sigma * math.sqrt(
                2.0 * dt / tau
            ) * self.rng.standard_normal((self.n, 3))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def quaternion(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z from ZYX Euler angles (the MAVLink convention)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=1,
    )
