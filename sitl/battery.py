"""PX4's battery simulator and battery status (SIM_BAT_*, BAT_*_THR, BAT1_N_CELLS).

Pure functions of the remaining charge (0..1): it drains over SIM_BAT_DRAIN s while armed down to
SIM_BAT_MIN_PCT, the warning level follows PX4's thresholds, and the battery messages report a
voltage and current made from it.
"""

from __future__ import annotations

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


def drained(remaining: float, dt: float, params: ParamLookup) -> float:
    """The charge after dt s armed: SIM_BAT_DRAIN s from full to empty, SIM_BAT_MIN_PCT floor."""
    floor = params["SIM_BAT_MIN_PCT"] / 100.0
    return max(floor, remaining - dt / max(params["SIM_BAT_DRAIN"], 1e-3))


def consumed_mah(dt: float) -> float:
    """mAh drawn in dt s at the hover current."""
    return HOVER_CURRENT_A * dt / 3.6


def warning_level(remaining: float, params: ParamLookup) -> int:
    """0 none, 1 below BAT_LOW_THR, 2 below BAT_CRIT_THR, 3 below BAT_EMERGEN_THR."""
    if remaining < params["BAT_EMERGEN_THR"]:
        return 3
    if remaining < params["BAT_CRIT_THR"]:
        return 2
    if remaining < params["BAT_LOW_THR"]:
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
