"""A multi-vehicle simulator that PX4 clients (MAVSDK, pymavlink, QGC) cannot tell from PX4 SITL.

Imports nothing of ours except duss.errors and duss.ports. See docs/sitl.md.
"""

from sitl.cli import build_parser, validated_config
from sitl.modes import LandedState, NavState, base_mode, custom_mode
from sitl.params import PARAM_DEFS, ParamStore, ParamType
from sitl.px4 import Px4Build
from sitl.world import DEFAULT_HOME, World, WorldConfig, layout_positions

__all__ = [
    "DEFAULT_HOME",
    "PARAM_DEFS",
    "LandedState",
    "NavState",
    "ParamStore",
    "ParamType",
    "Px4Build",
    "World",
    "WorldConfig",
    "base_mode",
    "build_parser",
    "custom_mode",
    "layout_positions",
    "validated_config",
]
