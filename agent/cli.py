"""`duss agent --config CFG --id N [--run-dir DIR] [--epoch UNIX_T]`: one vehicle's daemon.

A wrong start (unknown config key, missing key file for a field config, a busy link port, an
autopilot that does not answer within --connect-timeout) ends at once with one line naming the
problem and exit code 2. SIGINT/SIGTERM stop it cleanly with the logs flushed.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
import time
from pathlib import Path

from mavsdk.logging import LogLevel, log_subscribe

from agent.autopilot import Autopilot
from agent.daemon import Agent, swarm_key
from agent.fault_hooks import fault_hooks_requested
from duss.errors import ConfigError, DussError
from flightlog import FlightLogError, new_run_dir, vehicle_log_path
from swarmconfig import load_swarm

#: Default bounded wait for the autopilot at start.
CONNECT_TIMEOUT_S = 30.0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="duss agent", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, type=Path, help="swarm config YAML")
    p.add_argument("--id", required=True, type=int, dest="vid", help="vehicle id in the config")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="write vehicle-<id>.csv and events.csv here (default: a new "
                        "runs/YYYYmmdd-HHMMSS under agent.log_dir)")  # fmt: skip
    p.add_argument("--epoch", type=float, default=None,
                   help="the flight's common epoch (unix time) for the log's t column")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                   help=f"seconds to wait for the autopilot at start (default {CONNECT_TIMEOUT_S:g})")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging on stderr")
    return p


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
    ap = Autopilot(vcfg.autopilot)
    agent: Agent | None = None
    try:
        if args.run_dir is None:
            run_dir = Path(cfg.agent.log_dir)  # the dated directory is made once we are up
        agent = Agent(cfg, args.vid, run_dir=run_dir, epoch=epoch, key=key, autopilot=ap,
                      fault_hooks=fault_hooks_requested())  # fmt: skip
        await agent.open_link()
        await ap.connect(args.connect_timeout)
        if args.run_dir is None:
            agent.run_dir = new_run_dir(cfg.agent.log_dir)
        path = agent.open_logs()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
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

    log_subscribe(on_log)


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
        format=f"%(asctime)s agent {args.vid} %(levelname)s %(message)s",
    )
    _route_mavsdk_logs()
    try:
        return asyncio.run(_run(args))
    except DussError as exc:
        print(f"duss agent: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
