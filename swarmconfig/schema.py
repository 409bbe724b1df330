"""Frozen dataclasses for the swarm config; the loader builds them, nobody mutates them."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from cvpf import CvpfParams
from duss.ports import PX4_PORTS

KINDS = ("sitl", "field")
FAILSAFE_ACTIONS = ("hold", "return", "land")
#: The GCS's swarm-link node id unless the YAML says otherwise (`gcs.id`): MAVLink's GCS system
#: id by convention. Agents take commands and GCS heartbeats from this id only.
DEFAULT_GCS_ID = 255
#: Node ids are the swarm link's 16-bit sender field (docs/swarmlink.md, wire format).
MAX_NODE_ID = 0xFFFF


@dataclass(frozen=True)
class Origin:
    """Origin of the swarm's shared ENU frame (WGS-84, altitude AMSL)."""

    lat: float = 47.397742
    lon: float = 8.545594
    alt: float = 488.0


@dataclass(frozen=True)
class VehicleConfig:
    id: int
    autopilot: str
    link_host: str
    link_port: int
    v_limit: float | None = None
    a_max: float | None = None

    @property
    def link_addr(self) -> tuple[str, int]:
        return (self.link_host, self.link_port)


@dataclass(frozen=True)
class LinkConfig:
    state_rate_hz: float = 10.0
    gcs_heartbeat_hz: float = 2.0
    multicast: str | None = None
    # Test/experiment impairment of the swarm link ("200-600ms", "10%", "ge"); None = clean.
    delay: str | None = None
    loss: str | None = None
    seed: int | None = None
    # What carries the sealed frames: "udp" (default, what field radios carry) or "zenoh"
    # (optional extra duss[zenoh]; docs/swarmlink.md). zenoh_mode peer | client | router;
    # zenoh_listen / zenoh_connect: comma-separated Zenoh endpoints (tcp/HOST:PORT) replacing
    # the defaults (peer: listen on the node's own link address, connect to every other node).
    transport: str = "udp"
    zenoh_mode: str = "peer"
    zenoh_listen: str | None = None
    zenoh_connect: str | None = None

    def zenoh_endpoints(self, which: str) -> list[str] | None:
        """zenoh_listen / zenoh_connect as a list; None = the defaults."""
        raw = self.zenoh_listen if which == "listen" else self.zenoh_connect
        return None if raw is None else [e.strip() for e in raw.split(",") if e.strip()]


@dataclass(frozen=True)
class FormationConfig:
    shape: str = "line"
    spacing: float = 8.0
    heading_deg: float = 0.0


@dataclass(frozen=True)
class AgentConfig:
    control_rate_hz: float = 20.0
    gcs_loss_hold_s: float = 3.0
    gcs_loss_land_s: float = 15.0
    loop_stall_s: float = 0.5
    neighbour_timeout_s: float = 1.5
    position_timeout_s: float = 1.0
    autopilot_timeout_s: float = 3.0
    battery_low: float = 0.20
    battery_action: str = "return"
    position_loss_action: str = "hold"
    log_dir: str = "runs"
    # Velocity-bias observer (agent/velocity_bias.py): bandwidth in rad/s (0 turns it off) and
    # the largest correction it may apply, m/s. Defaults derived in docs/cvpf.md, "Real PX4".
    velocity_bias_bw: float = 2.0
    velocity_bias_max: float = 1.0


@dataclass(frozen=True)
class SwarmConfig:
    name: str
    kind: str
    vehicles: tuple[VehicleConfig, ...]
    key_file: Path | None = None
    origin: Origin = field(default_factory=Origin)
    altitude: float = 10.0
    gcs_host: str = "127.0.0.1"
    gcs_port: int = PX4_PORTS.link_gcs
    gcs_id: int = DEFAULT_GCS_ID
    link: LinkConfig = field(default_factory=LinkConfig)
    cvpf: CvpfParams = field(default_factory=CvpfParams)
    formation: FormationConfig = field(default_factory=FormationConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    source: Path | None = None

    @property
    def gcs_addr(self) -> tuple[str, int]:
        return (self.gcs_host, self.gcs_port)

    @property
    def gcs_ids(self) -> frozenset[int]:
        """The node ids commands and GCS heartbeats are accepted from."""
        return frozenset({self.gcs_id})

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(v.id for v in self.vehicles)

    def vehicle(self, vid: int) -> VehicleConfig:
        for v in self.vehicles:
            if v.id == vid:
                return v
        from duss.errors import ConfigError

        raise ConfigError(
            f"vehicle id {vid} is not in swarm {self.name!r} (ids: {self.vehicle_ids})"
        )

    def roster(self) -> dict[int, tuple[str, int]]:
        """Swarm-link address of every vehicle, keyed by vehicle id."""
        return {v.id: v.link_addr for v in self.vehicles}

    def nodes(self) -> dict[int, tuple[str, int]]:
        """Swarm-link address of every node: the vehicles and the GCS."""
        return {**self.roster(), self.gcs_id: self.gcs_addr}

    def cvpf_for(self, vid: int) -> CvpfParams:
        """CVPF parameters of one vehicle, with its per-vehicle overrides (heterogeneous swarms)."""
        v = self.vehicle(vid)
        overrides = {
            k: val for k, val in (("v_limit", v.v_limit), ("a_max", v.a_max)) if val is not None
        }
        return self.cvpf.with_overrides(**overrides) if overrides else self.cvpf

    def with_link(self, **changes: object) -> SwarmConfig:
        return replace(self, link=replace(self.link, **changes))  # type: ignore[arg-type]
