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
Link receive is callbacks (LinkEndpoint -> CommandReceiver / neighbour table / heartbeats);
command decisions are agent/commands.py's. The endpoint takes commands and GCS heartbeats only
from the configured GCS id(s) and states only from the other vehicles of the swarm: every node
holds the swarm key, so the node id is what says who may command (anything else is dropped and
counted as `unauthorized`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Coroutine, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from agent import supervision as sv
from agent.autopilot import Autopilot, Snapshot
from agent.commands import CommandOutcome, Motion, decide
from agent.controller import capped, centroid, control_step
from agent.fanout import FanoutPlanner
from agent.fault_hooks import LoopFreeze
from agent.frames import SwarmFrame, enu_to_ned, ned_to_enu
from agent.neighbours import NeighbourSet, NeighbourState, NeighbourTable
from agent.outbound import (
    EXTRA_COLUMNS,
    NO_POSITION,
    LastStep,
    Own,
    Timing,
    log_row,
    vehicle_state,
)
from agent.states import Action, FlightState, FlightStateMachine, Transition
from agent.velocity_bias import VelocityBiasObserver
from agent.watchdog import GcsLossWatchdog, LoopStallWatchdog, WatchdogThread
from cvpf import CvpfParams
from duss.errors import AutopilotError
from flightlog import EventLogWriter, FlightLogWriter, vehicle_log_path
from swarmconfig import SwarmConfig
from swarmlink import (
    AckStatus,
    Command,
    CommandReceiver,
    DropReason,
    GcsHeartbeat,
    LinkEndpoint,
    StateDigest,
    SwarmKey,
    VehicleState,
    carrier_for,
    configured_impairment,
    load_key,
)

log = logging.getLogger("duss.agent")

#: How often at most the agent notes datagrams refused from unauthorized nodes in its events.
REFUSED_NOTE_S = 10.0
#: Before arming, a mode other than Hold must give way to Hold within this long (the mode is
#: confirmed by the autopilot's 1 Hz heartbeat, so allow for a loaded machine).
ARM_MODE_CONFIRM_S = 5.0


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
        autopilot: Autopilot,
        fault_hooks: bool = False,
    ) -> None:
        self.cfg = cfg
        self.vid = vid
        self.vcfg = cfg.vehicle(vid)
        self.run_dir = run_dir
        self.epoch = epoch
        self.key = key
        self.ap = autopilot
        self.frame = SwarmFrame(cfg.origin.lat, cfg.origin.lon, cfg.origin.alt)
        self.params: CvpfParams = cfg.cvpf_for(vid)
        self.params_version = 0
        self.sm = FlightStateMachine(on_transition=self._on_transition)
        a = cfg.agent
        now = time.monotonic()
        self.nbrs = NeighbourTable(vid, a.neighbour_timeout_s)
        self.gcs_wd = GcsLossWatchdog(a.gcs_loss_hold_s, a.gcs_loss_land_s, now)
        self.loop_wd = LoopStallWatchdog(a.loop_stall_s, now)
        self.period = 1.0 / a.control_rate_hz
        self.roster = {v: addr for v, addr in cfg.roster().items() if v != vid}
        # Peers get our state at the full rate within their comm range, the others by time to
        # contact at the swarm's top closing speed (agent/fanout.py).
        self.fanout = FanoutPlanner(
            self.roster,
            self.params.comm_range,
            closing_speed=2.0 * max(cfg.cvpf_for(v).v_limit for v in cfg.vehicle_ids),
            state_period_s=1.0 / cfg.link.state_rate_hz,
        )
        self.gcs_ids = cfg.gcs_ids
        self._refused_noted: dict[int, int] = {}  # sender -> unauthorized count already noted
        self._refused_t = -math.inf
        self._refused_total = 0
        # Formation and motion (set by commands), and what the control loop did with them.
        self.motion = Motion.initial(cfg)
        self.prev_cmd = np.zeros(2)
        self.yaw_deg = 0.0
        self.last = LastStep()
        self.last_nbrs: NeighbourSet | None = None
        # Supervision state.
        self.own: Own | None = None
        self.failsafe = ""
        self.last_cmd_id = 0
        self._takeoff_cmd: tuple[int, int] | None = None  # (cmd_id, sender) awaiting DONE
        self.sup = sv.Memory(started_t=now)
        # Timing.
        self.timing = Timing()
        self._tick_errors = 0
        self.vbias = VelocityBiasObserver(a.velocity_bias_bw, a.velocity_bias_max)
        self._vbias_t = math.nan
        self.state_seq = 0
        # Plumbing.
        self.link: LinkEndpoint | None = None
        self.receiver: CommandReceiver | None = None
        self.flog: FlightLogWriter | None = None
        self.events: EventLogWriter | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._action_task: asyncio.Task[None] | None = None
        self._bg: set[asyncio.Task[Any]] = set()
        self._wake = asyncio.Event()
        self._report_now = asyncio.Event()  # a state change goes out at once, not at the next tick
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

    def _on_transition(self, tr: Transition) -> None:
        self.event("state", f"{tr.old.value} -> {tr.new.value}: {tr.reason}")
        self._report_now.set()
        if tr.new != FlightState.FORMATION:
            self.sup = dataclasses.replace(self.sup, offboard_t0=None)
        if self._takeoff_cmd is not None and self.receiver is not None:
            cmd_id, sender = self._takeoff_cmd
            if tr.new == FlightState.HOVERING:
                self._takeoff_cmd = None
                self.receiver.complete(cmd_id, sender)
            elif tr.new not in (FlightState.ARMING, FlightState.TAKING_OFF):
                self._takeoff_cmd = None
                self.receiver.complete(
                    cmd_id,
                    sender,
                    f"takeoff ended in {tr.new.value}: {tr.reason}",
                    AckStatus.REJECTED,
                )

    # ------------------------------------------------------------------------------ start
    async def open_link(self) -> None:
        """Bind the swarm link first: a busy port fails before we wait for the autopilot."""
        self._loop = asyncio.get_running_loop()
        allow = {
            Command: self.gcs_ids,
            GcsHeartbeat: self.gcs_ids,
            VehicleState: frozenset(self.roster),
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
        )
        self.receiver = CommandReceiver(self.link, self._execute, vehicle_id=self.vid)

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
            on_stall=self._on_loop_stall,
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
        for task in [*self._tasks, *self._bg]:
            task.cancel()
        await asyncio.gather(*self._tasks, *self._bg, return_exceptions=True)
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
                self._log_row(
                    snap, self._own_from(snap, time.monotonic()), self.last_nbrs, math.nan
                )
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
        if isinstance(msg, StateDigest):  # a peer's state, decoded lazily (swarmlink codec)
            if NO_POSITION in msg.health:  # the link takes states from the other vehicles only
                return
            self.fanout.heard(sender, msg.position[0], msg.position[1])
            self.nbrs.update(
                NeighbourState(
                    vid=sender,
                    t=msg.timestamp,
                    x=msg.position[0],
                    y=msg.position[1],
                    z=msg.position[2],
                    vx=msg.velocity[0],
                    vy=msg.velocity[1],
                    offset=msg.offset if msg.slot >= 0 else None,
                    state=msg.agent_state,
                )
            )
        elif isinstance(msg, GcsHeartbeat):  # from a GCS id: the link drops every other one
            self.gcs_wd.heartbeat(time.monotonic())

    # ------------------------------------------------------------------------------ commands
    def _execute(self, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        """Run one command (CommandReceiver calls this once per command id).

        Only a GCS id gets here (the link's sender policy), so a command also proves the GCS alive.
        """
        self.gcs_wd.heartbeat(time.monotonic())
        self.last_cmd_id = cmd.cmd_id
        snap = self.ap.snapshot()
        out = decide(
            cmd, self.sm, self.motion, self.cfg, self.vid, healthy=snap.connected and snap.health_ok
        )
        status, reason = self._carry_out(out, cmd, sender)
        self.event(
            "command",
            f"{cmd.kind.value} id={cmd.cmd_id} {status.value}" + (f": {reason}" if reason else ""),
        )
        return status, reason

    def _carry_out(self, out: CommandOutcome, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        if out.land_now:
            self._land_now()  # at once, before anything else (the ack follows)
        if out.motion is not None:
            self.motion = out.motion
        if out.takeoff:
            self.sup = self.sup.new_sortie()
            self._takeoff_cmd = (cmd.cmd_id, sender)
        if out.params is not None:
            self.params = out.params
            self.fanout.set_comm_range(self.params.comm_range)
            self.params_version = int(cmd.version or 0)
        for kind, detail in out.events:
            self.event(kind, detail)
        d = out.decision
        if out.status is AckStatus.ACCEPTED and d is not None:
            if d.changed:
                self._set_failsafe("")  # an operator decision supersedes the last failsafe
            if d.action is not None:
                self._start_action(d.action)
        return out.status, out.reason

    # ------------------------------------------------------------------------------ actions
    def _start_action(self, action: Action) -> None:
        if action == Action.START_OFFBOARD:
            self._enter_formation()
        if self._action_task is not None and not self._action_task.done():
            self._action_task.cancel()  # a newer decision wins (e.g. LAND during arming)
        self._action_task = self._spawn(self._run_action(action), f"action:{action.value}")

    def _set_target(self, target: tuple[float, float]) -> None:
        self.motion = dataclasses.replace(self.motion, target=target)

    def _enter_formation(self) -> None:
        own = self.own
        if self.motion.target is None and own is not None:
            nbrs = self.nbrs.select(time.time(), (own.x, own.y), self.params.comm_range)
            self._set_target(centroid(np.array([own.x, own.y]), nbrs))
            x, y = self.motion.target or (math.nan, math.nan)
            self.event("info", f"no target given: using the centroid ({x:.2f}, {y:.2f})")
        hdg = self.ap.heading_deg()
        self.yaw_deg = hdg if math.isfinite(hdg) else 0.0
        self.prev_cmd = np.zeros(2)

    async def _run_action(self, action: Action) -> None:
        ap = self.ap
        try:
            if action == Action.TAKEOFF:
                try:
                    await ap.set_takeoff_altitude(self.motion.takeoff_alt)
                except AutopilotError as exc:
                    self.event("info", f"takeoff altitude not set ({exc}); autopilot default")
                left = await ap.select_arming_mode(ARM_MODE_CONFIRM_S)
                if left:
                    self.event(
                        "info",
                        f"autopilot was in {left} on the ground: Hold selected before arming",
                    )
                await ap.arm()
                await ap.takeoff()
            elif action == Action.START_OFFBOARD:
                ap.set_velocity_ned(0.0, 0.0, 0.0, self.yaw_deg)
                await ap.start_offboard()
                self.sup = self.sup.offboard_started(time.monotonic())
            elif action == Action.HOLD:
                await ap.hold()
            elif action == Action.LAND:
                await ap.land()
            elif action == Action.RETURN:
                await ap.return_to_launch()
            elif action == Action.KILL:
                await ap.kill()
            elif action == Action.EMERGENCY_LAND:
                pass  # Land was sent at once by _land_now; the telemetry task re-asserts it
        except AutopilotError as exc:
            self.event("info", f"autopilot refused {action.value}: {exc}")
            d = self.sm.action_failed(action, str(exc))
            if action == Action.START_OFFBOARD:
                self._set_failsafe("offboard_lost")
            if d.action is not None:
                self._start_action(d.action)

    def _land_now(self) -> None:
        """Send Land now (the command leaves before this returns); the answer is awaited."""
        self.sup = self.sup.land_sent(time.monotonic())
        try:
            fut = self.ap.land_now()
        except AutopilotError as exc:
            self.event("info", f"emergency land not sent: {exc}")
            return
        self._spawn(self._land_answer(fut), "land-now")

    async def _land_answer(self, fut: asyncio.Future[None]) -> None:
        try:
            await fut
        except AutopilotError as exc:
            self.event("info", f"emergency land not acknowledged yet: {exc}")

    # ------------------------------------------------------------------------------ failsafes
    def _set_failsafe(self, reason: str) -> None:
        self.failsafe = reason

    def _apply_failsafe(self, reason: str, action: str) -> None:
        d = self.sm.failsafe(reason, action)
        self._set_failsafe(reason)
        self.event(
            "failsafe",
            f"{reason} -> {action}" + ("" if d.accepted else f" (no change: {d.reason})"),
        )
        if d.accepted and d.action is not None:
            self._start_action(d.action)

    def _carry_out_supervision(self, actions: Iterable[sv.SupervisionAction]) -> None:
        """Carry out supervision's answer, in order (agent/supervision.py)."""
        for act in actions:
            if isinstance(act, sv.Failsafe):
                self._apply_failsafe(act.reason, act.action)
            elif isinstance(act, sv.Observe):
                if act.adopt:
                    self.sm.adopt(act.obs)
                self.sm.observe(act.obs)
            elif isinstance(act, sv.Reassert):
                self._start_action(act.action)
            elif isinstance(act, sv.LandNow):
                self._land_now()
            elif isinstance(act, sv.Note):
                self.event("info", act.detail)
            elif isinstance(act, sv.ClearFailsafe):
                self._set_failsafe("")

    def _on_loop_stall(self, late_by: float) -> None:
        """Watchdog thread: Hold at once from this thread, then tell the event loop."""
        try:
            self.ap.hold_now()
            held = "hold sent"
        except AutopilotError as exc:
            held = f"hold failed: {exc}"
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._stall_reported, late_by, held)

    def _stall_reported(self, late_by: float, held: str) -> None:
        self.event("info", f"control loop stalled {late_by:.2f} s; {held}")
        self._carry_out_supervision(sv.loop_stall())

    # ------------------------------------------------------------------------------ tasks
    async def _telemetry_task(self) -> None:
        while True:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), 0.1)
            self._wake.clear()
            self._supervise(self.ap.snapshot(), time.monotonic())

    def _supervise(self, snap: Snapshot, now: float) -> None:
        out = sv.supervise(
            snap, now, self.cfg.agent, self.sm.state, self.sup, self.motion.takeoff_alt
        )
        self.sup = out.memory  # first: carrying out the actions may update it (transitions)
        self._carry_out_supervision(out.actions)

    async def _watchdog_task(self) -> None:
        while True:
            await asyncio.sleep(0.1)
            self._note_refused()
            lvl = self.gcs_wd.escalation(time.monotonic())
            self._carry_out_supervision(sv.gcs_loss(lvl, self.sm.state, self.failsafe))

    def _note_refused(self) -> None:
        """Name the nodes whose datagrams the link refused (e.g. commands from a non-GCS id)."""
        now = time.monotonic()
        if self.link is None or now - self._refused_t < REFUSED_NOTE_S:
            return
        total = self.link.stats.drops[DropReason.UNAUTHORIZED]
        if total == self._refused_total:  # nothing new refused: no need to look at every peer
            return
        self._refused_total = total
        new = {
            sid: p.unauthorized
            for sid, p in self.link.stats.peers.items()
            if p.unauthorized > self._refused_noted.get(sid, 0)
        }
        if not new:
            return
        self._refused_t = now
        self._refused_noted.update(new)
        parts = ", ".join(f"node {sid}: {n}" for sid, n in sorted(new.items()))
        self.event(
            "info",
            f"refused datagrams from nodes that may not send them (total so "
            f"far {parts}); commands are taken from GCS id(s) "
            f"{','.join(map(str, sorted(self.gcs_ids)))} only",
        )

    async def _control_task(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period
        scheduled = loop.time()
        last = time.monotonic()
        timing = self.timing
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
                self._tick_failed(exc)
                continue
            self.loop_wd.beat(now)

    def _tick_failed(self, exc: Exception) -> None:
        self._tick_errors += 1
        watched = sv.stall_watched(self.sm.state)
        if self._tick_errors <= 3 or watched:
            log.error("control tick failed", exc_info=exc)
            self.event("info", f"control tick failed: {exc!r}")
        if watched:
            self._carry_out_supervision(sv.loop_stall())

    def _tick(self, dt: float) -> None:
        snap = self.ap.snapshot()
        now_m = time.monotonic()
        own = self._own_from(snap, now_m)
        if own is not None and snap.position_t != self._vbias_t:
            self._vbias_t = snap.position_t
            self.vbias.update(snap.position_t, own.x, own.y, own.vx, own.vy)
        if own is not None and self.vbias.enabled:
            bx, by = self.vbias.bias
            own = Own(own.x, own.y, own.z, own.vx + bx, own.vy + by, own.vz, own.wall_t, (bx, by))
        self.own = own
        wall = time.time()
        nbrs = (
            self.nbrs.select(wall, (own.x, own.y) if own else (0.0, 0.0), self.params.comm_range)
            if own
            else None
        )
        self.last_nbrs = nbrs
        if nbrs is not None and nbrs.ids:
            self.timing.nbr_ages.extend(nbrs.age.tolist())
        step = LastStep()
        plan = self.motion.plan
        if self.sm.state == FlightState.FORMATION and plan is not None:
            if self.motion.target is None and own is not None and nbrs is not None:
                self._set_target(centroid(np.array([own.x, own.y]), nbrs))  # no position at entry
                x, y = self.motion.target or (math.nan, math.nan)
                self.event("info", f"target from the centroid ({x:.2f}, {y:.2f})")
            target = self.motion.target
            if own is not None and nbrs is not None and target is not None:
                out = control_step(
                    self.vid,
                    np.array([own.x, own.y]),
                    np.array([own.vx, own.vy]),
                    own.z,
                    self.motion.z_target,
                    plan,
                    nbrs,
                    target,
                    self.prev_cmd,
                    max(dt, 1e-3),
                    capped(self.params, self.motion.speed_cap),
                )
                step = LastStep(out.cmd, out.slot, out.offset, out.members)
                self.prev_cmd = np.array(out.cmd[:2])
            else:
                step = dataclasses.replace(step, cmd=(0.0, 0.0, 0.0))  # no own position: stop
                self.prev_cmd = np.zeros(2)
            cmd = step.cmd
            if own is not None:  # the autopilot holds its velocity estimate: ask for what it misses
                cmd = (cmd[0] - own.bias[0], cmd[1] - own.bias[1], cmd[2])
                step = dataclasses.replace(step, cmd=cmd)
            try:
                self.ap.set_velocity_ned(*enu_to_ned(*cmd), self.yaw_deg)
            except AutopilotError as exc:
                self.event("info", f"setpoint not sent: {exc}")
        self.last = step
        self._log_row(snap, own, nbrs, dt)

    def _own_from(self, snap: Snapshot, now_m: float) -> Own | None:
        if (
            not math.isfinite(snap.position_t)
            or now_m - snap.position_t > self.cfg.agent.position_timeout_s
        ):
            return None
        if not (
            math.isfinite(snap.lat) and math.isfinite(snap.lon) and math.isfinite(snap.alt_amsl)
        ):
            return None
        x, y, z = self.frame.geodetic_to_enu(snap.lat, snap.lon, snap.alt_amsl)
        vx, vy, vz = ned_to_enu(*snap.vel_ned)
        return Own(x, y, z, vx, vy, vz, time.time() - (now_m - snap.position_t))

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
                self.motion,
                self.last,
                self.timing.missed,
                self.failsafe,
                self.params_version,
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
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._report_now.wait(), period)
            self._report_now.clear()
            msg = self.vehicle_state()
            if self.link is not None and not self.link.closed:
                own = self.own
                peers = self.fanout.due(time.monotonic(), (own.x, own.y) if own else None)
                self.link.send_many(msg, [gcs, *peers])

    def vehicle_state(self) -> VehicleState:
        """The VehicleState this agent reports now."""
        self.state_seq += 1
        return vehicle_state(
            self.vid,
            time.time(),
            self.ap.snapshot(),
            self.own,
            self.sm.state,
            self.motion,
            self.last_nbrs,
            self.link.stats if self.link is not None else None,
            self.timing.percentiles(time.monotonic()),
            self.state_seq,
            self.params_version,
            self.last_cmd_id,
            self.failsafe,
            self.timing.missed,
        )
