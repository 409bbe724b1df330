"""An agent host: many independent vehicle agents in one process and one event loop.

`duss agent --config CFG --id 1-100` runs here. One process per vehicle stays the field
deployment and the default (`--id 3`); a host exists so that a swarm of 100+ simulated vehicles
fits one SITL machine: 100 interpreters cost ~100 MB and a share of the CPU each just to idle,
and 100 MAVSDK instances contend for the GIL with 100 callback threads.

What stays per vehicle, exactly as in its own process: its `Agent` (state machine, control
loop, failsafes, watchdogs), its swarm-link endpoint (own socket, own signer and replay guard:
the vehicles still only talk over the link, nothing is shared in memory), its autopilot
connection (a MAVSDK instance of its own) and its logs. What is shared: the event loop, the
interpreter and the loop-stall watchdog thread; optionally one MAVSDK instance for every
vehicle (agent.mavsdk_hub.MavsdkHub, `--shared-mavsdk`), or no MAVSDK at all: each autopilot
on the host's event loop through pymavlink (agent.mavlink_autopilot, `--mavlink-client`).

Failure isolation: each vehicle runs in a task of its own. An agent whose start fails (its
autopilot does not answer, its port is busy) is reported and left out; one whose run raises is
shut down (Hold if it was flying the formation, logs flushed) while the others fly on. A task
of an agent that crashes or stalls is that agent's alone (its own loop-stall watchdog puts
its vehicle in Hold); a lost autopilot is that agent's failsafe. What a host cannot isolate is
a call that blocks the whole event loop: every agent's loop-stall watchdog then fires and each
vehicle holds, the same answer a per-vehicle process gives when its own loop blocks.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agent import process_signals
from agent.autopilot import Autopilot
from agent.autopilot_client import AutopilotClient
from agent.daemon import Agent, swarm_key
from agent.mavlink_autopilot import MavlinkAutopilot
from agent.mavsdk_hub import MavsdkHub
from duss.errors import ConfigError, DussError
from flightlog import vehicle_log_path
from swarmconfig import SwarmConfig
from swarmlink import InProcessExchange

log = logging.getLogger("duss.agent.host")

#: The vehicle id whose code is running now (tasks inherit it), for the host's log lines.
current_vid: contextvars.ContextVar[int | None] = contextvars.ContextVar("duss_vid", default=None)


class VehicleLogFilter(logging.Filter):
    """Adds `vid` (the running agent's vehicle id, or "host") to every log record."""

    def filter(self, record: logging.LogRecord) -> bool:
        vid = current_vid.get()
        record.vid = "host" if vid is None else str(vid)
        return True


def parse_ids(spec: str) -> list[int]:
    """'3' -> [3]; '1-100' -> [1..100]; '1,4,7-9' -> [1, 4, 7, 8, 9] (sorted, no repeats)."""
    ids: set[int] = set()
    for part in spec.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ConfigError(f"--id: {part!r} is not a vehicle id or a range like 1-100") from None
        if a < 1 or b < a:
            raise ConfigError(f"--id: bad range {part!r} (ids start at 1, low-high)")
        ids.update(range(a, b + 1))
    if not ids:
        raise ConfigError("--id: no vehicle ids given")
    return sorted(ids)


@dataclass
class HostedAgent:
    """One vehicle of the host: its agent once started, and how it ended."""

    vid: int
    agent: Agent | None = None
    autopilot: AutopilotClient | None = None
    stop: asyncio.Event = field(default_factory=asyncio.Event)
    task: asyncio.Task[None] | None = None
    started: bool = False
    error: str = ""


class AgentHost:
    """Runs `Agent`s for `vids` of `cfg` in this event loop; `await run(stop)`.

    `shared_mavsdk`: one MAVSDK instance for every vehicle, each autopilot found by its MAVLink
    system id, which must equal its vehicle id (the SITL layout). Off by default: under load
    its one callback thread fell behind 25-50 vehicles' telemetry (MAVSDK dropped callbacks,
    and one busy instance held every vehicle of the host); each vehicle then has a MAVSDK
    instance of its own, as `duss agent --id N` does.
    `mavlink_client`: each vehicle's autopilot on this event loop through pymavlink
    (agent.mavlink_autopilot: no threads), instead of MAVSDK.
    `on_started(vid, log_path)` is called once per vehicle that came up.
    """

    def __init__(
        self,
        cfg: SwarmConfig,
        vids: Sequence[int],
        *,
        run_dir: Path,
        epoch: float,
        connect_timeout: float,
        shared_mavsdk: bool = False,
        mavlink_client: bool = False,
        on_started: Callable[[int, Path], None] | None = None,
    ) -> None:
        if shared_mavsdk and mavlink_client:
            raise ConfigError("--shared-mavsdk and --mavlink-client exclude each other")
        for v in vids:
            cfg.vehicle(v)  # ConfigError for an id that is not in the config
            if vehicle_log_path(run_dir, v).exists():
                raise ConfigError(f"{vehicle_log_path(run_dir, v)} exists: one log per flight")
        if not connect_timeout > 0:
            raise ConfigError(f"--connect-timeout must be > 0, got {connect_timeout}")
        self.cfg = cfg
        self.run_dir = run_dir
        self.epoch = epoch
        self.connect_timeout = connect_timeout
        self.key = swarm_key(cfg)
        self.hub: MavsdkHub | None = MavsdkHub() if shared_mavsdk else None
        self.mavlink_client = mavlink_client
        self.exchange = InProcessExchange()  # co-hosted agents' datagrams skip the kernel
        self.on_started = on_started
        self.agents: dict[int, HostedAgent] = {v: HostedAgent(v) for v in vids}

    def running(self) -> list[int]:
        """Vehicle ids whose agent is up and has not ended."""
        return [
            h.vid
            for h in self.agents.values()
            if h.started and h.task is not None and not h.task.done()
        ]

    def failed(self) -> dict[int, str]:
        """Vehicle ids whose agent did not start or ended with an error, and why."""
        return {h.vid: h.error for h in self.agents.values() if h.error}

    async def run(self, stop: asyncio.Event) -> None:
        """Start every agent, run them until `stop`, then shut every one down cleanly."""
        try:
            for h in self.agents.values():
                token = current_vid.set(h.vid)  # the agent's tasks inherit its id
                try:
                    h.task = asyncio.create_task(self._run_one(h), name=f"agent-{h.vid}")
                finally:
                    current_vid.reset(token)
            waiter = asyncio.create_task(stop.wait(), name="host-stop")
            tasks = {h.task for h in self.agents.values() if h.task is not None}
            while tasks and not stop.is_set():  # the host lives while any agent does
                done, _ = await asyncio.wait({*tasks, waiter}, return_when=asyncio.FIRST_COMPLETED)
                tasks -= done
            waiter.cancel()
        finally:
            for h in self.agents.values():
                h.stop.set()
            await asyncio.gather(
                *(h.task for h in self.agents.values() if h.task), return_exceptions=True
            )
            if self.hub is not None:
                self.hub.close()
                self.hub = None

    async def _run_one(self, h: HostedAgent) -> None:
        vcfg = self.cfg.vehicle(h.vid)
        ap: AutopilotClient
        if self.mavlink_client:
            ap = MavlinkAutopilot(vcfg.autopilot)
        else:
            ap = Autopilot(vcfg.autopilot, hub=self.hub, sysid=h.vid if self.hub else None)
        h.autopilot = ap
        agent = Agent(
            self.cfg,
            h.vid,
            run_dir=self.run_dir,
            epoch=self.epoch,
            key=self.key,
            autopilot=ap,
            exchange=self.exchange,
        )
        h.agent = agent
        try:
            await agent.open_link()
            await ap.connect(self.connect_timeout)
            path = agent.open_logs()
        except (DussError, OSError) as exc:
            h.error = f"start: {exc}"
            log.error("agent %d did not start: %s", h.vid, exc)
            if agent.link is not None:
                agent.link.close()
            ap.close()
            return
        h.started = True
        if self.on_started is not None:
            self.on_started(h.vid, path)
        try:
            await agent.run(h.stop)  # shuts the agent down (Hold, logs) however it ends
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # this vehicle's failure is not the others'
            h.error = f"run: {exc!r}"
            log.exception("agent %d ended with an error; the other agents fly on", h.vid)
        finally:
            ap.close()


async def run_host(
    cfg: SwarmConfig,
    vids: Sequence[int],
    *,
    run_dir: Path,
    epoch: float,
    connect_timeout: float,
    shared_mavsdk: bool = False,
    mavlink_client: bool = False,
) -> int:
    """`duss agent --id A-B` until SIGINT/SIGTERM; exit 2 if no agent came up at all."""
    stop = asyncio.Event()

    def started(vid: int, path: Path) -> None:
        print(f"duss agent {vid}: log {path}", flush=True)

    host = AgentHost(
        cfg,
        vids,
        run_dir=run_dir,
        epoch=epoch,
        connect_timeout=connect_timeout,
        shared_mavsdk=shared_mavsdk,
        mavlink_client=mavlink_client,
        on_started=started,
    )

    def on_hangup() -> None:
        log.warning("%s", process_signals.HANGUP_NOTE)
        for h in host.agents.values():
            if h.agent is not None:
                h.agent.event("info", process_signals.HANGUP_NOTE)

    process_signals.install(asyncio.get_running_loop(), stop, on_hangup)
    t0 = time.monotonic()
    await host.run(stop)
    for vid, why in sorted(host.failed().items()):
        print(f"duss agent {vid}: error: {why}", flush=True)
    log.info("host of %d agents ran %.0f s", len(vids), time.monotonic() - t0)
    if not any(h.started for h in host.agents.values()):
        raise DussError("no agent of the host started")
    return 0


def install_uvloop() -> bool:
    """Use uvloop's event loop if it is installed (True); the stdlib loop otherwise."""
    try:
        import uvloop  # type: ignore[import-not-found]
    except ImportError:
        return False
    with contextlib.suppress(Exception):
        asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
        return True
    return False
