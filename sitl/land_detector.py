"""PX4's MulticopterLandDetector (src/modules/land_detector) for N vehicles at once.

Three stages, each of which must hold for LNDMC_TRIG_TIME / 3 (SIH has a valid range sensor near
the ground): ground contact (low thrust, a commanded descent, within 1 m of the ground, no
vertical LNDMC_Z_VEL_MAX or horizontal LNDMC_XY_VEL_MAX movement in the *estimate*), maybe landed
(thrust at its minimum, which the position controller commands once it sees ground contact, and no
rotation beyond LNDMC_ROT_MAX), landed (maybe landed held). The commander disarms on landed.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.params import ParamLookup
from sitl.position_control import THR_MIN

DESCENT_VZ_THRESHOLD = 0.1  # m/s: a trajectory setpoint descending faster counts as descent


class LandDetector:
    """States (N,) bool: ground_contact, maybe_landed, landed; all start landed."""

    def __init__(self, n: int) -> None:
        self.landed = np.ones(n, dtype=bool)
        self.maybe_landed = np.ones(n, dtype=bool)
        self.ground_contact = np.ones(n, dtype=bool)
        self._since = np.zeros((3, n))  # when each stage's condition started to hold
        self.z_vel_max = np.full(n, 0.25)
        self.xy_vel_max = np.full(n, 1.5)
        self.rot_max = np.full(n, math.radians(20.0))
        self.hold = np.full(n, 1.0 / 3.0)

    def configure(self, i: int, p: ParamLookup) -> None:
        self.z_vel_max[i] = p["LNDMC_Z_VEL_MAX"]
        self.xy_vel_max[i] = p["LNDMC_XY_VEL_MAX"]
        self.rot_max[i] = math.radians(p["LNDMC_ROT_MAX"])
        self.hold[i] = p["LNDMC_TRIG_TIME"] / 3.0

    def set_landed(self, i: int) -> None:
        self.landed[i] = self.maybe_landed[i] = self.ground_contact[i] = True

    def update(
        self,
        now: float,
        armed: np.ndarray,
        thrust: np.ndarray,
        hover: np.ndarray,
        sp_vz: np.ndarray,
        height: np.ndarray,
        est_vel: np.ndarray,
        rot_rate: np.ndarray,
    ) -> None:
        """thrust: collective thrust setpoint (0 with the motors off); sp_vz: the trajectory's
        vertical velocity setpoint (NED, NaN if none); height: above the ground (range sensor)."""
        span = hover - THR_MIN
        widen = np.where(self.maybe_landed, 2.5, 1.0)
        v = est_vel
        in_descend = sp_vz > DESCENT_VZ_THRESHOLD  # NaN compares False, quietly
        contact = (
            (thrust <= THR_MIN + span * 0.6)
            & (in_descend | self.maybe_landed | self.landed)
            & (height < 1.0)
            & (np.abs(v[:, 2]) <= self.z_vel_max * widen)
            & (np.hypot(v[:, 0], v[:, 1]) <= self.xy_vel_max)
        )
        maybe = (
            (thrust <= THR_MIN + span * 0.1)
            & self.ground_contact
            & (rot_rate <= self.rot_max * widen)
        )
        since = self._since
        out = []
        for k, cond in enumerate((contact, maybe, self.maybe_landed)):
            cond = cond | ~armed
            since[k] = np.where(cond, np.minimum(since[k], now), np.inf)
            out.append(cond & ((now - since[k] >= self.hold - 1e-9) | ~armed))
        self.ground_contact, self.maybe_landed, self.landed = out
