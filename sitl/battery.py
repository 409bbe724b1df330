"""PX4's battery simulator and battery status (SIM_BAT_*, BAT_*_THR, BAT1_N_CELLS).

Pure functions of the remaining charge (0..1): it drains over SIM_BAT_DRAIN s while armed down to
SIM_BAT_MIN_PCT, the warning level follows PX4's thresholds, and the battery messages report a
voltage and current made from it.
"""

from __future__ import annotations

from typing import NamedTuple

from sitl.params import ParamLookup

HOVER_CURRENT_A = 10.0
IDLE_CURRENT_A = 0.5

# battery_status.warning: 0 none, 1 low, 2 critical, 3 emergency. What PX4 v1.16 SIH says at
# each (STATUSTEXT, severity emergency; flown 23 Dec): nothing of its own at critical, where
# the failsafe's "entering Hold" is the news.
WARNING_TEXTS = {
    1: "Low battery",
    3: "Emergency battery level",
}


class Drain(NamedTuple):
    """The battery parameters every armed tick reads, taken once per parameter change (a
    hundred vehicles at 100 Hz read them 10,000 times a second)."""

    floor: float  # SIM_BAT_MIN_PCT as a fraction
    drain_s: float  # SIM_BAT_DRAIN, at least 1 ms
    emergency: float  # BAT_EMERGEN_THR
    critical: float  # BAT_CRIT_THR
    low: float  # BAT_LOW_THR

    @classmethod
    def of(cls, params: ParamLookup) -> Drain:
        return cls(
            params["SIM_BAT_MIN_PCT"] / 100.0,
            max(params["SIM_BAT_DRAIN"], 1e-3),
            params["BAT_EMERGEN_THR"],
            params["BAT_CRIT_THR"],
            params["BAT_LOW_THR"],
        )


def drained(remaining: float, dt: float, d: Drain) -> float:
    """The charge after dt s armed: SIM_BAT_DRAIN s from full to empty, SIM_BAT_MIN_PCT floor."""
    return max(d.floor, remaining - dt / d.drain_s)


def consumed_mah(dt: float) -> float:
    """mAh drawn in dt s at the hover current."""
    return HOVER_CURRENT_A * dt / 3.6


def warning_level(remaining: float, d: Drain) -> int:
    """0 none, 1 below BAT_LOW_THR, 2 below BAT_CRIT_THR, 3 below BAT_EMERGEN_THR."""
    if remaining < d.emergency:
        return 3
    if remaining < d.critical:
        return 2
    if remaining < d.low:
        return 1
    return 0


def cells(params: ParamLookup) -> int:
    """BAT1_N_CELLS, at least one."""
    return max(1, int(params["BAT1_N_CELLS"]))


def electrics(remaining: float, params: ParamLookup, armed: bool) -> tuple[float, float, float]:
    """Voltage (V), current (A) and remaining fraction as the battery messages report them."""
    volt = cells(params) * (3.6 + 0.6 * remaining)
    cur = HOVER_CURRENT_A if armed else IDLE_CURRENT_A
    return volt, cur, remaining
