"""Vectorised multirotor physics, estimator and PX4 position control for every vehicle at once.

Each step runs, for all N vehicles in a handful of numpy operations, what one PX4 SIH instance runs
per vehicle (docs/sitl.md, "Physics"):

- the estimate: position and velocity as EKF2 reports them on SIH's simulated GPS and baro, i.e.
  truth plus a coloured error (a second-order filter pulled towards a slowly drifting measurement
  error, and driven by what the accelerometer cannot see: the ground holding the vehicle up);
- the flight task of the automatic modes (sitl.trajectory: PX4's jerk-limited PositionSmoothing);
- mc_pos_control: the takeoff state machine (spool-up, MPC_TKO_RAMP_T ramp of the upward velocity
  limit), the position P loop, the velocity PID with PX4's anti-windup and tilt/thrust limits,
  producing a thrust vector, all on the *estimated* state as in PX4;
- the attitude and rate loops as lags of the thrust vector and a second-order yaw response;
- SIH's rigid-body translation: thrust, gravity, linear drag SIH_KDV / SIH_MASS on the air-relative
  velocity, ground contact.

Positions are local NED about each vehicle's own home. The commander writes per-vehicle setpoints
and limits into the arrays; NaN in a setpoint component means "not controlled" (the PX4 convention
for trajectory_setpoint).
"""

from __future__ import annotations

import math

import numpy as np

from sitl.trajectory import PositionSmoothing

G = 9.80665
DRAG = 1.0  # SIH_KDV / SIH_MASS (1 N/(m/s) on 1 kg), 1/s
TAU_TILT = 0.1  # s, each of the two lags from thrust-vector setpoint to thrust (attitude + rates)
TAU_MOTOR = 0.05  # s, SIH_T_TAU
TAU_YAWRATE = 0.37  # s, yaw rate response (MC_YAWRATE_P on SIH's yaw inertia)
VELD_LP_HZ = 5.0  # MPC_VELD_LP
HOVER_THRUST = 0.5  # MPC_THR_HOVER, where the hover thrust estimator starts
SIH_HOVER = G / 20.0  # SIH: 1 kg on 4 x SIH_T_MAX 5 N hovers at 0.49
TAU_HTE = 10.0  # s, hover thrust estimator (MPC_USE_HTE): slow, it learns the hover thrust
THR_MIN = 0.12  # MPC_THR_MIN
DESCENT_VZ_THRESHOLD = 0.1  # m/s: a trajectory setpoint descending faster counts as descent
# takeoff states (mc_pos_control Takeoff.hpp)
TKO_DISARMED, TKO_SPOOLUP, TKO_READY, TKO_RAMPUP, TKO_FLIGHT = range(5)


class EstimatorModel:
    """Per-axis error of EKF2's position/velocity estimate on SIH (fitted to v1.16, docs/sitl.md).

    Per axis (north, east, down): ev' = w - k1 (ep - n) + d,  ep' = ev - k2 (ep - n), where
    ep = est - true position, ev = est - true velocity, w the coloured error the filter integrates
    (Gauss-Markov, drive_sigma m/s^2, drive_tau s: SIH's IMU noise EKF2 under-models), n the slow
    drift of the GNSS/baro measurement (drift_sigma m, drift_tau s), d what the accelerometer
    misses (the stop at touchdown, a fraction touchdown_unseen of it). c = dp_est/dt - v_est =
    -k2 (ep - n) is what the velocity estimate misses of the motion.
    """

    def __init__(self, k1: tuple[float, float, float], k2: tuple[float, float, float],
                 drive_sigma: tuple[float, float, float], drive_tau: tuple[float, float, float],
                 drift_sigma: tuple[float, float, float], drift_tau: tuple[float, float, float],
                 touchdown_unseen: float = 1.0) -> None:
        self.k1, self.k2 = np.array(k1), np.array(k2)
        self.drive_sigma, self.drive_tau = np.array(drive_sigma), np.array(drive_tau)
        self.drift_sigma, self.drift_tau = np.array(drift_sigma), np.array(drift_tau)
        self.touchdown_unseen = touchdown_unseen


PX4_SIH_ESTIMATOR = EstimatorModel(
    k1=(0.67, 0.67, 0.13), k2=(1.22, 1.22, 0.33), drive_sigma=(0.11, 0.17, 0.095),
    drive_tau=(2.24, 2.24, 0.45), drift_sigma=(0.06, 0.06, 0.12), drift_tau=(60.0, 60.0, 60.0))


class Physics:
    """State and control of N vehicles; `step(dt)` advances all of them together."""

    def __init__(self, n: int, rng: np.random.Generator | None = None,
                 estimator: EstimatorModel | None = PX4_SIH_ESTIMATOR) -> None:
        self.n = n
        self.rng = rng if rng is not None else np.random.default_rng(0)
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.pos, self.vel = z3(), z3()  # truth
        self.acc = z3()  # true acceleration of the last step
        self.thrust = z3()  # specific force of the propellers, NED, m/s^2 (what SIH applies)
        self._thrust_mid = z3()  # first of the two attitude lags
        self.thr_sp = z3()  # mc_pos_control's thrust setpoint, normalised (hover = HOVER_THRUST)
        self.acc_cmd = z3()  # acceleration setpoint of the velocity controller (telemetry)
        self.integ = z3()  # velocity integrator (acceleration units, as PX4's _vel_int)
        self._veld = z3()  # low-passed derivative of the estimated velocity (the D term)
        self._vel_prev = z3()
        # estimate = truth + error
        self.estimator = estimator
        self.ep, self.ev, self.drive, self.drift = z3(), z3(), z3(), z3()
        if estimator is not None:  # the measurement drift has been going on since before boot
            self.drift = estimator.drift_sigma * self.rng.standard_normal((n, 3))
        self.est_pos, self.est_vel = z3(), z3()
        self.hover = np.full(n, HOVER_THRUST)  # hover thrust estimate
        self.yaw = np.zeros(n)
        self.yawspeed = np.zeros(n)
        self.roll = np.zeros(n)
        self.pitch = np.zeros(n)
        self.rollspeed = np.zeros(n)
        self.pitchspeed = np.zeros(n)
        self.thrust_on = np.zeros(n, dtype=bool)  # armed and spooled up (motors running)
        self.armed = np.zeros(n, dtype=bool)
        # land detector (MulticopterLandDetector): states and the time each condition started
        self.landed = np.ones(n, dtype=bool)
        self.maybe_landed = np.ones(n, dtype=bool)
        self.ground_contact = np.ones(n, dtype=bool)
        self._ld_since = np.zeros((3, n))
        self.lnd_z_vel_max = np.full(n, 0.25)
        self.lnd_xy_vel_max = np.full(n, 1.5)
        self.lnd_rot_max = np.full(n, math.radians(20.0))
        self.lnd_hold = np.full(n, 1.0 / 3.0)
        self.on_ground = np.ones(n, dtype=bool)  # physically resting on the ground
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
        # takeoff state machine
        self.tko_state = np.zeros(n, dtype=np.int8)
        self.tko_progress = np.zeros(n)
        self.tko_ramp_t = np.full(n, 3.0)
        # limits and gains, set by the commander from parameters and mode
        self.vmax_xy = np.full(n, 12.0)
        self.vmax_up = np.full(n, 3.0)  # position controller limits (constraints)
        self.vmax_dn = np.full(n, 1.5)
        self.z_vel_max_up = np.full(n, 3.0)  # MPC_Z_VEL_MAX_UP (takeoff ramp target cap)
        self.tilt_max = np.full(n, math.radians(45.0))
        self.tilt_lnd = np.full(n, math.radians(12.0))
        self.kp = np.tile([0.95, 0.95, 1.0], (n, 1))
        self.kv = np.tile([1.8, 1.8, 4.0], (n, 1))
        self.ki = np.tile([0.4, 0.4, 2.0], (n, 1))
        self.kd = np.tile([0.2, 0.2, 0.0], (n, 1))
        self.yaw_p = np.full(n, 2.8)
        self.yawrate_max = np.full(n, math.radians(200.0))
        # environment
        self.wind_mean = np.zeros(3)
        self.gust_sigma = 0.0
        self.gust = np.zeros((n, 3))
        self.noise_sigma = 0.0  # --gps-noise: extra Gauss-Markov error on reported positions
        self.noise = np.zeros((n, 3))
        self.time = 0.0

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
        for a in (self.vel, self.integ, self.thrust, self._thrust_mid, self.thr_sp, self.acc_cmd,
                  self._veld):
            a[i] = 0.0
        self.thrust_on[i] = False
        self.tko_state[i] = TKO_DISARMED
        self.hover[i] = HOVER_THRUST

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
            self._estimate(dt, np.zeros((n, 3)))  # every vehicle is parked
            self._step_noise(dt)
            self.time += dt
            self._land_detector()
            return
        est_pos, est_vel = self.est_pos, self.est_vel
        # ---------------------------------------------------- flight task (auto modes)
        if self.auto.any():
            self._flight_task(dt)
        # --------------------------------------------------------- takeoff handling
        self._takeoff(dt)
        flying = self.tko_state == TKO_FLIGHT
        no_thrust = (self.tko_state < TKO_RAMPUP) | (flying & self.ground_contact) | self.idle
        # velocity limits: the takeoff ramp raises the upward limit from -g/MPC_Z_VEL_P_ACC
        up = np.minimum(self.vmax_up, self.z_vel_max_up)
        ramp_init = -G / np.maximum(self.kv[:, 2], 0.01)
        ramping = self.tko_state == TKO_RAMPUP
        up = np.where(self.tko_state < TKO_RAMPUP, ramp_init,
                      np.where(ramping, ramp_init + self.tko_progress * (up - ramp_init), up))
        up = np.minimum(up, self.z_vel_max_up)
        down = np.maximum(self.vmax_dn, 0.0)
        # --------------------------------------------------- position control (P)
        sp_pos, sp_vel, sp_acc = self.sp_pos, self.sp_vel, self.sp_acc
        vsp_pos = self.kp * (sp_pos - est_pos)  # NaN where position is not controlled
        vsp = np.where(np.isnan(sp_vel), vsp_pos, sp_vel + np.nan_to_num(vsp_pos))
        # constrain xy, prioritising the position component over the feed-forward
        vpx = np.nan_to_num(vsp_pos[:, :2])
        vff = np.nan_to_num(vsp[:, :2]) - vpx
        vsp_xy = _constrain_xy(vpx, vff, self.vmax_xy)
        vsp[:, :2] = np.where(np.isnan(vsp[:, :2]), np.nan, vsp_xy)
        vsp[:, 2] = np.clip(vsp[:, 2], -up, down)
        # ------------------------------------------------ velocity control (PID)
        veld = (est_vel - self._vel_prev) / dt
        self._vel_prev = est_vel.copy()
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * VELD_LP_HZ))
        self._veld += alpha * (veld - self._veld)
        ev = vsp - est_vel
        acc_v = self.kv * ev + self.integ - self.kd * self._veld  # NaN where vsp is NaN
        acc = np.where(np.isnan(sp_acc), acc_v, np.where(np.isnan(acc_v), sp_acc, sp_acc + acc_v))
        acc = np.where(no_thrust[:, None], np.array([0.0, 0.0, 100.0]), acc)
        acc = np.nan_to_num(acc)  # uncontrolled axes: no demand (the failsafe of PX4 aside)
        self.acc_cmd = acc
        # acceleration -> thrust (MPC_ACC_DECOUPLE 1: attitude from horizontal demand and g)
        bz = np.empty((n, 3))
        bz[:, 0], bz[:, 1], bz[:, 2] = -acc[:, 0], -acc[:, 1], G
        bz /= np.linalg.norm(bz, axis=1)[:, None]
        tilt_lim = np.where(self.tko_state < TKO_FLIGHT, self.tilt_lnd, self.tilt_max)
        bz = _limit_tilt(bz, tilt_lim)
        hover = self.hover
        thr_z = acc[:, 2] * (hover / G) - hover
        collective = np.minimum(thr_z / bz[:, 2], -np.where(flying, THR_MIN, 0.0))
        thr = bz * collective[:, None]  # collective < 0: the thrust points up, along -body_z
        lim_min = np.where(flying, THR_MIN, 0.0)
        sat_low = thr[:, 2] >= -lim_min
        sat_high = thr[:, 2] <= -1.0
        thr[:, 2] = np.clip(thr[:, 2], -1.0, -lim_min)
        thr_xy_max = np.sqrt(np.maximum(1.0 - thr[:, 2] ** 2, 0.0))
        nxy = np.hypot(thr[:, 0], thr[:, 1])
        s = np.where(nxy > thr_xy_max, thr_xy_max / np.maximum(nxy, 1e-9), 1.0)
        thr[:, 0] *= s
        thr[:, 1] *= s
        self.thr_sp = thr
        # integrator: vertical anti-windup at the thrust limits, horizontal tracking ARW
        ev = np.nan_to_num(ev)
        ev[:, 2] = np.where((sat_low & (ev[:, 2] >= 0)) | (sat_high & (ev[:, 2] <= 0)), 0.0,
                            ev[:, 2])
        produced = thr[:, :2] * (G / hover)[:, None]
        want = acc[:, :2]
        lim_xy = np.where((want**2).sum(1, keepdims=True) > (produced**2).sum(1, keepdims=True),
                          produced, want)
        ev[:, :2] -= (2.0 / np.maximum(self.kv[:, :1], 1e-3)) * (want - lim_xy)
        self.integ += ev * self.ki * dt
        self.integ[:, 2] = np.clip(self.integ[:, 2], -G, G)
        reset = no_thrust[:, None] | ~self.thrust_on[:, None]
        self.integ = np.where(reset, 0.0, self.integ)
        # xy uncontrolled (no velocity or position setpoint): PX4 resets the xy integrator
        xy_free = np.isnan(vsp[:, 0]) | np.isnan(vsp[:, 1])
        self.integ[xy_free, :2] = 0.0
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
                2.0 * dt / tau) * self.rng.standard_normal((n, 3))
            self.gust[:, 2] *= 0.3
        wind = self.wind_mean + self.gust
        vel, pos = self.vel, self.pos
        felt = self.thrust - DRAG * (vel - wind)  # specific force the accelerometer measures
        a = felt.copy()
        a[:, 2] += G
        vel += a * dt
        pos += vel * dt
        v_impact = vel.copy()
        below = pos[:, 2] >= 0.0  # ground at z = 0 of the local frame
        pos[below, 2] = 0.0
        vel[below & (vel[:, 2] > 0.0), 2] = 0.0
        grounded = below & (a[:, 2] >= -1e-3)  # no net lift: the ground and friction hold it
        touchdown = grounded & ~self.on_ground
        unseen = np.zeros((n, 3))
        if touchdown.any() and self.estimator is not None:
            # SIH stops the vehicle within one step; EKF2 misses most of that impulse, so its
            # velocity keeps the speed of impact and decays only through the baro/GPS fusion
            unseen[touchdown] = v_impact[touchdown] / dt * self.estimator.touchdown_unseen
        vel[grounded] = 0.0
        self.on_ground = grounded
        self.acc = np.where(grounded[:, None], 0.0, a)
        # hover thrust estimator: the vertical thrust that would hold altitude, while flying
        airborne = flying & ~grounded
        if airborne.any():
            h_meas = -thr[:, 2] / np.maximum(1.0 - self.acc[:, 2] / G, 0.1)
            self.hover = np.where(airborne, self.hover + (dt / TAU_HTE) * (
                np.clip(h_meas, 0.1, 0.8) - self.hover), self.hover)
        self._estimate(dt, unseen)
        # --------------------------------------------- attitude from the thrust direction
        th = self.thrust
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        a_fwd = cy * th[:, 0] + sy * th[:, 1]
        a_right = -sy * th[:, 0] + cy * th[:, 1]
        lift = np.maximum(-th[:, 2], 1e-3)
        on = self.thrust_on & ~grounded
        new_pitch = np.where(on, -np.arctan2(a_fwd, lift), 0.0)
        new_roll = np.where(on, np.arctan2(a_right, lift), 0.0)
        self.pitchspeed = (new_pitch - self.pitch) / dt
        self.rollspeed = (new_roll - self.roll) / dt
        self.pitch, self.roll = new_pitch, new_roll
        self._step_noise(dt)
        self.time += dt
        self._land_detector()

    # ---------------------------------------------------------------- stages
    def _flight_task(self, dt: float) -> None:
        """FlightTaskAuto: smooth toward the target, write the trajectory setpoint."""
        task, auto = self.task, self.auto
        est_pos = self.est_pos
        tr = task.traj
        task.step(self.target, self.ff_vz, est_pos, dt, auto & self.takeoff_task)
        sp_p = tr.x.copy()
        sp_p[:, 2] = np.where(np.isnan(self.target[:, 2]), np.nan, sp_p[:, 2])
        self.sp_pos = np.where(auto[:, None], sp_p, self.sp_pos)
        self.sp_vel = np.where(auto[:, None], tr.v, self.sp_vel)
        self.sp_acc = np.where(auto[:, None], tr.a, self.sp_acc)
        # yaw: PX4 limits the rate of the yaw setpoint to MPC_YAWRAUTO_MAX in auto modes
        want = np.where(np.isnan(self.sp_yaw), self._yaw_sp_auto, self.sp_yaw)
        dyaw = _wrap(want - self._yaw_sp_auto)
        step = np.clip(dyaw, -self.yawrate_auto * dt, self.yawrate_auto * dt)
        self._yaw_sp_auto = np.where(auto, _wrap(self._yaw_sp_auto + step), self._yaw_sp_auto)
        self._yaw_rate_ff = np.where(auto, step / dt, 0.0)

    def _takeoff(self, dt: float) -> None:
        """mc_pos_control TakeoffHandling, vectorised."""
        st = self.tko_state
        # want takeoff: FlightTask::_checkTakeoff on the smoothed setpoint (auto), or an offboard
        # setpoint above the vehicle / climbing (mc_pos_control)
        auto = self.auto
        margin = np.where(auto, 0.2, 0.0)
        vlim = np.where(auto, -0.3, 0.0)
        with np.errstate(invalid="ignore"):
            want = self.sp_pos[:, 2] < self.est_pos[:, 2] - margin
            want |= self.sp_vel[:, 2] < vlim
            want |= (self.sp_acc[:, 2] < 0.0) & ~auto
        st = np.where(~self.armed, TKO_DISARMED, st)
        st = np.where((st == TKO_DISARMED) & self.armed, TKO_SPOOLUP, st)
        st = np.where((st == TKO_SPOOLUP) & self.thrust_on, TKO_READY, st)
        start = (st == TKO_READY) & want & ~self.idle
        self.tko_progress = np.where(start, 0.0, self.tko_progress)
        st = np.where(start, TKO_RAMPUP, st)
        ramp = st == TKO_RAMPUP
        self.tko_progress = np.where(ramp, self.tko_progress + dt / np.maximum(self.tko_ramp_t, dt),
                                     self.tko_progress)
        st = np.where(ramp & (self.tko_progress >= 1.0), TKO_FLIGHT, st)
        st = np.where((st == TKO_FLIGHT) & self.landed, TKO_READY, st)
        self.tko_state = st.astype(np.int8)

    def _land_detector(self) -> None:
        """MulticopterLandDetector on the estimate, every vehicle at once.

        Each stage must hold for LNDMC_TRIG_TIME / 3 (SIH's range sensor is valid near the
        ground). Ground contact: low thrust, a commanded descent, within 1 m of the ground (the
        range sensor), no vertical (LNDMC_Z_VEL_MAX) or horizontal (LNDMC_XY_VEL_MAX) movement in
        the *estimate*. Maybe landed: thrust at its minimum (the position controller cuts it once
        it sees ground contact) and no rotation. Landed: maybe landed held. Disarmed: landed.
        """
        now = self.time
        v = self.est_vel
        thr = np.where(self.thrust_on, np.sqrt((self.thr_sp**2).sum(axis=1)), 0.0)
        span = self.hover - THR_MIN
        widen = np.where(self.maybe_landed, 2.5, 1.0)
        vsp = self.sp_vel[:, 2]
        with np.errstate(invalid="ignore"):
            in_descend = vsp > DESCENT_VZ_THRESHOLD
        contact = ((thr <= THR_MIN + span * 0.6) & (in_descend | self.maybe_landed | self.landed)
                   & (-self.pos[:, 2] < 1.0)
                   & (np.abs(v[:, 2]) <= self.lnd_z_vel_max * widen)
                   & (np.hypot(v[:, 0], v[:, 1]) <= self.lnd_xy_vel_max))
        rot = np.hypot(self.rollspeed, self.pitchspeed)
        maybe = ((thr <= THR_MIN + span * 0.1) & self.ground_contact
                 & (rot <= self.lnd_rot_max * widen))
        since = self._ld_since
        out = []
        for k, cond in enumerate((contact, maybe, self.maybe_landed)):
            cond = cond | ~self.armed
            since[k] = np.where(cond, np.minimum(since[k], now), np.inf)
            out.append(cond & ((now - since[k] >= self.lnd_hold - 1e-9) | ~self.armed))
        self.ground_contact, self.maybe_landed, self.landed = out

    def _yaw(self, dt: float) -> None:
        auto = self.auto
        yaw_sp = np.where(auto, self._yaw_sp_auto, self.sp_yaw)
        ff = np.where(auto, getattr(self, "_yaw_rate_ff", 0.0),
                      np.where(np.isnan(self.sp_yawrate), 0.0, self.sp_yawrate))
        err = np.where(np.isnan(yaw_sp), 0.0, _wrap(yaw_sp - self.yaw))
        rate_sp = np.where(np.isnan(self.sp_yaw) & ~auto & ~np.isnan(self.sp_yawrate),
                           self.sp_yawrate, self.yaw_p * err + ff)
        rate_sp = np.clip(rate_sp, -self.yawrate_max, self.yawrate_max)
        live = self.thrust_on & ~self.on_ground
        rate = self.yawspeed + (dt / TAU_YAWRATE) * (rate_sp - self.yawspeed)
        self.yawspeed = np.where(live, rate, 0.0)
        self.yaw = _wrap(self.yaw + self.yawspeed * dt)

    def _estimate(self, dt: float, unseen: np.ndarray) -> None:
        """Advance the estimate error; est = truth + error (EstimatorModel)."""
        em = self.estimator
        if em is None:
            self.est_pos = self.pos.copy()
            self.est_vel = self.vel.copy()
            return
        xi = self.rng.standard_normal((2, self.n, 3))
        a = np.exp(-dt / em.drive_tau)
        self.drive = a * self.drive + em.drive_sigma * np.sqrt(1.0 - a * a) * xi[0]
        a = np.exp(-dt / em.drift_tau)
        self.drift = a * self.drift + em.drift_sigma * np.sqrt(1.0 - a * a) * xi[1]
        r = self.ep - self.drift
        self.ev += (self.drive + unseen - em.k1 * r) * dt
        self.ep += (self.ev - em.k2 * r) * dt
        self.est_pos = self.pos + self.ep
        self.est_vel = self.vel + self.ev

    def _step_noise(self, dt: float) -> None:
        """--gps-noise: Gauss-Markov (tau 3 s), applied only to what is reported."""
        if self.noise_sigma > 0:
            tau = 3.0
            self.noise += (-self.noise / tau) * dt + self.noise_sigma * math.sqrt(
                2.0 * dt / tau) * self.rng.standard_normal((self.n, 3))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: np.ndarray) -> np.ndarray:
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
            k = np.where(a > 1e-12, (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) /
                         (2 * np.maximum(a, 1e-12)), 0.0)
            out[rest] = v0[rest] + k[:, None] * v1[rest]
    return out


def _limit_tilt(bz: np.ndarray, max_angle: np.ndarray) -> np.ndarray:
    """ControlMath::limitTilt: rotate body z towards vertical until within max_angle."""
    cos_t = np.clip(bz[:, 2], -1.0, 1.0)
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


def quaternion(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z from ZYX Euler angles (the MAVLink convention)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)
