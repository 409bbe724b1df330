"""PX4's MulticopterLandDetector (src/modules/land_detector) for N vehicles at once.

Three stages, each of which must hold for LNDMC_TRIG_TIME / 3, three times that while the range
sensor's distance is invalid (PX4 lengthens them when a range sensor exists but gives no
distance; on SIH that is the case from about touchdown until the motors idle, so a landing
takes LNDMC_TRIG_TIME per stage): ground contact (low thrust, a commanded descent, close to the
ground, no vertical LNDMC_Z_VEL_MAX movement in the *estimate*'s vz or its height derivative, no
horizontal LNDMC_XY_VEL_MAX movement), maybe landed (thrust at its minimum, which the position
controller commands once it sees ground contact, and no rotation beyond LNDMC_ROT_MAX), landed
(maybe landed held). Once landed, the vertical speed and rotation limits widen 2.5 x. The
commander disarms on landed.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.params import ParamLookup
from sitl.position_control import THR_MIN

#: PX4's factor on every stage while the range sensor gives no valid distance.
RANGE_INVALID_FACTOR = 3.0
#: ground contact needs the valid range below this (m); without one the check is skipped
CLOSE_TO_GROUND_M = 1.0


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
        range_valid: np.ndarray,
        est_vel: np.ndarray,
        z_deriv: np.ndarray,
        rot_rate: np.ndarray,
    ) -> None:
        """thrust: collective thrust setpoint (0 with the motors off); sp_vz: the trajectory's
        vertical velocity setpoint (NED, NaN if none); height: above the ground, which the range
        sensor gives where range_valid; z_deriv: the height estimate's derivative (NED)."""
        span = hover - THR_MIN
        widen = np.where(self.landed, 2.5, 1.0)
        v = est_vel
        vz_max = self.z_vel_max * widen
        # PX4: trajectory vz >= 1.1 LNDMC_Z_VEL_MAX; NaN compares False, quietly
        in_descend = sp_vz >= 1.1 * self.z_vel_max
        still_z = (np.abs(v[:, 2]) < vz_max) | (np.abs(z_deriv) < vz_max)
        contact = (
            (thrust <= THR_MIN + span * 0.6)
            & (in_descend | self.maybe_landed | self.landed)
            & ((height < CLOSE_TO_GROUND_M) | ~range_valid)
            & still_z
            & (np.hypot(v[:, 0], v[:, 1]) <= self.xy_vel_max)
        )
        maybe = (
            (thrust <= THR_MIN + span * 0.1)
            & self.ground_contact
            & (rot_rate <= self.rot_max * widen)
        )
        hold = np.where(range_valid, self.hold, self.hold * RANGE_INVALID_FACTOR)
        since = self._since
        out = []
        for k, cond in enumerate((contact, maybe, self.maybe_landed)):
            cond = cond | ~armed
            since[k] = np.where(cond, np.minimum(since[k], now), np.inf)
            out.append(cond & ((now - since[k] >= hold - 1e-9) | ~armed))
        self.ground_contact, self.maybe_landed, self.landed = out
