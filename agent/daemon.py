"""The per-vehicle daemon: a few named asyncio tasks around one state machine.

Tasks (named, so a stuck one shows up by name in a dump):
- `telemetry`  supervises the autopilot snapshot: state-machine observations, offboard loss,
               position / autopilot-link / battery failsafes, Land re-assertion after LAND_ALL.
- `control`    the fixed-rate loop: CVPF -> velocity setpoint, one log row per tick, measures
               its own period and counts missed deadlines.
- `state-tx`   broadcasts VehicleState to the GCS and every other vehicle.
- `watchdog`   GCS heartbeat loss (T1 hold, T2 land) and a note of datagrams refused from
               nodes with no business sending them; the loop-stall watchdog is a thread
               (`loop-watchdog`) so it also catches a blocked event loop.
- `flightlog`  flushes the CSV at 2 Hz even when the loop is stalled.
Link receive is callbacks (LinkEndpoint -> CommandReceiver / neighbour table / heartbeats).
The endpoint takes commands and GCS heartbeats only from the configured GCS id(s) and states
only from the other vehicles of the swarm: every node holds the swarm key, so the node id is
what says who may command (anything else is dropped and counted as `unauthorized`).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import os
import signal
import time
from collections import deque
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.autopilot import Autopilot, Snapshot
from agent.controller import FormationPlan, FormationPlanError, capped, centroid, control_step
from agent.frames import SwarmFrame, enu_to_ned, ned_to_enu
from agent.neighbours import NeighbourSet, NeighbourState, NeighbourTable
from agent.states import (
    AIRBORNE_STATES,
    Action,
    Decision,
    FlightState,
    FlightStateMachine,
    Observation,
    Transition,
)
from agent.velocity_bias import VelocityBiasObserver
from agent.watchdog import GcsLossLevel, GcsLossWatchdog, LoopStallWatchdog, WatchdogThread
from cvpf import CvpfParamError, CvpfParams
from duss.errors import AutopilotError
from flightlog import EventLogWriter, FlightLogWriter, vehicle_log_path
from swarmconfig import SwarmConfig
from swarmlink import (
    KILL_CONFIRM,
    AckStatus,
    Command,
    CommandKind,
    CommandReceiver,
    GcsHeartbeat,
    Impairment,
    LinkEndpoint,
    SwarmKey,
    VehicleState,
    carrier_for,
    load_key,
)

log = logging.getLogger("duss.agent")

#: Extra log columns beyond flightlog's standard ones. vbias_x/y: the velocity-bias observer's
#: estimate (agent/velocity_bias.py); vx/vy are the autopilot's reported velocity, the law and
#: the neighbours use vx + vbias_x, and cmd_vx is the setpoint sent (the law's command - vbias).
EXTRA_COLUMNS = ("failsafe", "offset_x", "offset_y", "members", "cvpf_version", "vbias_x",
                 "vbias_y")
#: LAND_ALL: re-send Land this often while the autopilot is not in Land and still flying.
LAND_REASSERT_S = 1.0
#: After offboard start (acked), the autopilot must report OFFBOARD within this long: the mode
#: comes only with the 1 Hz heartbeat, which can lag by seconds on a loaded machine.
OFFBOARD_CONFIRM_S = 5.0
#: Health marker in VehicleState.health when the agent has no own position: peers skip it.
NO_POSITION = "no_position"
#: At start, wait this long at most for the autopilot's mode and landed state before judging
#: whether we were started over a flying vehicle.
ADOPT_WAIT_S = 5.0
#: How often the reported timing percentiles are recomputed.
STATS_PERIOD_S = 1.0
#: Peers farther than FAR_FACTOR x comm_range get our state at FAR_RATE_HZ only: they are not
#: neighbours (paper eq. 1), and every state costs each receiver a verify + decode, which makes
#: all-to-all reporting O(N^2) for a swarm simulated on one machine.
FAR_FACTOR = 1.2
FAR_RATE_HZ = 1.0
#: How often at most the agent notes datagrams refused from unauthorized nodes in its events.
REFUSED_NOTE_S = 10.0
#: Before arming, a mode other than Hold must give way to Hold within this long (the mode is
#: confirmed by the autopilot's 1 Hz heartbeat, so allow for a loaded machine).
ARM_MODE_CONFIRM_S = 5.0
#: Environment variable that enables the test hooks (SIGUSR1 freezes/unfreezes the loop).
TEST_HOOKS_ENV = "DUSS_TEST_HOOKS"


def swarm_key(cfg: SwarmConfig) -> SwarmKey:
    """The config's swarm key (field: key file required; sitl: dev key from the name)."""
    return load_key(cfg.key_file, cfg.kind, dev_name=cfg.name)


def link_impairment(cfg: SwarmConfig) -> Impairment | None:
    """The configured swarm-link impairment (demo/tests), None for a clean link."""
    if cfg.link.delay is None and cfg.link.loss is None:
        return None
    imp = Impairment.parse(loss=cfg.link.loss, delay=cfg.link.delay, seed=cfg.link.seed or 0)
    return None if imp.is_null else imp


@dataclass
class Own:
    """The vehicle's own state in the swarm frame, from the newest telemetry.

    vx, vy are the velocity the position moves at: the autopilot's report plus `bias`, the
    velocity-bias observer's estimate of what that report misses (zero when it is off)."""

    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    wall_t: float  # wall-clock time of the position sample
    bias: tuple[float, float] = (0.0, 0.0)


def _p50_p99(values: deque[float]) -> tuple[float, float]:
    if not values:
        return 0.0, 0.0
    p50, p99 = np.percentile(np.fromiter(values, float, len(values)), (50, 99))
    return float(p50), float(p99)


class Agent:
    """One vehicle's daemon. `await run(stop)` until `stop` is set; logs are closed on exit."""

    def __init__(
        self,
        cfg: SwarmConfig,
        vid: int,
        *,
        run_dir: Path,
        epoch: float,
        key: SwarmKey,
        autopilot: Autopilot,
        test_hooks: bool = False,
    ) -> None:
        self.cfg = cfg
        self.vid = vid
        self.vcfg = cfg.vehicle(vid)
        self.run_dir = run_dir
        self.epoch = epoch
        self.key = key
        self.ap = autopilot
        self.test_hooks = test_hooks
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
        self.vehicle_ids = cfg.vehicle_ids
        self.gcs_ids = cfg.gcs_ids
        self._refused_noted: dict[int, int] = {}  # sender -> unauthorized count already noted
        self._refused_t = -math.inf
        # Formation and motion.
        self.plan: FormationPlan | None = None
        self.target: tuple[float, float] | None = None
        self.speed_cap: float | None = None
        self.z_target = cfg.altitude
        self.prev_cmd = np.zeros(2)
        self.yaw_deg = 0.0
        self.last_cmd: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self.last_slot: tuple[float, float] = (math.nan, math.nan)
        self.last_offset: tuple[float, float] = (math.nan, math.nan)
        self.last_members: tuple[int, ...] = ()
        self.last_nbrs: NeighbourSet | None = None
        # Supervision state.
        self.own: Own | None = None
        self.failsafe = ""
        self.last_cmd_id = 0
        self.takeoff_alt = cfg.altitude
        self._takeoff_cmd: tuple[int, int] | None = None  # (cmd_id, sender) awaiting DONE
        self._seen_takeoff_mode = False
        self._offboard_t0: float | None = None
        self._offboard_seen = False
        self._last_land_t = -math.inf
        self._position_lost = False
        self._autopilot_lost = False
        self._battery_low = False
        self._adopted = False
        self._started_t = time.monotonic()
        # Timing.
        self.periods: deque[float] = deque(maxlen=400)
        self.missed = 0
        self._tick_errors = 0
        self.nbr_ages: deque[float] = deque(maxlen=400)
        self.vbias = VelocityBiasObserver(a.velocity_bias_bw, a.velocity_bias_max)
        self._vbias_t = math.nan
        self._stats_t = -math.inf
        self._stats: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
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
        self._unfrozen = asyncio.Event()
        self._unfrozen.set()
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
            self._offboard_t0 = None
        if self._takeoff_cmd is not None and self.receiver is not None:
            cmd_id, sender = self._takeoff_cmd
            if tr.new == FlightState.HOVERING:
                self._takeoff_cmd = None
                self.receiver.complete(cmd_id, sender)
            elif tr.new not in (FlightState.ARMING, FlightState.TAKING_OFF):
                self._takeoff_cmd = None
                self.receiver.complete(cmd_id, sender, f"takeoff ended in {tr.new.value}: "
                                       f"{tr.reason}", AckStatus.REJECTED)  # fmt: skip

    # ------------------------------------------------------------------------------ start
    async def open_link(self) -> None:
        """Bind the swarm link first: a busy port fails before we wait for the autopilot."""
        self._loop = asyncio.get_running_loop()
        allow = {Command: self.gcs_ids, GcsHeartbeat: self.gcs_ids,
                 VehicleState: frozenset(self.roster)}  # fmt: skip
        self.link = await LinkEndpoint.open(
            self.vid, self.vcfg.link_addr, self.key, link_impairment(self.cfg),
            on_message=self._on_message, allow=allow,
            zenoh=carrier_for(self.cfg.name, self.vid, self.cfg.nodes(), self.cfg.link),
        )
        self.receiver = CommandReceiver(self.link, self._execute, vehicle_id=self.vid)

    def open_logs(self) -> Path:
        """Create the flight log and join the run's events.csv; returns the log path."""
        path = vehicle_log_path(self.run_dir, self.vid)
        self.flog = FlightLogWriter(
            path, EXTRA_COLUMNS, vehicle=self.vid, flush_interval=0.5,
        )
        self.events = EventLogWriter(self.run_dir / "events.csv")
        self.ap.on_change = self._autopilot_changed
        imp = self.link.impairment if self.link is not None else None
        self.event("info", f"agent {self.vid} up: autopilot {self.ap.url}, link "
                           f"{self.vcfg.link_host}:{self.vcfg.link_port}, "
                           f"impairment {imp.describe() if imp else 'none'}")  # fmt: skip
        return path

    async def run(self, stop: asyncio.Event) -> None:
        """Run the tasks until `stop` is set (open_link and open_logs first)."""
        assert self._loop is not None and self.flog is not None
        self._watchdog_thread = WatchdogThread(
            self.loop_wd, armed=lambda: self.sm.state == FlightState.FORMATION,
            on_stall=self._on_loop_stall,
        )
        self._watchdog_thread.start()
        if self.test_hooks:
            self._loop.add_signal_handler(signal.SIGUSR1, self._toggle_freeze)
        specs: list[tuple[str, Callable[[], Coroutine[Any, Any, None]]]] = [
            ("telemetry", self._telemetry_task), ("control", self._control_task),
            ("state-tx", self._state_tx_task), ("watchdog", self._watchdog_task),
            ("flightlog", self._flightlog_task),
        ]  # fmt: skip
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
        if self.test_hooks and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_signal_handler(signal.SIGUSR1)
        if self.link is not None:
            self.link.close()
        if self.flog is not None:
            # One last row: the state the GCS was last told (sent at once on every change) is
            # then also the log's last word, e.g. landed and disarmed just before a stop.
            try:
                snap = self.ap.snapshot()
                self._log_row(snap, self._own_from(snap, time.monotonic()), self.last_nbrs,
                              math.nan)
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
        self.event("info", f"stream rates set (position {hz:g} Hz)"
                           + (f"; refused: {bad}" if bad else ""))  # fmt: skip

    # ------------------------------------------------------------------------------ link rx
    def _on_message(self, msg: Any, sender: int, addr: tuple[str, int]) -> None:
        if isinstance(msg, VehicleState):
            if NO_POSITION in msg.health:  # the link takes states from the other vehicles only
                return
            self.nbrs.update(NeighbourState(
                vid=sender, t=msg.timestamp, x=msg.position[0], y=msg.position[1],
                z=msg.position[2], vx=msg.velocity[0], vy=msg.velocity[1],
                offset=msg.offset if msg.slot >= 0 else None, state=msg.agent_state,
            ))  # fmt: skip
        elif isinstance(msg, GcsHeartbeat):  # from a GCS id: the link drops every other one
            self.gcs_wd.heartbeat(time.monotonic())

    # ------------------------------------------------------------------------------ commands
    def _execute(self, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        """Run one command (CommandReceiver calls this once per command id).

        Only a GCS id gets here (the link's sender policy), so a command also proves the GCS alive.
        """
        self.gcs_wd.heartbeat(time.monotonic())
        self.last_cmd_id = cmd.cmd_id
        status, reason = self._decide(cmd, sender)
        self.event("command", f"{cmd.kind.value} id={cmd.cmd_id} {status.value}"
                              + (f": {reason}" if reason else ""))  # fmt: skip
        return status, reason

    def _decide(self, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        kind = cmd.kind
        snap = self.ap.snapshot()
        if kind is CommandKind.SET_PARAMS:
            return self._set_params(cmd)
        if kind is CommandKind.LAND_ALL:
            d = self.sm.command("land_all")
            if d.action == Action.EMERGENCY_LAND:
                self._land_now()  # at once, before anything else (the ack follows)
            return self._finish(d)
        if kind is CommandKind.KILL:
            return self._finish(self.sm.command("kill", confirmed=cmd.confirm == KILL_CONFIRM))
        if kind is CommandKind.TAKEOFF:
            d = self.sm.command("takeoff", healthy=snap.connected and snap.health_ok)
            if d.accepted:
                self.takeoff_alt = float(cmd.altitude or self.cfg.altitude)
                self._seen_takeoff_mode = False
                self._takeoff_cmd = (cmd.cmd_id, sender)
                self._new_sortie()
            return self._finish(d)
        if kind is CommandKind.SET_FORMATION:
            try:
                slots = dict(cmd.slots) or {v: i for i, v in enumerate(sorted(self.vehicle_ids))}
                plan = FormationPlan.build(cmd.shape or "", float(cmd.spacing or 0.0),
                                           float(cmd.heading_deg or 0.0), slots,
                                           cmd.version or 0)  # fmt: skip
            except FormationPlanError as exc:
                return AckStatus.REJECTED, f"set_formation: {exc}"
            if self.vid not in plan.slots:
                return AckStatus.REJECTED, f"set_formation: vehicle {self.vid} has no slot"
            d = self.sm.command("set_formation")
            if d.accepted:
                self.plan = plan
                if cmd.target is not None:
                    self.target = (float(cmd.target[0]), float(cmd.target[1]))
                self.event("formation", f"{plan.shape} spacing={plan.spacing:g} "
                           f"heading={plan.heading_deg:g} slot={plan.slots[self.vid]} "
                           f"of {len(plan.slots)} version={plan.version}")  # fmt: skip
            return self._finish(d)
        if kind is CommandKind.GOTO:
            d = self.sm.command("goto")
            if d.accepted:
                assert cmd.x is not None and cmd.y is not None
                self.target = (float(cmd.x), float(cmd.y))
                self.speed_cap = cmd.speed
                if cmd.altitude is not None:
                    self.z_target = float(cmd.altitude)
                if self.plan is None or self.vid not in self.plan.slots:
                    f = self.cfg.formation
                    self.plan = FormationPlan.by_id(f.shape, f.spacing, f.heading_deg,
                                                    self.vehicle_ids)  # fmt: skip
                self.event("goto", f"x={cmd.x:g} y={cmd.y:g} speed={cmd.speed}")
            return self._finish(d)
        name = {CommandKind.HOLD: "hold", CommandKind.LAND: "land", CommandKind.RETURN: "return",
                CommandKind.START_MISSION: "start_mission",
                CommandKind.STOP_MISSION: "stop_mission"}[kind]  # fmt: skip
        return self._finish(self.sm.command(name))

    def _new_sortie(self) -> None:
        """A takeoff starts a new sortie: nothing of the last one's motion carries over."""
        self.plan = None
        self.target = None
        self.speed_cap = None
        self.z_target = self.cfg.altitude
        self._battery_low = False  # re-armed: a still-low battery triggers its failsafe again

    def _finish(self, d: Decision) -> tuple[AckStatus, str]:
        if not d.accepted:
            return AckStatus.REJECTED, d.reason
        if d.changed:
            self._set_failsafe("")  # an operator decision supersedes the last failsafe
        if d.action is not None:
            self._start_action(d.action)
        return AckStatus.ACCEPTED, ""

    def _set_params(self, cmd: Command) -> tuple[AckStatus, str]:
        merged = {**self.cfg.cvpf.to_mapping(), **dict(cmd.params)}
        try:
            base = CvpfParams.from_mapping(merged)
            v = self.vcfg
            over = {k: x for k, x in (("v_limit", v.v_limit), ("a_max", v.a_max)) if x is not None}
            params = base.with_overrides(**over) if over else base
        except CvpfParamError as exc:
            return AckStatus.REJECTED, f"set_params: {exc}"
        self.params = params
        self.params_version = int(cmd.version or 0)
        self.event("info", f"cvpf parameters version {self.params_version}: {dict(cmd.params)}")
        return AckStatus.ACCEPTED, ""

    # ------------------------------------------------------------------------------ actions
    def _start_action(self, action: Action) -> None:
        if action == Action.START_OFFBOARD:
            self._enter_formation()
        if self._action_task is not None and not self._action_task.done():
            self._action_task.cancel()  # a newer decision wins (e.g. LAND during arming)
        self._action_task = self._spawn(self._run_action(action), f"action:{action.value}")

    def _enter_formation(self) -> None:
        own = self.own
        if self.target is None and own is not None:
            nbrs = self.nbrs.select(time.time(), (own.x, own.y), self.params.comm_range)
            self.target = centroid(np.array([own.x, own.y]), nbrs)
            self.event("info", f"no target given: using the centroid "
                               f"({self.target[0]:.2f}, {self.target[1]:.2f})")  # fmt: skip
        hdg = self.ap.heading_deg()
        self.yaw_deg = hdg if math.isfinite(hdg) else 0.0
        self.prev_cmd = np.zeros(2)

    async def _run_action(self, action: Action) -> None:
        ap = self.ap
        try:
            if action == Action.TAKEOFF:
                try:
                    await ap.set_takeoff_altitude(self.takeoff_alt)
                except AutopilotError as exc:
                    self.event("info", f"takeoff altitude not set ({exc}); autopilot default")
                left = await ap.select_arming_mode(ARM_MODE_CONFIRM_S)
                if left:
                    self.event("info", f"autopilot was in {left} on the ground: Hold selected "
                                       "before arming")  # fmt: skip
                await ap.arm()
                await ap.takeoff()
            elif action == Action.START_OFFBOARD:
                ap.set_velocity_ned(0.0, 0.0, 0.0, self.yaw_deg)
                await ap.start_offboard()
                self._offboard_t0 = time.monotonic()
                self._offboard_seen = False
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
        self._last_land_t = time.monotonic()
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
        self.event("failsafe", f"{reason} -> {action}"
                               + ("" if d.accepted else f" (no change: {d.reason})"))  # fmt: skip
        if d.accepted and d.action is not None:
            self._start_action(d.action)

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
        self._apply_failsafe("loop_stall", "hold")

    def _toggle_freeze(self) -> None:
        if self._unfrozen.is_set():
            self._unfrozen.clear()
            self.event("info", "test hook: control loop frozen")
        else:
            self._unfrozen.set()
            self.event("info", "test hook: control loop unfrozen")

    # ------------------------------------------------------------------------------ tasks
    async def _telemetry_task(self) -> None:
        while True:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), 0.1)
            self._wake.clear()
            self._supervise(self.ap.snapshot(), time.monotonic())

    def _supervise(self, snap: Snapshot, now: float) -> None:
        a = self.cfg.agent
        state = self.sm.state
        airborne = state in AIRBORNE_STATES
        # Autopilot link.
        # Silence of every stream, not MAVSDK's heartbeat-only `connected` flag: heartbeats
        # (1 Hz) can lag under load while positions still flow.
        silent = now - snap.last_heard_t if math.isfinite(snap.last_heard_t) else math.inf
        lost = silent > a.autopilot_timeout_s
        if lost and not self._autopilot_lost:
            self._autopilot_lost = True
            if airborne:
                self._apply_failsafe("autopilot_lost", "hold")
        elif not lost and self._autopilot_lost:
            self._autopilot_lost = False
            self.event("info", "autopilot link back")
            reassert = {FlightState.HOLD: Action.HOLD, FlightState.LANDING: Action.LAND,
                        FlightState.RETURNING: Action.RETURN}.get(self.sm.state)  # fmt: skip
            if reassert is not None:
                self._start_action(reassert)
        if lost:
            return
        if snap.flight_mode == "TAKEOFF":
            self._seen_takeoff_mode = True
        reached = (
            math.isfinite(snap.rel_alt) and snap.rel_alt >= self.takeoff_alt - max(0.5, 0.1 * self.takeoff_alt)
        ) or (self._seen_takeoff_mode and snap.flight_mode == "HOLD")
        obs = Observation(snap.armed, snap.in_air, snap.flight_mode, reached)
        if not self._adopted:
            unknown = snap.flight_mode == "UNKNOWN" or snap.landed_state == "UNKNOWN"
            if unknown and now - self._started_t < ADOPT_WAIT_S:
                return  # no heartbeat / landed state yet: armed and in_air are not known
            self._adopted = True
            self.sm.adopt(obs)
        self.sm.observe(obs)
        state = self.sm.state
        airborne = state in AIRBORNE_STATES
        # Offboard rejected or dropped by the autopilot while we fly the formation.
        if state == FlightState.FORMATION and self._offboard_t0 is not None:
            if snap.flight_mode == "OFFBOARD":
                self._offboard_seen = True
            elif self._offboard_seen or now - self._offboard_t0 > OFFBOARD_CONFIRM_S:
                self._offboard_t0 = None
                self._apply_failsafe("offboard_lost", "hold")
        # Own position.
        stale = not math.isfinite(snap.position_t) or now - snap.position_t > a.position_timeout_s
        if stale and airborne and not self._position_lost:
            self._position_lost = True
            self._apply_failsafe("position_lost", a.position_loss_action)
        elif not stale and self._position_lost:
            self._position_lost = False
            self.event("info", "own position back")
        # Battery.
        low = 0.0 <= snap.battery < a.battery_low
        if low and airborne and not self._battery_low:
            self._battery_low = True
            self._apply_failsafe("battery_low", a.battery_action)
        # LAND_ALL: keep Land asserted until the autopilot is in Land or on the ground.
        if (
            state == FlightState.EMERGENCY_LAND
            and snap.flight_mode != "LAND"
            and (snap.armed or snap.in_air)
            and now - self._last_land_t >= LAND_REASSERT_S
        ):
            self._land_now()

    async def _watchdog_task(self) -> None:
        while True:
            await asyncio.sleep(0.1)
            self._note_refused()
            lvl = self.gcs_wd.escalation(time.monotonic())
            if lvl is None:
                continue
            if lvl == GcsLossLevel.OK:
                if self.failsafe.startswith("gcs_lost"):
                    self._set_failsafe("")
                self.event("info", "GCS heartbeats back")
            elif self.sm.state in AIRBORNE_STATES:
                if lvl == GcsLossLevel.HOLD:
                    self._apply_failsafe("gcs_lost_hold", "hold")
                else:
                    self._apply_failsafe("gcs_lost_land", "land")

    def _note_refused(self) -> None:
        """Name the nodes whose datagrams the link refused (e.g. commands from a non-GCS id)."""
        now = time.monotonic()
        if self.link is None or now - self._refused_t < REFUSED_NOTE_S:
            return
        new = {sid: p.unauthorized for sid, p in self.link.stats.peers.items()
               if p.unauthorized > self._refused_noted.get(sid, 0)}  # fmt: skip
        if not new:
            return
        self._refused_t = now
        self._refused_noted.update(new)
        parts = ", ".join(f"node {sid}: {n}" for sid, n in sorted(new.items()))
        self.event("info", f"refused datagrams from nodes that may not send them (total so "
                           f"far {parts}); commands are taken from GCS id(s) "
                           f"{','.join(map(str, sorted(self.gcs_ids)))} only")  # fmt: skip

    async def _control_task(self) -> None:
        loop = asyncio.get_running_loop()
        period = self.period
        scheduled = loop.time()
        last = time.monotonic()
        while True:
            scheduled += period
            delay = scheduled - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            if not self._unfrozen.is_set():
                await self._unfrozen.wait()
                scheduled = loop.time()
            late = loop.time() - scheduled
            if late > 0.5 * period:
                self.missed += 1
                if late > period:
                    scheduled = loop.time()  # skip the lost slots instead of bursting
            now = time.monotonic()
            dt = now - last
            last = now
            self.periods.append(dt)
            try:
                self._tick(dt)
            except Exception as exc:  # a broken tick must not look like a healthy loop
                self._tick_failed(exc)
                continue
            self.loop_wd.beat(now)

    def _tick_failed(self, exc: Exception) -> None:
        self._tick_errors += 1
        if self._tick_errors <= 3 or self.sm.state == FlightState.FORMATION:
            log.error("control tick failed", exc_info=exc)
            self.event("info", f"control tick failed: {exc!r}")
        if self.sm.state == FlightState.FORMATION:
            self._apply_failsafe("loop_stall", "hold")

    def _tick(self, dt: float) -> None:
        snap = self.ap.snapshot()
        now_m = time.monotonic()
        own = self._own_from(snap, now_m)
        if own is not None and snap.position_t != self._vbias_t:
            self._vbias_t = snap.position_t
            self.vbias.update(snap.position_t, own.x, own.y, own.vx, own.vy)
        if own is not None and self.vbias.enabled:
            bx, by = self.vbias.bias
            own = dataclasses.replace(own, vx=own.vx + bx, vy=own.vy + by, bias=(bx, by))
        self.own = own
        wall = time.time()
        nbrs = self.nbrs.select(wall, (own.x, own.y) if own else (0.0, 0.0),
                                self.params.comm_range) if own else None  # fmt: skip
        self.last_nbrs = nbrs
        if nbrs is not None and nbrs.ids:
            self.nbr_ages.extend(nbrs.age.tolist())
        cmd: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        slot = (math.nan, math.nan)
        offset = (math.nan, math.nan)
        members: tuple[int, ...] = ()
        state = self.sm.state
        if state == FlightState.FORMATION and self.plan is not None:
            if self.target is None and own is not None and nbrs is not None:
                self.target = centroid(np.array([own.x, own.y]), nbrs)  # no position at entry
                self.event("info", f"target from the centroid ({self.target[0]:.2f}, "
                                   f"{self.target[1]:.2f})")  # fmt: skip
            if own is not None and nbrs is not None and self.target is not None:
                out = control_step(
                    self.vid, np.array([own.x, own.y]), np.array([own.vx, own.vy]), own.z,
                    self.z_target, self.plan, nbrs, self.target, self.prev_cmd,
                    max(dt, 1e-3), capped(self.params, self.speed_cap),
                )
                cmd, slot, offset, members = out.cmd, out.slot, out.offset, out.members
                self.prev_cmd = np.array(cmd[:2])
            else:
                cmd = (0.0, 0.0, 0.0)  # no own position: stop (the failsafe follows)
                self.prev_cmd = np.zeros(2)
            if own is not None:  # the autopilot holds its velocity estimate: ask for what it misses
                cmd = (cmd[0] - own.bias[0], cmd[1] - own.bias[1], cmd[2])
            try:
                self.ap.set_velocity_ned(*enu_to_ned(*cmd), self.yaw_deg)
            except AutopilotError as exc:
                self.event("info", f"setpoint not sent: {exc}")
        self.last_cmd, self.last_slot, self.last_offset = cmd, slot, offset
        self.last_members = members
        self._log_row(snap, own, nbrs, dt)

    def _own_from(self, snap: Snapshot, now_m: float) -> Own | None:
        if not math.isfinite(snap.position_t) or now_m - snap.position_t > self.cfg.agent.position_timeout_s:
            return None
        if not (math.isfinite(snap.lat) and math.isfinite(snap.lon) and math.isfinite(snap.alt_amsl)):
            return None
        x, y, z = self.frame.geodetic_to_enu(snap.lat, snap.lon, snap.alt_amsl)
        vx, vy, vz = ned_to_enu(*snap.vel_ned)
        return Own(x, y, z, vx, vy, vz, time.time() - (now_m - snap.position_t))

    def _log_row(self, snap: Snapshot, own: Own | None, nbrs: NeighbourSet | None,
                 dt: float) -> None:  # fmt: skip
        if self.flog is None:
            return
        nan = math.nan
        plan = self.plan if self.sm.state == FlightState.FORMATION else None
        bias = own.bias if own else (nan, nan)
        self.flog.write({
            "t": self.t(), "mode": snap.flight_mode, "armed": snap.armed,
            "x": own.x if own else nan, "y": own.y if own else nan, "z": own.z if own else nan,
            "vx": own.vx - bias[0] if own else nan, "vy": own.vy - bias[1] if own else nan,
            "vz": own.vz if own else nan,
            "cmd_vx": self.last_cmd[0], "cmd_vy": self.last_cmd[1], "cmd_vz": self.last_cmd[2],
            "slot_x": self.last_slot[0], "slot_y": self.last_slot[1],
            "formation": plan.shape if plan else "",
            "neighbours": nbrs.ids if nbrs is not None else (),
            "state": self.sm.state.value, "in_air": snap.in_air, "battery": snap.battery,
            "target_x": self.target[0] if self.target and plan else nan,
            "target_y": self.target[1] if self.target and plan else nan,
            "loop_period": dt, "missed_deadlines": self.missed,
            "nbr_age_max": nbrs.max_age if nbrs is not None else nan,
            "spacing": plan.spacing if plan else nan,
            "failsafe": self.failsafe,
            "offset_x": self.last_offset[0], "offset_y": self.last_offset[1],
            "members": self.last_members, "cvpf_version": self.params_version,
            "vbias_x": bias[0], "vbias_y": bias[1],
        })  # fmt: skip

    async def _flightlog_task(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            if self.flog is not None:
                self.flog.flush()

    async def _state_tx_task(self) -> None:
        rate = self.cfg.link.state_rate_hz
        period = 1.0 / rate
        far_every = max(1, round(rate / FAR_RATE_HZ))
        k = 0
        while True:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._report_now.wait(), period)
            self._report_now.clear()
            k += 1
            msg = self.vehicle_state()
            if self.link is not None and not self.link.closed:
                self.link.send_many(msg, self._state_addrs(far_all=k % far_every == 0))

    def _state_addrs(self, far_all: bool) -> list[tuple[str, int]]:
        """The GCS and every peer, except far ones on most ticks (see FAR_FACTOR)."""
        addrs = [self.cfg.gcs_addr]
        own = self.own
        if far_all or own is None:
            addrs.extend(self.roster.values())
            return addrs
        limit2 = (FAR_FACTOR * self.params.comm_range) ** 2
        for vid, addr in self.roster.items():
            r = self.nbrs.latest(vid)
            if r is None or (r.x - own.x) ** 2 + (r.y - own.y) ** 2 <= limit2:
                addrs.append(addr)
        return addrs

    def vehicle_state(self) -> VehicleState:
        """The VehicleState this agent reports now."""
        snap = self.ap.snapshot()
        own = self.own
        health = list(snap.health_failing)
        if own is None:
            health.append(NO_POSITION)
        plan = self.plan if self.sm.state == FlightState.FORMATION else None
        nbrs = self.last_nbrs
        stats = self.link.stats if self.link is not None else None
        now_m = time.monotonic()
        if now_m - self._stats_t >= STATS_PERIOD_S:  # percentiles are not free: 1 Hz is plenty
            self._stats_t = now_m
            self._stats = (*_p50_p99(self.nbr_ages), *_p50_p99(self.periods))
        age50, age99, per50, per99 = self._stats
        self.state_seq += 1
        offset = plan.offset_of(self.vid) if plan else None
        return VehicleState(
            vehicle_id=self.vid,
            timestamp=own.wall_t if own else time.time(),
            position=(own.x, own.y, own.z) if own else (0.0, 0.0, 0.0),
            velocity=(own.vx, own.vy, own.vz) if own else (0.0, 0.0, 0.0),
            seq=self.state_seq,
            mode=snap.flight_mode,
            armed=snap.armed,
            in_air=snap.in_air,
            battery=snap.battery,
            health_ok=snap.health_ok and own is not None,
            health=tuple(health),
            agent_state=self.sm.state.value,
            formation=plan.shape if plan else "",
            slot=plan.slots.get(self.vid, -1) if plan else -1,
            offset=(float(offset[0]), float(offset[1])) if offset is not None else (0.0, 0.0),
            formation_version=plan.version if plan else 0,
            spacing=plan.spacing if plan else 0.0,
            target=self.target if plan and self.target else None,
            params_version=self.params_version,
            last_cmd_id=self.last_cmd_id,
            failsafe=self.failsafe,
            neighbours=nbrs.ids if nbrs is not None else (),
            link_sent=stats.sent if stats else 0,
            link_received=stats.received if stats else 0,
            link_loss_pct=stats.loss_pct if stats else 0.0,
            nbr_age_p50=age50,
            nbr_age_p99=age99,
            loop_p50_ms=per50 * 1000.0,
            loop_p99_ms=per99 * 1000.0,
            missed_deadlines=self.missed,
        )


def test_hooks_enabled() -> bool:
    return os.environ.get(TEST_HOOKS_ENV, "") == "1"

