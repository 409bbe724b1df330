"""The swarm YAML: who is in the swarm, where to reach them, and how they fly.

Both the GCS and every agent read the same file, so it is its own room: a schema of frozen
dataclasses, validated at load with unknown keys rejected and every error naming its key path.
"""

from swarmconfig.loader import (
    dump_swarm,
    load_cvpf,
    load_swarm,
    parse_swarm,
    read_yaml,
    sitl_swarm,
)
from swarmconfig.schema import (
    DEFAULT_GCS_ID,
    AgentConfig,
    FormationConfig,
    LinkConfig,
    Origin,
    SwarmConfig,
    VehicleConfig,
)

__all__ = [
    "DEFAULT_GCS_ID",
    "AgentConfig",
    "FormationConfig",
    "LinkConfig",
    "Origin",
    "SwarmConfig",
    "VehicleConfig",
    "dump_swarm",
    "load_cvpf",
    "load_swarm",
    "parse_swarm",
    "read_yaml",
    "sitl_swarm",
]
