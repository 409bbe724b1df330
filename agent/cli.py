"""`duss agent --config CFG --id N [--run-dir DIR] [--epoch UNIX_T]`: one vehicle's daemon.

`--id 1-100` (or `1,4,7-9`) runs an agent host instead: those vehicles' agents in this one
process (agent.host), for swarms simulated on one machine; `--run-dir` is then required.

A wrong start (unknown config key, missing key file for a field config, a busy link port, an
autopilot that does not answer within --connect-timeout) ends at once with one line naming the
problem and exit code 2. SIGINT/SIGTERM stop it cleanly with the logs flushed; a SIGHUP (a
closed terminal or SSH session) does not stop it (agent/process_signals.py).
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import logging
import sys
import time
from pathlib import Path

from mavsdk.logging import LogLevel, log_subscribe

from agent import process_signals
from agent.autopilot import Autopilot
from agent.autopilot_client import AutopilotClient
from agent.daemon import Agent, swarm_key
from agent.fault_hooks import fault_hooks_requested
from agent.host import VehicleLogFilter, install_uvloop, parse_ids, run_host
from agent.mavlink_autopilot import MavlinkAutopilot
from agent.mavsdk_callbacks import keep_thread_state
from duss.errors import ConfigError, DussError
from flightlog import FlightLogError, new_run_dir, vehicle_log_path
from swarmconfig import load_swarm

#: The GIL switch interval of an agent host (CPython's default is 5 ms).
HOST_SWITCH_INTERVAL_S = 0.001
#: Default bounded wait for the autopilot at start.
CONNECT_TIMEOUT_S = 30.0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="duss agent", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, type=Path, help="swarm config YAML")
    p.add_argument(
        "--id",
        required=True,
        dest="ids",
        help="vehicle id in the config; a range (1-100) or list (1,4,7-9) runs an "
        "agent host: those vehicles' agents in this one process",
    )
    p.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="write vehicle-<id>.csv and events.csv here (default: a new "
        "runs/YYYYmmdd-HHMMSS under agent.log_dir)",
    )
    p.add_argument(
        "--epoch",
        type=float,
        default=None,
        help="the flight's common epoch (unix time) for the log's t column",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        help=f"seconds to wait for the autopilot at start (default {CONNECT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--shared-mavsdk",
        action="store_true",
        help="agent host: one MAVSDK instance for every vehicle instead of one each "
        "(needs MAVLink system id == vehicle id; see docs/scale.md)",
    )
    p.add_argument(
        "--mavlink-client",
        action="store_true",
        help="the autopilot on the agent's event loop through pymavlink, no MAVSDK threads "
        "(udpin autopilots only; for agent hosts on a SITL machine, docs/scale.md)",
    )
    p.add_argument(
        "--no-uvloop",
        action="store_true",
        help="agent host: asyncio's own event loop even if uvloop is installed "
        "(uvloop, the default when installed, halves the receive path's cost)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging on stderr")
    return p


async def _run_host(args: argparse.Namespace, vids: list[int]) -> int:
    cfg = load_swarm(args.config)
    if args.run_dir is None:
        raise ConfigError("an agent host (--id with several vehicles) needs --run-dir")
    epoch = time.time() if args.epoch is None else args.epoch
    return await run_host(
        cfg,
        vids,
        run_dir=args.run_dir,
        epoch=epoch,
        connect_timeout=args.connect_timeout,
        shared_mavsdk=args.shared_mavsdk,
        mavlink_client=args.mavlink_client,
    )


async def _run(args: argparse.Namespace) -> int:
    cfg = load_swarm(args.config)
    vcfg = cfg.vehicle(args.vid)
    key = swarm_key(cfg)
    if not args.connect_timeout > 0:
        raise ConfigError(f"--connect-timeout must be > 0, got {args.connect_timeout}")
    if args.run_dir is not None:
        run_dir = args.run_dir
        if vehicle_log_path(run_dir, args.vid).exists():
            raise ConfigError(f"{vehicle_log_path(run_dir, args.vid)} exists: one log per flight")
    epoch = time.time() if args.epoch is None else args.epoch
    ap: AutopilotClient = (
        MavlinkAutopilot(vcfg.autopilot) if args.mavlink_client else Autopilot(vcfg.autopilot)
    )
    agent: Agent | None = None
    try:
        if args.run_dir is None:
            run_dir = Path(cfg.agent.log_dir)  # the dated directory is made once we are up
        agent = Agent(
            cfg,
            args.vid,
            run_dir=run_dir,
            epoch=epoch,
            key=key,
            autopilot=ap,
            fault_hooks=fault_hooks_requested(),
        )
        await agent.open_link()
        await ap.connect(args.connect_timeout)
        if args.run_dir is None:
            agent.run_dir = new_run_dir(cfg.agent.log_dir)
        path = agent.open_logs()
        stop = asyncio.Event()
        note_hangup = functools.partial(agent.event, "info", process_signals.HANGUP_NOTE)
        process_signals.install(asyncio.get_running_loop(), stop, note_hangup)
        print(f"duss agent {args.vid}: log {path}", flush=True)
        await agent.run(stop)
    except FlightLogError as exc:
        raise ConfigError(str(exc)) from None
    finally:
        if agent is not None and agent.link is not None:
            agent.link.close()
        ap.close()
    return 0


def _route_mavsdk_logs() -> None:
    """MAVSDK's own log lines into ours: autopilot status texts at INFO, chatter at DEBUG."""
    mlog = logging.getLogger("duss.agent.mavsdk")

    def on_log(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        if level >= LogLevel.ERROR:
            mlog.error("%s", message)
        elif level >= LogLevel.WARN:
            mlog.warning("%s", message)
        elif message.startswith("MAVLink: "):
            mlog.info("%s", message)
        else:
            mlog.debug("%s", message)
        return True  # suppress MAVSDK's own (coloured, stdout) printing

    log_subscribe(keep_thread_state(on_log))


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    try:
        vids = parse_ids(args.ids)
    except ConfigError as exc:
        print(f"duss agent: error: {exc}", file=sys.stderr, flush=True)
        return 2
    hosted = len(vids) > 1 or "-" in args.ids or "," in args.ids
    args.vid = vids[0]
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        stream=sys.stderr,
        format=(
            "%(asctime)s agent %(vid)s %(levelname)s %(message)s"
            if hosted
            else f"%(asctime)s agent {args.vid} %(levelname)s %(message)s"
        ),
    )
    if hosted:
        # MAVSDK calls back on its own thread, which must win the GIL from a busy event loop
        # 50 times a second per vehicle: hand it over after 1 ms, not CPython's 5 ms.
        sys.setswitchinterval(HOST_SWITCH_INTERVAL_S)
        for handler in logging.getLogger().handlers:
            handler.addFilter(VehicleLogFilter())
        if not args.no_uvloop:
            install_uvloop()
    _route_mavsdk_logs()
    try:
        return asyncio.run(_run_host(args, vids) if hosted else _run(args))
    except DussError as exc:
        print(f"duss agent: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
