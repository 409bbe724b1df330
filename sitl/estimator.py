"""EKF2's position and velocity estimate as PX4 SIH reports it: the truth plus a coloured error.

PX4 SITL never reports the simulator's truth: EKF2 fuses SIH's simulated IMU, GPS and baro, and
what reaches MAVLink (LOCAL_POSITION_NED, GLOBAL_POSITION_INT) wanders about the true state by
a few decimetres, slowly, and its velocity disagrees with the derivative of its position. The
position controller flies on this estimate too, so the true vehicle wanders as well. This module
is that error, for N vehicles at once (docs/sitl.md, "Estimator"); `--ideal` turns it off.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# EKF2's first global position, counted from the simulator's start. Measured on the wire with
# bench/fidelity.py: PX4 v1.16 SIH sends GLOBAL_POSITION_INT 3.4-3.9 s after `duss sitl --px4`
# is launched (3 runs), and `duss sitl` is up (first HEARTBEAT) 0.8-1.2 s after it is launched.
FIX_AFTER_S = 3.0
# ... and the commander's arming checks pass only after that: PX4 v1.16 SIH's SYS_STATUS
# pre-arm bit (and HEARTBEAT standby) came 1.7 s after its first GLOBAL_POSITION_INT in each of
# three boots measured on the GCS link (SYS_STATUS asked for at 10 Hz).
PREFLIGHT_SETTLE_S = 1.7


class EstimatorModel:
    """Per-axis error of EKF2's position/velocity estimate on SIH (fitted to v1.16, docs/sitl.md).

    Per axis of the local frame (north, east, down): ev' = w - k1 (ep - n),
    ep' = ev - k2 (ep - n), where ep = est - true position, ev = est - true velocity, w the
    coloured error the filter integrates (Gauss-Markov, drive_sigma m/s^2, drive_tau s: SIH's IMU
    noise EKF2 under-models), n the slow drift of the GNSS/baro measurement (drift_sigma m,
    drift_tau s). On top, the reported velocity carries a fast error of its own
    (Gauss-Markov, vel_noise_sigma m/s, vel_noise_tau s) that the position does not integrate:
    EKF2's velocity jitters at 0.2-5 Hz, its position much less. c = dp_est/dt - v_est =
    -k2 (ep - n) - that fast error is what the velocity estimate misses of the motion.

    drive_sigma and vel_noise_sigma are per axis of the vehicle's heading (forward, right,
    down), not north/east: SIH draws its IMU noise per body axis (sih.cpp, accelerometer 0.5 /
    1.7 / 1.4 m/s^2, gyro 0.14 / 0.07 / 0.03 rad/s), so EKF2's error is smaller along the nose.
    Hovering at heading 0, PX4's north velocity error changes at about 0.4 x the rate of its east
    one and jitters at 0.3 x; its vertical velocity jitters too.
    """

    def __init__(
        self,
        k1: tuple[float, float, float],
        k2: tuple[float, float, float],
        drive_sigma: tuple[float, float, float],
        drive_tau: tuple[float, float, float],
        drift_sigma: tuple[float, float, float],
        drift_tau: tuple[float, float, float],
        vel_noise_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0),
        vel_noise_tau: float = 0.3,
    ) -> None:
        self.k1, self.k2 = np.array(k1), np.array(k2)
        self.drive_sigma, self.drive_tau = np.array(drive_sigma), np.array(drive_tau)
        self.drift_sigma, self.drift_tau = np.array(drift_sigma), np.array(drift_tau)
        self.vel_noise_sigma, self.vel_noise_tau = np.array(vel_noise_sigma), vel_noise_tau

    def replace(self, **changes: Any) -> EstimatorModel:
        """This model with some of its fields changed (fitting it, tests)."""
        unknown = set(changes) - set(vars(self))
        if unknown:
            raise TypeError(f"EstimatorModel has no field {', '.join(sorted(unknown))}")
        now = {k: tuple(v) if isinstance(v, np.ndarray) else v for k, v in vars(self).items()}
        return EstimatorModel(**{**now, **changes})


PX4_SIH_ESTIMATOR = EstimatorModel(
    k1=(0.67, 0.67, 0.13),
    k2=(1.22, 1.22, 0.33),
    # forward, right, down: fitted per axis to PX4's hover at heading 0 (the structure function
    # of the error against SIH's ground truth, lags 0.1-20 s)
    drive_sigma=(0.09, 0.19, 0.085),
    drive_tau=(2.24, 2.24, 0.45),
    drift_sigma=(0.06, 0.06, 0.12),
    drift_tau=(60.0, 60.0, 60.0),
    vel_noise_sigma=(0.0075, 0.032, 0.025),
    vel_noise_tau=0.1,
)


class Estimator:
    """The estimate of N vehicles: est_pos/est_vel (N, 3) NED, truth plus EstimatorModel's error.

    model None: the ideal estimator (the truth, `--ideal`)."""

    def __init__(self, n: int, rng: np.random.Generator, model: EstimatorModel | None) -> None:
        self.n, self.rng, self.model = n, rng, model
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.ep, self.ev, self.drive, self.drift, self.vnoise = z3(), z3(), z3(), z3(), z3()
        if model is not None:  # the measurement drift has been going on since before boot
            self.drift = model.drift_sigma * rng.standard_normal((n, 3))
        self.est_pos, self.est_vel = z3(), z3()
        # d(est_pos)/dt: EKF2's vertical position derivative (z_deriv), which the position
        # controller flies on when it commands a vertical speed (position_control.py)
        self.pos_deriv = z3()

    def update(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        dt: float,
        yaw: np.ndarray | None = None,
    ) -> None:
        """Advance the error by dt; est = truth + error. yaw (N,): the heading the IMU's
        noise is drawn in (None: 0, forward = north)."""
        em = self.model
        if em is None:
            self.est_pos = pos.copy()
            self.est_vel = vel.copy()
            self.pos_deriv = self.est_vel
            return
        xi = self.rng.standard_normal((3, self.n, 3))
        a = np.exp(-dt / em.drive_tau)
        self.drive = a * self.drive + em.drive_sigma * np.sqrt(1.0 - a * a) * xi[0]
        a = np.exp(-dt / em.drift_tau)
        self.drift = a * self.drift + em.drift_sigma * np.sqrt(1.0 - a * a) * xi[1]
        r = self.ep - self.drift
        cy, sy = (None, None) if yaw is None else (np.cos(yaw), np.sin(yaw))
        push = _to_ned(self.drive, cy, sy)
        self.ev += (push - em.k1 * r) * dt
        dep = self.ev - em.k2 * r
        self.ep += dep * dt
        self.est_pos = pos + self.ep
        self.pos_deriv = vel + dep
        a = np.exp(-dt / em.vel_noise_tau)
        self.vnoise = a * self.vnoise + em.vel_noise_sigma * np.sqrt(1.0 - a * a) * xi[2]
        self.est_vel = vel + self.ev + _to_ned(self.vnoise, cy, sy)


def _to_ned(v: np.ndarray, cy: np.ndarray | None, sy: np.ndarray | None) -> np.ndarray:
    """(N, 3) forward/right/down at headings cos cy, sin sy -> north/east/down (a copy)."""
    if cy is None or sy is None:
        return v.copy()
    out = v.copy()
    out[:, 0] = cy * v[:, 0] - sy * v[:, 1]
    out[:, 1] = sy * v[:, 0] + cy * v[:, 1]
    return out
