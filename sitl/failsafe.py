"""PX4's failsafe reactions (commander/failsafe): which condition leads to which action.

Pure decisions from the parameters; the commander (sitl/vehicle.py) watches the conditions and
carries the action out. An action is a nav state to switch to, or one of `Kill`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum

from sitl.modes import NavState
from sitl.params import ParamLookup


class Kill(Enum):
    """The actions that are not a mode."""

    TERMINATE = "terminate"
    DISARM = "disarm"


Action = NavState | Kill | None

# COM_OBL_RC_ACT -> fallback nav state (failsafe.cpp fromOffboardLossActParam)
_OBL_FALLBACK = {
    0: NavState.POSCTL,
    1: NavState.ALTCTL,
    2: NavState.STAB,
    3: NavState.AUTO_RTL,
    4: NavState.AUTO_LAND,
    5: NavState.AUTO_LOITER,
}
# NAV_DLL_ACT -> action
_DLL_ACTION: dict[int, Action] = {
    1: NavState.AUTO_LOITER,
    2: NavState.AUTO_RTL,
    3: NavState.AUTO_LAND,
    5: Kill.TERMINATE,
    6: Kill.DISARM,
}
# GF_ACTION -> action (1, warning only: none)
_GF_ACTION: dict[int, Action] = {
    2: NavState.AUTO_LOITER,
    3: NavState.AUTO_RTL,
    4: Kill.TERMINATE,
    5: NavState.AUTO_LAND,
}


def offboard_loss_kill(params: ParamLookup) -> Kill | None:
    """COM_OBL_RC_ACT 6 terminates, 7 disarms; the others fall back to a mode."""
    return {6: Kill.TERMINATE, 7: Kill.DISARM}.get(int(params["COM_OBL_RC_ACT"]))


def offboard_fallback(params: ParamLookup) -> NavState:
    """The mode flown while the offboard signal is lost (COM_OBL_RC_ACT)."""
    return _OBL_FALLBACK.get(int(params["COM_OBL_RC_ACT"]), NavState.POSCTL)


def data_link_loss_action(params: ParamLookup) -> Action:
    """NAV_DLL_ACT: what losing the GCS heartbeat does."""
    return _DLL_ACTION.get(int(params["NAV_DLL_ACT"]))


def geofence_breached(pos: Sequence[float], home_ned: Sequence[float], params: ParamLookup) -> bool:
    """Farther than GF_MAX_HOR_DIST from home or higher than GF_MAX_VER_DIST above it (0 = off)."""
    gh, gv = params["GF_MAX_HOR_DIST"], params["GF_MAX_VER_DIST"]
    return (gh > 0 and math.hypot(pos[0] - home_ned[0], pos[1] - home_ned[1]) > gh) or (
        gv > 0 and home_ned[2] - pos[2] > gv
    )


def geofence_enabled(params: ParamLookup) -> bool:
    return params["GF_MAX_HOR_DIST"] > 0 or params["GF_MAX_VER_DIST"] > 0


def geofence_action(params: ParamLookup) -> Action:
    """GF_ACTION: what a breach does."""
    return _GF_ACTION.get(int(params["GF_ACTION"]))


def battery_action(level: int, params: ParamLookup) -> NavState | None:
    """COM_LOW_BAT_ACT at a new warning level (in the air): 2 lands at critical, 3 returns at
    critical and lands at emergency."""
    act = int(params["COM_LOW_BAT_ACT"])
    if act == 2 and level >= 2:
        return NavState.AUTO_LAND
    if act == 3 and level == 2:
        return NavState.AUTO_RTL
    if act == 3 and level == 3:
        return NavState.AUTO_LAND
    return None
