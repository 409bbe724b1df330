"""Load, validate, generate and write swarm configs.

Errors are ConfigError with the key path (`agent.gcs_loss_hold_s: must be > 0`), so a wrong
config fails at start with one line that names the problem.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from cvpf import CvpfParamError, CvpfParams
from duss.errors import ConfigError
from duss.ports import PX4_PORTS
from swarmconfig.schema import (
    DEFAULT_GCS_ID,
    FAILSAFE_ACTIONS,
    KINDS,
    MAX_NODE_ID,
    AgentConfig,
    FormationConfig,
    LinkConfig,
    Origin,
    SwarmConfig,
    VehicleConfig,
)

T = TypeVar("T")

_TOP_KEYS = {
    "name",
    "kind",
    "key_file",
    "origin",
    "altitude",
    "gcs",
    "link",
    "cvpf",
    "formation",
    "agent",
    "vehicles",
}


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _coerce(value: Any, hint: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], path)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    return value


def _section(cls: type[T], raw: Any, path: str, **fixed: Any) -> T:
    """Build a flat dataclass from a mapping: unknown keys and wrong types are errors."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{path}: expected a mapping, got {type(raw).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(raw) - names - set(fixed))
    if unknown:
        raise ConfigError(
            f"{path}: unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(sorted(names))})"
        )
    kwargs = {k: _coerce(v, hints[k], f"{path}.{k}") for k, v in raw.items()}
    kwargs.update(fixed)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _positive(value: float, path: str) -> None:
    if not value > 0:
        raise ConfigError(f"{path}: must be > 0, got {value}")


def _validate_agent(a: AgentConfig) -> None:
    for name in (
        "control_rate_hz",
        "gcs_loss_hold_s",
        "gcs_loss_land_s",
        "loop_stall_s",
        "neighbour_timeout_s",
        "position_timeout_s",
        "autopilot_timeout_s",
    ):
        _positive(getattr(a, name), f"agent.{name}")
    for name in ("velocity_bias_bw", "velocity_bias_max"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"agent.{name}: must be a finite number >= 0, got {v}")
    if a.gcs_loss_land_s <= a.gcs_loss_hold_s:
        raise ConfigError("agent.gcs_loss_land_s: must be longer than agent.gcs_loss_hold_s")
    if not 0.0 <= a.battery_low < 1.0:
        raise ConfigError(f"agent.battery_low: must be a fraction in [0, 1), got {a.battery_low}")
    for name in ("battery_action", "position_loss_action"):
        if getattr(a, name) not in FAILSAFE_ACTIONS:
            raise ConfigError(f"agent.{name}: must be one of {', '.join(FAILSAFE_ACTIONS)}")


def _parse_cvpf(raw: Any, base_dir: Path | None) -> CvpfParams:
    if raw is None:
        return CvpfParams()
    if isinstance(raw, str):
        path = Path(raw)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        try:
            raw = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ConfigError(f"cvpf: cannot read {path}: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"cvpf: {path} is not valid YAML: {_one_line(exc)}") from None
        raw = raw or {}
    if not isinstance(raw, Mapping):
        raise ConfigError("cvpf: expected a file name or a mapping of CVPF parameters")
    try:
        return CvpfParams.from_mapping(raw)
    except CvpfParamError as exc:
        raise ConfigError(f"cvpf: {exc}") from None


def load_cvpf(path: str | Path) -> CvpfParams:
    """A CVPF parameter file (e.g. configs/cvpf-tuned.yaml); ConfigError naming the problem."""
    return _parse_cvpf(str(path), None)


def _parse_vehicles(raw: Any) -> tuple[VehicleConfig, ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError("vehicles: expected a non-empty list of vehicles")
    out: list[VehicleConfig] = []
    for i, item in enumerate(raw):
        path = f"vehicles[{i}]"
        if not isinstance(item, Mapping):
            raise ConfigError(f"{path}: expected a mapping")
        item = dict(item)
        link = item.pop("link", None)
        if not isinstance(link, Mapping) or set(link) - {"host", "port"} or "port" not in link:
            raise ConfigError(f"{path}.link: expected {{host: ..., port: ...}}")
        v = _section(
            VehicleConfig,
            item,
            path,
            link_host=_coerce(link.get("host", "127.0.0.1"), str, f"{path}.link.host"),
            link_port=_coerce(link["port"], int, f"{path}.link.port"),
        )
        if v.id < 1 or v.id > 250:
            raise ConfigError(f"{path}.id: must be 1..250, got {v.id}")
        if "://" not in v.autopilot:
            raise ConfigError(
                f"{path}.autopilot: {v.autopilot!r} is not a MAVSDK URL "
                "(udpin://127.0.0.1:14540, serial:///dev/ttyTHS1:921600, ...)"
            )
        for name in ("v_limit", "a_max"):
            val = getattr(v, name)
            if val is not None:
                _positive(val, f"{path}.{name}")
        out.append(v)
    ids = [v.id for v in out]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"vehicles: duplicate vehicle ids in {ids}")
    addrs = [v.link_addr for v in out]
    if len(set(addrs)) != len(addrs):
        raise ConfigError("vehicles: two vehicles share one swarm-link address")
    return tuple(out)


def parse_swarm(raw: Any, source: Path | None = None) -> SwarmConfig:
    """Validate a parsed YAML document into a SwarmConfig."""
    if not isinstance(raw, Mapping):
        raise ConfigError("swarm config: expected a mapping at the top level")
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(sorted(_TOP_KEYS))})"
        )
    for key in ("name", "kind", "vehicles"):
        if key not in raw:
            raise ConfigError(f"{key}: missing (required)")
    base_dir = source.parent if source is not None else None
    kind = _coerce(raw["kind"], str, "kind")
    if kind not in KINDS:
        raise ConfigError(f"kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    key_file = raw.get("key_file")
    key_path: Path | None = None
    if key_file is not None:
        key_path = Path(_coerce(key_file, str, "key_file")).expanduser()
        if not key_path.is_absolute() and base_dir is not None:
            key_path = base_dir / key_path
    gcs = raw.get("gcs") or {}
    if not isinstance(gcs, Mapping) or set(gcs) - {"host", "port", "id"}:
        raise ConfigError(
            "gcs: expected {host: ..., port: ..., id: ...} (id optional, default "
            f"{DEFAULT_GCS_ID})"
        )
    agent = _section(AgentConfig, raw.get("agent"), "agent")
    _validate_agent(agent)
    link = _section(LinkConfig, raw.get("link"), "link")
    _positive(link.state_rate_hz, "link.state_rate_hz")
    _positive(link.gcs_heartbeat_hz, "link.gcs_heartbeat_hz")
    if link.transport not in ("udp", "zenoh"):
        raise ConfigError(f"link.transport: {link.transport!r} is not udp or zenoh")
    if link.zenoh_mode not in ("peer", "client", "router"):
        raise ConfigError(f"link.zenoh_mode: {link.zenoh_mode!r} is not peer, client or router")
    if link.transport == "zenoh" and link.multicast:
        raise ConfigError("link.multicast is a UDP option; Zenoh does its own fan-out")
    formation = _section(FormationConfig, raw.get("formation"), "formation")
    _positive(formation.spacing, "formation.spacing")
    altitude = _coerce(raw.get("altitude", 10.0), float, "altitude")
    _positive(altitude, "altitude")
    cfg = SwarmConfig(
        name=_coerce(raw["name"], str, "name"),
        kind=kind,
        vehicles=_parse_vehicles(raw["vehicles"]),
        key_file=key_path,
        origin=_section(Origin, raw.get("origin"), "origin"),
        altitude=altitude,
        gcs_host=_coerce(gcs.get("host", "127.0.0.1"), str, "gcs.host"),
        gcs_port=_coerce(gcs.get("port", PX4_PORTS.link_gcs), int, "gcs.port"),
        gcs_id=_coerce(gcs.get("id", DEFAULT_GCS_ID), int, "gcs.id"),
        link=link,
        cvpf=_parse_cvpf(raw.get("cvpf"), base_dir),
        formation=formation,
        agent=agent,
        source=source,
    )
    if cfg.gcs_addr in cfg.roster().values():
        raise ConfigError("gcs: the GCS swarm-link address is also a vehicle's address")
    _validate_gcs_id(cfg.gcs_id, cfg.vehicle_ids)
    return cfg


def _validate_gcs_id(gcs_id: int, vehicle_ids: tuple[int, ...]) -> None:
    if not 1 <= gcs_id <= MAX_NODE_ID:
        raise ConfigError(f"gcs.id: must be a node id in 1..{MAX_NODE_ID}, got {gcs_id}")
    if gcs_id in vehicle_ids:
        raise ConfigError(
            f"gcs.id: {gcs_id} is also a vehicle id (commands are taken from the GCS id only)"
        )


def read_yaml(path: str | Path, what: str) -> Any:
    """The parsed YAML of a file, or a one-line ConfigError naming `what` it should have been."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {_one_line(exc)}") from None


def load_swarm(path: str | Path) -> SwarmConfig:
    path = Path(path)
    raw = read_yaml(path, "swarm config")
    try:
        return parse_swarm(raw, source=path.resolve())
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def to_mapping(cfg: SwarmConfig) -> dict[str, Any]:
    """The YAML document of a config; the CVPF block is written inline so the file stands alone."""
    return {
        "name": cfg.name,
        "kind": cfg.kind,
        "key_file": str(cfg.key_file) if cfg.key_file is not None else None,
        "origin": dataclasses.asdict(cfg.origin),
        "altitude": cfg.altitude,
        "gcs": {"host": cfg.gcs_host, "port": cfg.gcs_port, "id": cfg.gcs_id},
        "link": dataclasses.asdict(cfg.link),
        "cvpf": dict(cfg.cvpf.to_mapping()),
        "formation": dataclasses.asdict(cfg.formation),
        "agent": dataclasses.asdict(cfg.agent),
        "vehicles": [
            {
                "id": v.id,
                "autopilot": v.autopilot,
                "link": {"host": v.link_host, "port": v.link_port},
                **({"v_limit": v.v_limit} if v.v_limit is not None else {}),
                **({"a_max": v.a_max} if v.a_max is not None else {}),
            }
            for v in cfg.vehicles
        ],
    }


def dump_swarm(cfg: SwarmConfig, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(yaml.safe_dump(to_mapping(cfg), sort_keys=False))
    return path


def sitl_swarm(
    count: int,
    *,
    name: str | None = None,
    api_remote_base: int = PX4_PORTS.api_remote,
    link_gcs_port: int = PX4_PORTS.link_gcs,
    link_vehicle_base: int = PX4_PORTS.link_vehicle,
    origin: Origin | None = None,
    altitude: float = 10.0,
    formation: FormationConfig | None = None,
    cvpf: CvpfParams | None = None,
    link: LinkConfig | None = None,
    agent: AgentConfig | None = None,
    gcs_id: int = DEFAULT_GCS_ID,
    gcs_host: str = "127.0.0.1",
    vehicle_hosts: Sequence[str] | None = None,
) -> SwarmConfig:
    """The config of an N-vehicle SITL swarm in the PX4 SITL port layout.

    On loopback by default; `vehicle_hosts` (one address per vehicle) puts each agent on a host
    of its own (its swarm link and its MAVSDK listener on that address) and `gcs_host` the GCS.
    """
    if count < 1:
        raise ConfigError(f"count: must be >= 1, got {count}")
    hosts = list(vehicle_hosts) if vehicle_hosts is not None else ["127.0.0.1"] * count
    if len(hosts) != count:
        raise ConfigError(f"vehicle_hosts: {len(hosts)} addresses for {count} vehicles")
    vehicles = tuple(
        VehicleConfig(
            id=i + 1,
            autopilot=f"udpin://{hosts[i]}:{api_remote_base + i}",
            link_host=hosts[i],
            link_port=link_vehicle_base + i,
        )
        for i in range(count)
    )
    cfg = SwarmConfig(
        name=name or f"sitl-{count}",
        kind="sitl",
        vehicles=vehicles,
        origin=origin or Origin(),
        altitude=altitude,
        gcs_host=gcs_host,
        gcs_port=link_gcs_port,
        gcs_id=gcs_id,
        link=link or LinkConfig(),
        cvpf=cvpf or CvpfParams(),
        formation=formation or FormationConfig(),
        agent=agent or AgentConfig(),
    )
    _validate_agent(cfg.agent)
    _validate_gcs_id(cfg.gcs_id, cfg.vehicle_ids)
    return cfg
