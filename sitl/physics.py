"""Vectorised multirotor point-mass physics for every vehicle at once (numpy, NED metres).

Each vehicle is a 3-D point mass under a PX4-like cascade: position error -> velocity setpoint
(P gain, speed limits, braking profile) -> acceleration setpoint (PI on velocity, which absorbs
drag and steady wind like PX4's velocity integrator) -> tilt, acceleration and jerk limits ->
thrust. Attitude is derived from the thrust direction; yaw tracks its setpoint at a limited rate.
Positions are local NED about each vehicle's own home (PX4's local origin). The commander sets
per-vehicle setpoints and limits in the arrays; NaN in a setpoint component means "not
controlled" (the PX4 convention for trajectory_setpoint).
"""

from __future__ import annotations

import math

import numpy as np

G = 9.80665
DRAG = 0.15  # 1/s, linear drag on air-relative velocity
KI_VEL = np.array([0.4, 0.4, 1.0])  # velocity integrator gains (1/s^2)
JERK_Z = 30.0  # m/s^3


class Physics:
    """State and control of N vehicles; `step(dt)` advances all of them together."""

    def __init__(self, n: int, rng: np.random.Generator | None = None) -> None:
        self.n = n
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))  # applied thrust acceleration minus gravity (NED)
        self.acc_cmd = np.zeros((n, 3))
        self.integ = np.zeros((n, 3))
        self.yaw = np.zeros(n)
        self.yawspeed = np.zeros(n)
        self.roll = np.zeros(n)
        self.pitch = np.zeros(n)
        self.rollspeed = np.zeros(n)
        self.pitchspeed = np.zeros(n)
        self.thrust_on = np.zeros(n, dtype=bool)  # motors producing lift
        self.on_ground = np.ones(n, dtype=bool)
        # setpoints (NaN = not controlled)
        self.sp_pos = np.full((n, 3), np.nan)
        self.sp_vel = np.full((n, 3), np.nan)
        self.sp_acc = np.full((n, 3), np.nan)
        self.sp_yaw = np.full(n, np.nan)
        self.sp_yawrate = np.full(n, np.nan)
        # limits, set by the commander from parameters and mode
        self.vmax_xy = np.full(n, 12.0)
        self.vmax_up = np.full(n, 3.0)
        self.vmax_dn = np.full(n, 1.5)
        self.acc_xy = np.full(n, 5.0)
        self.acc_up = np.full(n, 4.0)
        self.acc_dn = np.full(n, 3.0)
        self.jerk = np.full(n, 8.0)
        self.tilt_max = np.full(n, math.radians(45.0))
        self.kp_xy = np.full(n, 0.95)
        self.kp_z = np.full(n, 1.0)
        self.kv_xy = np.full(n, 1.8)
        self.kv_z = np.full(n, 4.0)
        self.yawrate_max = np.full(n, math.radians(45.0))
        # environment
        self.wind_mean = np.zeros(3)
        self.gust_sigma = 0.0
        self.gust = np.zeros((n, 3))
        self.noise_sigma = 0.0
        self.noise = np.zeros((n, 3))
        self.time = 0.0

    def set_wind(self, speed: float, from_deg: float, gust: float = 0.0) -> None:
        """Steady wind blowing FROM from_deg (meteorological), plus gusts of std `gust` m/s."""
        d = math.radians(from_deg)
        self.wind_mean = np.array([-speed * math.cos(d), -speed * math.sin(d), 0.0])
        self.gust_sigma = float(gust)

    def reported_pos(self) -> np.ndarray:
        """Position as the estimator reports it (truth plus GPS-like coloured noise)."""
        return self.pos + self.noise if self.noise_sigma > 0 else self.pos

    def step(self, dt: float) -> None:
        n = self.n
        if not self.thrust_on.any() and self.on_ground.all() and not self.vel.any():
            self._step_noise(dt)  # every vehicle is parked: nothing else can change
            self.time += dt
            return
        pos, vel = self.pos, self.vel
        # --- position -> velocity setpoint
        e = self.sp_pos - pos
        has_p = ~np.isnan(e)
        e0 = np.where(has_p, e, 0.0)
        ff = np.where(np.isnan(self.sp_vel), 0.0, self.sp_vel)
        # horizontal: P with a braking profile sqrt(2 a d) so that arrival is smooth
        dxy = np.hypot(e0[:, 0], e0[:, 1])
        brake = np.sqrt(2.0 * 0.5 * self.acc_xy * dxy)
        vmag = np.minimum(np.minimum(self.kp_xy * dxy, brake), self.vmax_xy)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(dxy > 1e-9, vmag / dxy, 0.0)
        vc = np.empty((n, 3))
        vc[:, 0] = e0[:, 0] * scale + ff[:, 0]
        vc[:, 1] = e0[:, 1] * scale + ff[:, 1]
        dz = e0[:, 2]
        vz_p = np.sign(dz) * np.minimum(self.kp_z * np.abs(dz),
                                         np.sqrt(2.0 * 0.5 * self.acc_dn * np.abs(dz)))
        vc[:, 2] = vz_p + ff[:, 2]
        # speed limits
        hxy = np.hypot(vc[:, 0], vc[:, 1])
        lim = np.where(hxy > self.vmax_xy, self.vmax_xy / np.maximum(hxy, 1e-9), 1.0)
        vc[:, 0] *= lim
        vc[:, 1] *= lim
        vc[:, 2] = np.clip(vc[:, 2], -self.vmax_up, self.vmax_dn)
        # --- velocity -> acceleration (PI)
        ev = vc - vel
        active = self.thrust_on & ~self.on_ground
        # conditional integration (anti-windup): only near the setpoint, as PX4 limits it
        self.integ += np.where(active[:, None] & (np.abs(ev) < 1.0), ev * KI_VEL * dt, 0.0)
        np.clip(self.integ, -3.0, 3.0, out=self.integ)
        ac = np.empty((n, 3))
        ac[:, 0] = self.kv_xy * ev[:, 0]
        ac[:, 1] = self.kv_xy * ev[:, 1]
        ac[:, 2] = self.kv_z * ev[:, 2]
        ac += self.integ
        ac = np.where(np.isnan(self.sp_acc), ac, self.sp_acc)  # offboard acceleration setpoints
        # tilt and acceleration limits
        axy_lim = np.minimum(self.acc_xy, G * np.tan(self.tilt_max))
        hac = np.hypot(ac[:, 0], ac[:, 1])
        s = np.where(hac > axy_lim, axy_lim / np.maximum(hac, 1e-9), 1.0)
        ac[:, 0] *= s
        ac[:, 1] *= s
        ac[:, 2] = np.clip(ac[:, 2], -self.acc_up, self.acc_dn)
        # jerk limit on the commanded acceleration
        jl = np.empty((n, 3))
        jl[:, 0] = jl[:, 1] = self.jerk * dt
        jl[:, 2] = JERK_Z * dt  # PX4 plans vertical braking itself; keep the vertical brisk
        ac = self.acc_cmd + np.clip(ac - self.acc_cmd, -jl, jl)
        ac = np.where(self.thrust_on[:, None], ac, 0.0)
        self.acc_cmd = ac
        # --- environment and integration
        if self.gust_sigma > 0:
            tau = 2.0
            self.gust += (-self.gust / tau) * dt + self.gust_sigma * math.sqrt(
                2.0 * dt / tau) * self.rng.standard_normal((n, 3))
            self.gust[:, 2] *= 0.3
        wind = self.wind_mean + self.gust
        drag = -DRAG * (vel - wind)
        acc = np.where(self.thrust_on[:, None], ac + drag, drag)
        acc[:, 2] += np.where(self.thrust_on, 0.0, G)
        vel += acc * dt
        pos += vel * dt
        # ground contact (z down; ground at z = 0 of the local frame)
        below = pos[:, 2] >= 0.0
        pos[below, 2] = 0.0
        vel[below & (vel[:, 2] > 0.0), 2] = 0.0
        grounded = below & (acc[:, 2] >= -1e-3)  # no net lift: friction holds it
        vel[grounded] = 0.0
        self.on_ground = grounded
        self.integ[grounded] = 0.0
        self.acc = acc
        # --- attitude from thrust direction, yaw tracking
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        a_fwd = cy * ac[:, 0] + sy * ac[:, 1]
        a_right = -sy * ac[:, 0] + cy * ac[:, 1]
        lift = G - ac[:, 2]
        new_pitch = np.where(self.on_ground, 0.0, -np.arctan2(a_fwd, lift))
        new_roll = np.where(self.on_ground, 0.0, np.arctan2(a_right, lift))
        self.pitchspeed = (new_pitch - self.pitch) / dt
        self.rollspeed = (new_roll - self.roll) / dt
        self.pitch, self.roll = new_pitch, new_roll
        yerr = np.where(np.isnan(self.sp_yaw), 0.0,
                        (self.sp_yaw - self.yaw + math.pi) % (2 * math.pi) - math.pi)
        rate = np.where(np.isnan(self.sp_yawrate), 2.0 * yerr, self.sp_yawrate)
        rate = np.clip(rate, -self.yawrate_max, self.yawrate_max)
        rate = np.where(self.thrust_on & ~self.on_ground, rate, 0.0)
        self.yawspeed = rate
        self.yaw = (self.yaw + rate * dt + math.pi) % (2 * math.pi) - math.pi
        self._step_noise(dt)
        self.time += dt

    def _step_noise(self, dt: float) -> None:
        """Position noise (Gauss-Markov, tau 3 s), applied only to what is reported."""
        if self.noise_sigma > 0:
            tau = 3.0
            self.noise += (-self.noise / tau) * dt + self.noise_sigma * math.sqrt(
                2.0 * dt / tau) * self.rng.standard_normal((self.n, 3))


def quaternion(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) w, x, y, z from ZYX Euler angles (the MAVLink convention)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)
