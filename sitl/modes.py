"""PX4 navigation states and their MAVLink encoding (px4_custom_mode.h, HEARTBEAT.hpp)."""

from __future__ import annotations

from enum import IntEnum


class NavState(IntEnum):
    """The subset of PX4 vehicle_status.nav_state the simulator flies (PX4 numbering)."""

    MANUAL = 0
    ALTCTL = 1
    POSCTL = 2
    AUTO_MISSION = 3
    AUTO_LOITER = 4
    AUTO_RTL = 5
    ACRO = 10
    DESCEND = 12
    TERMINATION = 13
    OFFBOARD = 14
    STAB = 15
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18


class LandedState(IntEnum):
    """MAV_LANDED_STATE as EXTENDED_SYS_STATE reports it."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# main mode, sub mode (px4_custom_mode.h)
_CUSTOM: dict[NavState, tuple[int, int]] = {
    NavState.MANUAL: (1, 0),
    NavState.ALTCTL: (2, 0),
    NavState.POSCTL: (3, 0),
    NavState.AUTO_MISSION: (4, 4),
    NavState.AUTO_LOITER: (4, 3),
    NavState.AUTO_RTL: (4, 5),
    NavState.ACRO: (5, 0),
    NavState.DESCEND: (4, 6),  # PX4 reports DESCEND as AUTO.LAND
    NavState.TERMINATION: (1, 0),  # PX4 reports termination as MANUAL
    NavState.OFFBOARD: (6, 0),
    NavState.STAB: (7, 0),
    NavState.AUTO_TAKEOFF: (4, 2),
    NavState.AUTO_LAND: (4, 6),
}

AUTO_STATES = frozenset(
    {
        NavState.AUTO_MISSION,
        NavState.AUTO_LOITER,
        NavState.AUTO_RTL,
        NavState.AUTO_TAKEOFF,
        NavState.AUTO_LAND,
        NavState.DESCEND,
    }
)
MANUAL_INPUT_STATES = frozenset(
    {NavState.MANUAL, NavState.ALTCTL, NavState.POSCTL, NavState.ACRO, NavState.STAB}
)

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


def custom_mode(state: NavState) -> int:
    """HEARTBEAT.custom_mode: (sub << 24) | (main << 16)."""
    main, sub = _CUSTOM[state]
    return (sub << 24) | (main << 16)


def base_mode(state: NavState, armed: bool) -> int:
    """HEARTBEAT.base_mode exactly as PX4 builds it (HEARTBEAT.hpp / commander)."""
    bm = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        bm |= MAV_MODE_FLAG_SAFETY_ARMED
    if state in MANUAL_INPUT_STATES:
        bm |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if state in (NavState.ALTCTL, NavState.POSCTL, NavState.STAB, NavState.OFFBOARD):
        bm |= MAV_MODE_FLAG_STABILIZE_ENABLED
    if state in AUTO_STATES:
        bm |= (
            MAV_MODE_FLAG_AUTO_ENABLED
            | MAV_MODE_FLAG_GUIDED_ENABLED
            | MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    return bm


def nav_state_from_set_mode(base: int, main: int, sub: int) -> NavState | None:
    """DO_SET_MODE params -> nav state as PX4's commander maps them; None = unsupported."""
    if base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if main == 4:
            return {
                0: NavState.AUTO_MISSION,
                2: NavState.AUTO_TAKEOFF,
                3: NavState.AUTO_LOITER,
                4: NavState.AUTO_MISSION,
                5: NavState.AUTO_RTL,
                6: NavState.AUTO_LAND,
            }.get(sub)
        return {
            1: NavState.MANUAL,
            2: NavState.ALTCTL,
            3: NavState.POSCTL,
            5: NavState.ACRO,
            6: NavState.OFFBOARD,
            7: NavState.STAB,
        }.get(main)
    if base & MAV_MODE_FLAG_AUTO_ENABLED:
        return NavState.AUTO_MISSION
    if base & MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base & MAV_MODE_FLAG_GUIDED_ENABLED:
            return NavState.POSCTL
        if base & MAV_MODE_FLAG_STABILIZE_ENABLED:
            return NavState.STAB
        return NavState.MANUAL
    return None


MODE_NAMES: dict[NavState, str] = {
    NavState.MANUAL: "Manual",
    NavState.ALTCTL: "Altitude",
    NavState.POSCTL: "Position",
    NavState.AUTO_MISSION: "Mission",
    NavState.AUTO_LOITER: "Hold",
    NavState.AUTO_RTL: "Return",
    NavState.ACRO: "Acro",
    NavState.DESCEND: "Descend",
    NavState.TERMINATION: "Termination",
    NavState.OFFBOARD: "Offboard",
    NavState.STAB: "Stabilized",
    NavState.AUTO_TAKEOFF: "Takeoff",
    NavState.AUTO_LAND: "Land",
}
