"""The processes of a simulated flight, started one way for the demo, the benchmarks and the tests.

A stack is `duss sitl` (or real PX4 SITL through `duss sitl --px4`) plus one `duss agent` per
vehicle, each a real process on loopback exactly as in the field, all children of one
ProcessGroup so that they are reaped however the caller exits.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TypedDict

from duss.errors import DussError
from duss.launch import Child, ProcessGroup, duss_command, in_netns
from duss.ports import Ports
from swarmconfig import SwarmConfig


class SwarmPorts(TypedDict):
    """`sitl_swarm`'s port arguments (see `swarm_ports`)."""

    api_remote_base: int
    link_gcs_port: int
    link_vehicle_base: int


def swarm_ports(ports: Ports) -> SwarmPorts:
    """The swarm config's ports in the block `ports`: `sitl_swarm(n, **swarm_ports(ports))`
    puts the autopilot links and the swarm links where `sitl_argv(ports, ...)` serves them."""
    return SwarmPorts(
        api_remote_base=ports.api_remote,
        link_gcs_port=ports.link_gcs,
        link_vehicle_base=ports.link_vehicle,
    )


class WorldPorts(TypedDict):
    """An in-process `sitl.WorldConfig`'s port arguments (see `world_ports`)."""

    api_remote_base: int
    api_local_base: int
    gcs_local_base: int
    gcs_port: int


def world_ports(ports: Ports) -> WorldPorts:
    """An in-process simulator's ports in the block `ports`, where `sitl_argv(ports, ...)`
    puts a simulator process's: `WorldConfig(count=n, **world_ports(ports))`."""
    return WorldPorts(
        api_remote_base=ports.api_remote,
        api_local_base=ports.api_local,
        gcs_local_base=ports.gcs_local,
        gcs_port=ports.gcs_remote,
    )


def sitl_argv(
    ports: Ports,
    count: int,
    *,
    home: Sequence[float] | None = None,
    spacing: float | None = None,
    first_id: int | None = None,
    options: Sequence[str] = (),
) -> list[str]:
    """`duss sitl` for `count` vehicles (ids from `first_id`) on the port block `ports`, homes
    laid out `spacing` m apart from `home` (lat, lon, alt); `options` follow as given."""
    argv = ["sitl", "--count", str(count)]
    if first_id is not None:
        argv += ["--first-id", str(first_id)]
    if spacing is not None:
        argv += ["--spacing", str(spacing)]
    if home is not None:
        argv += ["--home", ",".join(map(str, home))]
    for name, port in world_ports(ports).items():  # the flag of each WorldConfig field
        argv += [f"--{name.replace('_', '-')}", str(port)]
    return duss_command(*argv, *options)


def sim_argv(
    cfg: SwarmConfig,
    ports: Ports,
    *,
    spacing: float = 5.0,
    layout: str = "line",
    wind: str | None = None,
    gps_noise: float | None = None,
    px4: str | Path | None = None,
    work_dir: str | Path | None = None,
    status_interval: float | None = None,
    mavlink_gcs: bool = True,
    params: Mapping[str, float] | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """`duss sitl` for the vehicles of `cfg`, homes laid out around the swarm origin.

    With `px4`, `work_dir` is where the PX4 instances keep their files and ULogs (a run
    directory's `px4/`); without it `duss sitl --px4` makes a temporary one. `mavlink_gcs`
    False leaves out the MAVLink GCS links (either backend: PX4 then starts no GCS instance).
    `params`: PX4 parameter defaults of every vehicle (`--param`), on either backend.
    """
    o = cfg.origin
    options = ["--layout", layout]
    if wind:
        options.append(f"--wind={wind}")  # "=" so that a value starting with "-" stays a value
    if gps_noise:
        options.append(f"--gps-noise={gps_noise}")
    if px4 is not None:
        options += ["--px4", str(px4)]
        if work_dir is not None:
            options += ["--work-dir", str(work_dir)]
    if status_interval is not None:
        options += ["--status-interval", str(status_interval)]
    if not mavlink_gcs:
        options.append("--no-gcs-link")
    for name, value in (params or {}).items():
        options += ["--param", f"{name}={value!r}"]
    home = (o.lat, o.lon, o.alt)
    n = len(cfg.vehicles)
    return sitl_argv(ports, n, home=home, spacing=spacing, options=[*options, *extra])


def mission_argv(
    mission: Path,
    cfg_path: Path,
    run_dir: Path | None = None,
    epoch: float | None = None,
    options: Sequence[str] = (),
) -> list[str]:
    """`duss mission run` of the mission file on the swarm of `cfg_path`, logging into
    `run_dir` with the stack's `epoch` (the agents' clock origin) when given."""
    argv = ["mission", "run", str(mission), "--config", str(cfg_path)]
    if run_dir is not None:
        argv += ["--run-dir", str(run_dir)]
    if epoch is not None:
        argv += ["--epoch", repr(epoch)]
    return duss_command(*argv, *options)


def agent_argv(
    cfg_path: Path,
    vid: int | Sequence[int],
    run_dir: Path,
    epoch: float,
    connect_timeout: float | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """`duss agent` for one vehicle, or an agent host for several (a sequence of ids)."""
    ids = str(vid) if isinstance(vid, int) else id_spec(vid)
    argv = [
        "agent",
        "--config",
        str(cfg_path),
        "--id",
        ids,
        "--run-dir",
        str(run_dir),
        "--epoch",
        repr(epoch),
        *extra,
    ]
    if connect_timeout is not None:
        argv += ["--connect-timeout", str(connect_timeout)]
    return duss_command(*argv)


def id_spec(vids: Iterable[int]) -> str:
    """Vehicle ids as `duss agent --id` takes them: [1, 2, 3, 7] -> '1-3,7'."""
    out: list[str] = []
    ids = sorted(set(vids))
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(out)


#: Vehicles per agent host the demo and the benchmarks use: four hosts for 100 vehicles keep
#: each event loop idle often enough for MAVSDK's callback threads to get the GIL. Hosts of 50
#: cost less and flew a clean link well, but at 30 % loss 18 of 100 vehicles went stale at the
#: GCS (docs/scale.md, 22 Dec).
DEFAULT_HOST_SIZE = 25


#: Up to this many vehicles a stack's simulator keeps PX4's MAVLink GCS links (to
#: QGroundControl's port, 14550 on PX4's ports); beyond, it leaves them out unless asked
#: (`--mavlink-gcs`). A DUSS flight's ground station is on the swarm link and nothing reads
#: those links, but each vehicle's streams ~220 messages a second to it (PX4 SITL's 50 Hz
#: position and attitude): at 100 vehicles in flight, 1.45 ms of the simulator's 4.5 ms tick
#: (docs/scale.md). The same count as the demo's change to agent hosts.
MAVLINK_GCS_UP_TO = 20


def mavlink_gcs_default(count: int) -> bool:
    """Whether a stack of `count` vehicles keeps the simulator's MAVLink GCS links."""
    return count <= MAVLINK_GCS_UP_TO


def add_mavlink_gcs_option(ap: argparse.ArgumentParser) -> None:
    """--mavlink-gcs / --no-mavlink-gcs (default: `mavlink_gcs_default` of the count)."""
    ap.add_argument(
        "--mavlink-gcs",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=f"the simulator's MAVLink GCS links, for QGroundControl (default: on up to "
        f"{MAVLINK_GCS_UP_TO} vehicles, off beyond)",
    )


def mavlink_gcs(args: argparse.Namespace, count: int) -> bool:
    """The choice of `add_mavlink_gcs_option` for a stack of `count` vehicles."""
    chosen: bool | None = args.mavlink_gcs
    return mavlink_gcs_default(count) if chosen is None else chosen


def host_groups(vids: Sequence[int], host_size: int) -> list[list[int]]:
    """Split vehicle ids into agent hosts of at most `host_size` (evenly: 100 by 40 -> 34/33/33)."""
    ids = list(vids)
    if host_size <= 1:
        return [[v] for v in ids]
    n = -(-len(ids) // host_size)
    k, r = divmod(len(ids), n)
    groups, i = [], 0
    for g in range(n):
        size = k + (1 if g < r else 0)
        groups.append(ids[i : i + size])
        i += size
    return groups


def add_agent_host_options(ap: argparse.ArgumentParser) -> None:
    """--host-size, --shared-mavsdk and --[no-]mavlink-client: how a benchmark groups its agents
    into processes and connects their autopilots (read back with `agent_host_options`)."""
    ap.add_argument(
        "--host-size",
        type=int,
        default=DEFAULT_HOST_SIZE,
        help=f"vehicles per agent host process; 1: a process per vehicle "
        f"(default {DEFAULT_HOST_SIZE})",
    )
    ap.add_argument(
        "--shared-mavsdk",
        action="store_true",
        help="agent hosts share one MAVSDK instance (duss agent --shared-mavsdk)",
    )
    add_mavlink_client_option(ap)


def add_mavlink_client_option(ap: argparse.ArgumentParser) -> None:
    """--mavlink-client / --no-mavlink-client (read back with `mavlink_client_wanted`)."""
    ap.add_argument(
        "--mavlink-client",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="agent hosts reach their autopilots through pymavlink on their event loop, "
        "no MAVSDK (duss agent --mavlink-client; default: on for agent hosts, off for a "
        "process per vehicle, which is the field's MAVSDK; docs/scale.md)",
    )


def mavlink_client_wanted(args: argparse.Namespace) -> bool:
    """--mavlink-client as given, else the default: the pymavlink client for agent hosts (at
    100 vehicles on two cores: simulator RTF 0.997 against 0.973, control period p99 118 ms
    against 432 with a MAVSDK per vehicle; docs/scale.md), MAVSDK for a process per vehicle
    and with --shared-mavsdk."""
    if args.mavlink_client is not None:
        return bool(args.mavlink_client)
    return bool(args.host_size > 1 and not getattr(args, "shared_mavsdk", False))


def agent_host_options(args: argparse.Namespace) -> tuple[str, ...]:
    """The `duss agent` host options (`start_agents(host_options=...)`) that the options of
    `add_agent_host_options` ask for."""
    opts = ("--shared-mavsdk",) if args.shared_mavsdk else ()
    return opts + (("--mavlink-client",) if mavlink_client_wanted(args) else ())


def autopilot_clients(args: argparse.Namespace) -> str:
    """How the options of `add_agent_host_options` connect the autopilots, for a report."""
    if mavlink_client_wanted(args):
        return "pymavlink on each agent's event loop"
    return "one MAVSDK per host" if args.shared_mavsdk else "a MAVSDK per vehicle"


def add_port_block_option(ap: argparse.ArgumentParser, default: int) -> None:
    """--port-base: the first loopback port of a benchmark's private block (`Ports.block`)."""
    ap.add_argument(
        "--port-base",
        type=int,
        default=default,
        help=f"first loopback port of the private block (default {default})",
    )


def check_sim(cfg: SwarmConfig, ports: Ports, **kwargs: object) -> None:
    """Validate the simulator's options here (ConfigError), before any process starts."""
    from sitl import Px4Build, build_parser, validated_config

    argv = sim_argv(cfg, ports, **kwargs)  # type: ignore[arg-type]

    args = build_parser().parse_args(argv[argv.index("sitl") + 1 :])
    validated_config(args)
    if args.px4 is not None:
        Px4Build.locate(args.px4)


def start_sim(
    group: ProcessGroup,
    cfg: SwarmConfig,
    ports: Ports,
    *,
    netns: str | None = None,
    **kwargs: object,
) -> Child:
    """`duss sitl` (in network namespace `netns` if given)."""
    return group.start("sitl", in_netns(netns, sim_argv(cfg, ports, **kwargs)))  # type: ignore[arg-type]


def netns_sim_options(cfg: SwarmConfig, sim_address: str) -> list[str]:
    """`duss sitl` options for a simulator on a host of its own: bind its address, send each
    vehicle's API link to its agent's host and the GCS links to the GCS host."""
    hosts = [v.link_host for v in cfg.vehicles]
    return [
        "--bind",
        sim_address,
        "--api-remote-host",
        ",".join(hosts),
        "--gcs-remote-host",
        cfg.gcs_host,
    ]


SIM_BANNER = "duss sitl:"  # printed by either backend once its vehicles can be connected to
SIM_READY_TIMEOUT_S = 120.0


def wait_sim_ready(sim: Child, timeout_s: float = SIM_READY_TIMEOUT_S) -> float:
    """Block until the simulator printed its banner (built-in: sockets bound; real PX4: links
    up and a global position); returns the wait. Agents started earlier could spend their
    connect timeout on PX4's boot. A simulator that exits or stays silent is an error."""
    t0 = time.monotonic()
    while SIM_BANNER not in sim.log_text():
        if not sim.alive():
            raise DussError(
                f"the simulator exited (code {sim.popen.returncode}) before it was "
                f"ready:\n{sim.log_text()[-2000:]}"
            )
        if time.monotonic() - t0 > timeout_s:
            raise DussError(
                f"the simulator was not ready after {timeout_s:g} s; see {sim.log_path}"
            )
        time.sleep(0.05)
    return time.monotonic() - t0


def start_agents(
    group: ProcessGroup,
    cfg_path: Path,
    run_dir: Path,
    vids: Iterable[int],
    epoch: float,
    *,
    env: dict[int, dict[str, str]] | None = None,
    connect_timeout: float | None = None,
    netns: dict[int, str] | None = None,
    host_size: int = 1,
    host_options: Sequence[str] = (),
) -> dict[int, Child]:
    """One `duss agent` per vehicle id; `env` adds per-vehicle environment (e.g. DUSS_FAULT_HOOKS),
    `netns` the network namespace each agent runs in.

    host_size > 1: agent hosts (`duss agent --id A-B`) of up to that many vehicles each
    instead, `host_options` added to their command line; the map then gives every vehicle of
    a host the same Child. Hosts take neither per-vehicle `env` nor `netns`.
    """
    ids = list(vids)
    if host_size <= 1:
        return {
            v: group.start(
                f"agent-{v}",
                in_netns(
                    (netns or {}).get(v), agent_argv(cfg_path, v, run_dir, epoch, connect_timeout)
                ),
                env=(env or {}).get(v),
            )
            for v in ids
        }
    if env or netns:
        raise DussError("agent hosts take no per-vehicle environment or network namespace")
    out: dict[int, Child] = {}
    for members in host_groups(ids, host_size):
        child = group.start(
            f"agents-{id_spec(members)}",
            agent_argv(cfg_path, members, run_dir, epoch, connect_timeout, host_options),
        )
        out.update(dict.fromkeys(members, child))
    return out


def unique_children(children: Iterable[Child]) -> list[Child]:
    """Each process once (an agent host appears once per vehicle in start_agents' map)."""
    seen: dict[int, Child] = {}
    for c in children:
        seen.setdefault(id(c), c)
    return list(seen.values())


def first_exited(children: Iterable[Child]) -> Child | None:
    """The first child that is no longer running (a broken stack), or None."""
    for c in children:
        if not c.alive():
            return c
    return None
