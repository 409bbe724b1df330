"""Column names and types of the flight log, shared by the writer and the reader.

The required names are those of docs/metrics.md (log format) and stay stable so that external
tools can score any flight; the standard extras are what DUSS agents add on top.
"""

from __future__ import annotations

REQUIRED_COLUMNS: tuple[str, ...] = (
    "t",
    "vehicle",
    "mode",
    "armed",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "cmd_vx",
    "cmd_vy",
    "cmd_vz",
    "slot_x",
    "slot_y",
    "formation",
    "neighbours",
)
"""Columns every scored log must have (docs/metrics.md), in file order."""

EXTRA_STANDARD_COLUMNS: tuple[str, ...] = (
    "state",
    "in_air",
    "battery",
    "target_x",
    "target_y",
    "loop_period",
    "missed_deadlines",
    "nbr_age_max",
    "spacing",
)

STANDARD_COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS + EXTRA_STANDARD_COLUMNS
"""Required columns followed by the standard DUSS extras: the fixed head of every DUSS log."""

EVENT_COLUMNS: tuple[str, ...] = ("t", "vehicle", "kind", "detail")
"""Columns of events.csv (formation changes, commands, failsafes, state transitions)."""

EVENT_KINDS: tuple[str, ...] = ("formation", "command", "failsafe", "state", "goto", "info")
"""Kinds the report understands; other kinds are kept but not interpreted."""

BOOL_COLUMNS: frozenset[str] = frozenset({"armed", "in_air"})
STRING_COLUMNS: frozenset[str] = frozenset({"mode", "formation", "neighbours", "state"})
INT_COLUMNS: frozenset[str] = frozenset({"vehicle", "missed_deadlines"})

TRUE_WORDS = frozenset({"1", "true", "t", "yes", "y", "on"})
FALSE_WORDS = frozenset({"0", "false", "f", "no", "n", "off"})


class FlightLogError(ValueError):
    """A log file cannot be written or read as asked; the message names the file and the problem."""
