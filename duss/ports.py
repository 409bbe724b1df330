"""The PX4 SITL port layout, defined once for every room (simulator, config, stack, tests).

A leaf module like duss.errors: it imports nothing, so the rooms that may import nothing of
duss/ but its shared leaves (sitl, swarmconfig, swarmlink) may import it. It is a fact of the
PX4 wire (what PX4 SITL instance i binds and sends to), plus the two swarm-link ports of DUSS,
and lives here rather than in sitl/ because swarmconfig and the stack need it without loading
a simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Ports one private block spans (Ports.block): up to 98 vehicles in base .. base+399.
BLOCK_SIZE = 400


def stride(count: int) -> int:
    """The width of each per-vehicle range of a block for `count` vehicles (100 up to 98)."""
    return BLOCK_SIZE // 4 if count <= BLOCK_SIZE // 4 - 2 else 100 * -(-(count + 5) // 100)


def block_size(count: int) -> int:
    """How many ports `Ports.block(base, count)` spans (400 up to 98 vehicles; 200: 1,200)."""
    return 4 * stride(count)


@dataclass(frozen=True)
class Ports:
    """The PX4 SITL port layout, optionally shifted into a private block of BLOCK_SIZE ports.

    api_remote+i  : where vehicle i's onboard/API link sends (MAVSDK listens), PX4 14540+i
    api_local+i   : the simulator's API socket, PX4 14580+i
    gcs_local+i   : the simulator's GCS socket, PX4 18570+i
    gcs_remote    : where every GCS link sends (QGroundControl), PX4 14550
    link_gcs      : the swarm-link port of the GCS
    link_vehicle+i: the swarm-link port of agent i (i from 0)
    """

    api_remote: int = 14540
    api_local: int = 14580
    gcs_local: int = 18570
    gcs_remote: int = 14550
    link_gcs: int = 15550
    link_vehicle: int = 15560

    @classmethod
    def block(cls, base: int, count: int = 0) -> Ports:
        """A private block: up to 98 vehicles in base .. base+399 (the default); a larger
        `count` widens every per-vehicle range to the next multiple of 100 (block_size)."""
        s = stride(count)
        return cls(base, base + s, base + 2 * s, base + 3 * s, base + 3 * s + 1, base + 3 * s + 2)

    @property
    def base(self) -> int:
        return self.api_remote

    @property
    def spare(self) -> int:
        """First of a few ports (base+395..399 of a block) a test may use for its own sockets."""
        return self.api_remote + 395

    def firsts(self) -> tuple[int, ...]:
        """The first port of each range (a quick check that a block is free)."""
        return (self.api_remote, self.api_local, self.gcs_local, self.gcs_remote, self.link_gcs)


#: PX4's own layout (no shift).
PX4_PORTS = Ports()
#: Vehicles PX4's own layout holds before api_remote+i runs into api_local (40).
MAX_PX4_LAYOUT_VEHICLES = PX4_PORTS.api_local - PX4_PORTS.api_remote
#: Vehicles one block holds: swarm-link ports base+302 .. base+399 (98).
MAX_BLOCK_VEHICLES = BLOCK_SIZE - (Ports.block(0).link_vehicle - Ports.block(0).base)
