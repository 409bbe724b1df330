"""The per-vehicle daemon: a few named asyncio tasks around one state machine.

Tasks (named, so a stuck one shows up by name in a dump):
- `telemetry`  feeds the autopilot snapshot to supervision (agent/supervision.py: state-machine
               observations, offboard loss, position / autopilot-link / battery failsafes, Land
               re-assertion after LAND_ALL) and carries out what it answers.
- `control`    the fixed-rate loop: CVPF -> velocity setpoint, one log row per tick, measures
               its own period and counts missed deadlines.
- `state-tx`   sends VehicleState (agent/outbound.py) to the GCS and to the peers whose turn it
               is (agent/fanout.py: every tick within their comm range, by time to contact beyond).
- `watchdog`   GCS heartbeat loss (T1 hold, T2 land) and a note of datagrams refused from
               nodes with no business sending them; the loop-stall watchdog is a thread
               (`loop-watchdog`) so it also catches a blocked event loop.
- `flightlog`  flushes the CSV at 2 Hz even when the loop is stalled.
Link receive is callbacks (LinkEndpoint -> CommandReceiver / agent/link_state.py). The
endpoint takes commands and GCS heartbeats only from the configured GCS id(s) and states only
from the other vehicles of the swarm: every node holds the swarm key, so the node id is what
says who may command (anything else is dropped and counted as `unauthorized`).

This module wires the parts and runs the tasks. The decisions are pure (agent/commands.py,
agent/supervision.py, agent/states.py, the control tick agent/tick.py with the law of
agent/controller.py, what goes out agent/outbound.py); agent/executor.py carries them out on
the autopilot.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

from agent import supervision as sv
from agent.autopilot_client import AutopilotClient
from agent.commands import Motion
from agent.executor import Executor, FailsafeState
from agent.fault_hooks import LoopFreeze
from agent.frames import SwarmFrame, enu_to_ned
from agent.link_state import LinkState
from agent.neighbours import NeighbourSet
from agent.outbound import EXTRA_COLUMNS, Own, log_row, vehicle_state
from agent.snapshot import Snapshot
from agent.states import FlightState, FlightStateMachine, Transition
from agent.tick import ControlState, formation_tick, own_from
from agent.velocity_bias import VelocityBiasObserver
from agent.wakeup import Wakeup
from agent.watchdog import LoopStallWatchdog, WatchdogThread
from duss.errors import AutopilotError
from duss.tasks import cancel_until_done
from flightlog import EventLogWriter, FlightLogWriter, vehicle_log_path
from swarmconfig import SwarmConfig
from swarmlink import (
    MAX_TEXT,
    TEXT_SEVERITIES,
    AckStatus,
    AutopilotText,
    Command,
    CommandReceiver,
    GcsHeartbeat,
    InProcessExchange,
    LinkEndpoint,
    SwarmKey,
    VehicleState,
    carrier_for,
    configured_impairment,
    load_key,
)

log = logging.getLogger("duss.agent")

#: The autopilot texts passed on to the GCS: emergency .. warning (TEXT_SEVERITIES index).
FORWARD_TEXTS_UP_TO = TEXT_SEVERITIES.index("warning")


def swarm_key(cfg: SwarmConfig) -> SwarmKey:
    """The config's swarm key (field: key file required; sitl: dev key from the name)."""
    return load_key(cfg.key_file, cfg.kind, dev_name=cfg.name)


class Agent:
    """One vehicle's daemon. `await run(stop)` until `stop` is set; logs are closed on exit.

    `fault_hooks`: install the SIGUSR1 loop freeze (agent/fault_hooks.py) for flight tests."""

    def __init__(
        self,
        cfg: SwarmConfig,
        vid: int,
        *,
        run_dir: Path,
        epoch: float,
        key: SwarmKey,
        autopilot: AutopilotClient,
        fault_hooks: bool = False,
        exchange: InProcessExchange | None = None,
    ) -> None:
        """`exchange`: the agent host's, so its co-hosted peers' states skip the kernel."""
        a = cfg.agent
        now = time.monotonic()
        params = cfg.cvpf_for(vid)
        # What the agent is: its config, its autopilot, its frame and its state machine.
        self.cfg = cfg
        self.vid = vid
        self.vcfg = cfg.vehicle(vid)
        self.run_dir = run_dir
        self.epoch = epoch
        self.key = key
        self.ap = autopilot
        self.exchange = exchange
        self.frame = SwarmFrame(cfg.origin.lat, cfg.origin.lon, cfg.origin.alt)
        self.sm = FlightStateMachine(on_transition=self._on_transition)
        self.period = 1.0 / a.control_rate_hz
        # Its parts: the control loop's state, the failsafes', the link's, and what carries
        # the decisions out.
        self.control = ControlState(
            Motion.initial(cfg),
            params,
            VelocityBiasObserver(a.velocity_bias_bw, a.velocity_bias_max),
        )
        self.fs = FailsafeState(sv.Memory(started_t=now))
        self.linkstate = LinkState.build(cfg, vid, params.comm_range, now)
        self.loop_wd = LoopStallWatchdog(a.loop_stall_s, now)
        self.executor = Executor(
            cfg,
            vid,
            autopilot,
            self.sm,
            self.control,
            self.fs,
            self.linkstate.nbrs,
            self.linkstate.fanout,
            note=self.event,
            spawn=self._spawn,
        )
        # I/O, opened by open_link / open_logs.
        self.link: LinkEndpoint | None = None
        self.receiver: CommandReceiver | None = None
        self.flog: FlightLogWriter | None = None
        self.events: EventLogWriter | None = None
        # The task runtime.
        self._tasks: list[asyncio.Task[None]] = []
        self._bg: set[asyncio.Task[Any]] = set()
        self._wake = Wakeup()  # the autopilot changed: supervise now
        self._report_now = Wakeup()  # a state change goes out at once, not at the next tick
        self._texts_sent = 0  # AutopilotText.seq
        self.freeze = LoopFreeze(lambda d: self.event("info", d)) if fault_hooks else None
        self._watchdog_thread: WatchdogThread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------------------ time
    def t(self) -> float:
        """Log time: seconds since the flight's common epoch (shared clock)."""
        return time.time() - self.epoch

    # ------------------------------------------------------------------------------ events
    def event(self, kind: str, detail: str) -> None:
        if self.events is not None:
            self.events.log(self.t(), self.vid, kind, detail)
        log.info("%s: %s", kind, detail)

    def _autopilot_changed(self) -> None:
        """Mode, armed, landed or link changed: supervise now and report it without waiting."""
        self._wake.set()
        self._report_now.set()

    def _autopilot_text(self, severity: str, text: str) -> None:
        """The autopilot's own words (STATUSTEXT) go into events.csv with the agent's (PX4 ends
        some with a tab); warnings and worse also to the GCS, which shows why the autopilot did
        what it did (a failsafe's cause, a refused arm). Info stays here: PX4 says a dozen
        things a sortie, which at 100 vehicles would bury the operator's log."""
        sev, said = severity.lower(), text.strip()
        self.event("autopilot", f"{sev}: {said}")
        if sev not in TEXT_SEVERITIES or TEXT_SEVERITIES.index(sev) > FORWARD_TEXTS_UP_TO:
            return
        self._texts_sent += 1
        msg = AutopilotText(self.vid, self._texts_sent, sev, said[:MAX_TEXT], time.time())
        if self.link is not None and not self.link.closed:
            self.link.send(msg, self.cfg.gcs_addr)

    def _on_transition(self, tr: Transition) -> None:
        self.event("state", f"{tr.old.value} -> {tr.new.value}: {tr.reason}")
        self._report_now.set()
        self.executor.transitioned(tr)

    # ------------------------------------------------------------------------------ start
    async def open_link(self) -> None:
        """Bind the swarm link first: a busy port fails before we wait for the autopilot."""
        self._loop = asyncio.get_running_loop()
        allow = {
            Command: self.cfg.gcs_ids,
            GcsHeartbeat: self.cfg.gcs_ids,
            VehicleState: frozenset(self.linkstate.roster),
            AutopilotText: frozenset(),  # for the GCS: no agent takes a peer's
        }
        self.link = await LinkEndpoint.open(
            self.vid,
            self.vcfg.link_addr,
            self.key,
            configured_impairment(self.cfg.link),
            on_message=self._on_message,
            allow=allow,
            state_digests=True,
            zenoh=carrier_for(self.cfg.name, self.vid, self.cfg.nodes(), self.cfg.link),
            exchange=self.exchange,
        )
        self.receiver = CommandReceiver(self.link, self._execute, vehicle_id=self.vid)
        self.executor.receiver = self.receiver  # takeoff DONE / REJECTED acks
        self.executor.loop = self._loop  # the loop-stall thread posts its report here

    def open_logs(self) -> Path:
        """Create the flight log and join the run's events.csv; returns the log path."""
        path = vehicle_log_path(self.run_dir, self.vid)
        self.flog = FlightLogWriter(
            path,
            EXTRA_COLUMNS,
            vehicle=self.vid,
            flush_interval=0.5,
        )
        self.events = EventLogWriter(self.run_dir / "events.csv")
        self.ap.on_change = self._autopilot_changed
        self.ap.on_status_text = self._autopilot_text
        imp = self.link.impairment if self.link is not None else None
        self.event(
            "info",
            f"agent {self.vid} up: autopilot {self.ap.url}, link "
            f"{self.vcfg.link_host}:{self.vcfg.link_port}, "
            f"impairment {imp.describe() if imp else 'none'}",
        )
        return path

    async def run(self, stop: asyncio.Event) -> None:
        """Run the tasks until `stop` is set (open_link and open_logs first)."""
        assert self._loop is not None and self.flog is not None
        self._watchdog_thread = WatchdogThread(
            self.loop_wd,
            armed=lambda: sv.stall_watched(self.sm.state),
            on_stall=self.executor.on_loop_stall,
        )
        self._watchdog_thread.start()
        if self.freeze is not None:
            self.freeze.install(self._loop)
        specs: list[tuple[str, Callable[[], Coroutine[Any, Any, None]]]] = [
            ("telemetry", self._telemetry_task),
            ("control", self._control_task),
            ("state-tx", self._state_tx_task),
            ("watchdog", self._watchdog_task),
            ("flightlog", self._flightlog_task),
        ]
        self._tasks = [asyncio.create_task(fn(), name=name) for name, fn in specs]
        for task in self._tasks:
            task.add_done_callback(self._task_done)
        self._spawn(self._configure_rates(), "rates")
        try:
            await stop.wait()
        finally:
            await self.shutdown()

    def _task_done(self, task: asyncio.Task[None]) -> None:
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            self.event("info", f"task {task.get_name()} crashed: {exc!r}")
            log.error("task %s crashed", task.get_name(), exc_info=exc)

    async def shutdown(self) -> None:
        """Stop tasks, put a formation-flying vehicle in Hold, flush and close everything."""
        if self._watchdog_thread is not None:
            self._watchdog_thread.stop()
        tasks = [*self._tasks, *self._bg]
        await cancel_until_done(tasks)  # one cancel is not enough (duss.tasks)
        await asyncio.gather(*tasks, return_exceptions=True)  # (their outcomes, retrieved)
        if self.sm.state == FlightState.FORMATION:
            self.event("info", "shutting down in formation: commanding Hold")
            with contextlib.suppress(AutopilotError, asyncio.TimeoutError):
                await asyncio.wait_for(self.ap.hold(), 3.0)
        self.event("info", f"agent {self.vid} stopped")
        if self.freeze is not None:
            self.freeze.remove()
        if self.link is not None:
            self.link.close()
        if self.flog is not None:
            # One last row: the state the GCS was last told (sent at once on every change) is
            # then also the log's last word, e.g. landed and disarmed just before a stop.
            try:
                snap = self.ap.snapshot()
                own = own_from(
                    snap,
                    time.monotonic(),
                    time.time(),
                    self.frame,
                    self.cfg.agent.position_timeout_s,
                )
                self._log_row(snap, own, self.control.last_nbrs, math.nan)
            except Exception as exc:  # a failing last row must not lose the rows before it
                log.error("final log row not written: %r", exc)
            self.flog.close()
        if self.events is not None:
            self.events.close()
        self.ap.close()

    def _spawn(self, coro: Coroutine[Any, Any, Any], name: str) -> asyncio.Task[Any]:
        task = asyncio.create_task(coro, name=name)
        self._bg.add(task)
        task.add_done_callback(self._bg.discard)
        task.add_done_callback(self._task_done)
        return task

    async def _configure_rates(self) -> None:
        hz = min(self.cfg.agent.control_rate_hz, 20.0)
        results = await self.ap.configure_rates(hz)
        bad = {k: v for k, v in results.items() if v != "SUCCESS"}
        self.event(
            "info", f"stream rates set (position {hz:g} Hz)" + (f"; refused: {bad}" if bad else "")
        )

    # ------------------------------------------------------------------------------ link rx
    def _on_message(self, msg: Any, sender: int, addr: tuple[str, int]) -> None:
        self.linkstate.heard(msg, sender, time.monotonic())

    # ------------------------------------------------------------------------------ commands
    def _execute(self, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        """Run one command (CommandReceiver calls this once per command id).

        Only a GCS id gets here (the link's sender policy), so a command also proves the GCS alive.
        """
        self.linkstate.command_heard(cmd.cmd_id, time.monotonic())
        return self.executor.command(cmd, sender)

    # ------------------------------------------------------------------------------ tasks
    async def _telemetry_task(self) -> None:
        while True:
            await self._wake.wait(0.1)
            self._wake.clear()
            self._supervise(self.ap.snapshot(), time.monotonic())

    def _supervise(self, snap: Snapshot, now: float) -> None:
        fs = self.fs
        out = sv.supervise(
            snap, now, self.cfg.agent, self.sm.state, fs.sup, self.control.motion.takeoff_alt
        )
        fs.sup = out.memory  # first: carrying out the actions may update it (transitions)
        self.executor.supervision(out.actions)

    async def _watchdog_task(self) -> None:
        ls = self.linkstate
        while True:
            await asyncio.sleep(0.1)
            if self.link is not None:
                refused = ls.refused.note(time.monotonic(), self.link.stats)
                if refused is not None:
                    self.event("info", refused)
            lvl = ls.gcs_wd.escalation(time.monotonic())
            self.executor.supervision(sv.gcs_loss(lvl, self.sm.state, self.fs.reason))

    async def _control_task(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period
        scheduled = loop.time()
        last = time.monotonic()
        timing = self.control.timing
        while True:
            scheduled += period
            delay = scheduled - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if self.freeze is not None and self.freeze.frozen:
                await self.freeze.thawed()
                scheduled = loop.time()
            late = loop.time() - scheduled
            if late > 0.5 * period:
                timing.missed += 1
                if late > period:
                    scheduled = loop.time()  # skip the lost slots instead of bursting
            now = time.monotonic()
            dt = now - last
            last = now
            timing.periods.append(dt)
            try:
                self._tick(dt)
            except Exception as exc:  # a broken tick must not look like a healthy loop
                self.executor.tick_failed(exc)
                continue
            self.loop_wd.beat(now)

    def _tick(self, dt: float) -> None:
        c = self.control
        snap = self.ap.snapshot()
        wall = time.time()
        own = c.own_now(snap, time.monotonic(), wall, self.frame, self.cfg.agent.position_timeout_s)
        c.own = own
        nbrs = (
            self.linkstate.nbrs.select(wall, (own.x, own.y), c.params.comm_range)
            if own is not None
            else None
        )
        c.last_nbrs = nbrs
        if nbrs is not None and nbrs.ids:
            c.timing.nbr_ages.extend(nbrs.age.tolist())
        out = formation_tick(self.vid, self.sm.state, c.motion, own, nbrs, c.prev_cmd, dt, c.params)
        c.motion, c.prev_cmd = out.motion, out.prev_cmd
        if out.note:
            self.event("info", out.note)
        if out.setpoint is not None:
            try:
                self.ap.set_velocity_ned(*enu_to_ned(*out.setpoint), c.yaw_deg)
            except AutopilotError as exc:
                self.event("info", f"setpoint not sent: {exc}")
        c.last = out.step
        self._log_row(snap, own, nbrs, dt)

    def _log_row(
        self, snap: Snapshot, own: Own | None, nbrs: NeighbourSet | None, dt: float
    ) -> None:
        if self.flog is None:
            return
        self.flog.write(
            log_row(
                self.t(),
                snap,
                own,
                nbrs,
                dt,
                self.sm.state,
                self.control.motion,
                self.control.last,
                self.control.timing.missed,
                self.fs.reason,
                self.control.params_version,
            )
        )

    async def _flightlog_task(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            if self.flog is not None:
                self.flog.flush()

    async def _state_tx_task(self) -> None:
        period = 1.0 / self.cfg.link.state_rate_hz
        gcs = self.cfg.gcs_addr
        while True:
            await self._report_now.wait(period)
            self._report_now.clear()
            msg = self.vehicle_state()
            if self.link is not None and not self.link.closed:
                own = self.control.own
                peers = self.linkstate.fanout.due(time.monotonic(), (own.x, own.y) if own else None)
                self.link.send_many(msg, [gcs, *peers])

    def vehicle_state(self) -> VehicleState:
        """The VehicleState this agent reports now."""
        c, ls = self.control, self.linkstate
        ls.state_seq += 1
        return vehicle_state(
            self.vid,
            time.time(),
            self.ap.snapshot(),
            c.own,
            self.sm.state,
            c.motion,
            c.last_nbrs,
            self.link.stats if self.link is not None else None,
            c.timing.percentiles(time.monotonic()),
            ls.state_seq,
            c.params_version,
            ls.last_cmd_id,
            self.fs.reason,
            c.timing.missed,
        )
