"""Carrying out decisions on the autopilot: commands, supervision's actions and failsafes.

The decisions are pure and made elsewhere: what a command means by agent/commands.py, when a
failsafe fires by agent/supervision.py, what escalates to what by the state machine
(agent/states.py). `Executor` does what they answer, in order: it starts the autopilot action
of each accepted decision (a newer one cancels the one still running), sends Land at once for
LAND_ALL, applies and clears failsafes, completes a takeoff command when the vehicle hovers,
and puts the vehicle in Hold from the loop-stall watchdog's thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Coroutine, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent import supervision as sv
from agent.autopilot_client import AutopilotClient
from agent.commands import CommandOutcome, decide
from agent.controller import centroid
from agent.fanout import FanoutPlanner
from agent.neighbours import NeighbourTable
from agent.states import Action, FlightState, FlightStateMachine, Transition
from agent.tick import ControlState
from duss.errors import AutopilotError
from swarmconfig import SwarmConfig
from swarmlink import AckStatus, Command, CommandReceiver

log = logging.getLogger("duss.agent")

#: Before arming, a mode other than Hold must give way to Hold within this long (the mode is
#: confirmed by the autopilot's 1 Hz heartbeat, so allow for a loaded machine).
ARM_MODE_CONFIRM_S = 5.0
#: A takeoff asked for as soon as the autopilot is healthy waits this long for its arming
#: checks (PX4: ~1.7 s after the position estimate is valid) before it is refused.
ARMABLE_WAIT_S = 10.0

Note = Callable[[str, str], None]  # (kind, detail) -> the event log
Spawn = Callable[[Coroutine[Any, Any, Any], str], asyncio.Task[Any]]


@dataclass
class FailsafeState:
    """Supervision's memory, the failsafe reported (VehicleState.failsafe, the log's
    `failsafe` column; "" none) and the takeoff command waiting for its DONE ack."""

    sup: sv.Memory
    reason: str = ""
    takeoff_cmd: tuple[int, int] | None = None  # (cmd_id, sender)


class Executor:
    """Carries out one vehicle's decisions on its autopilot (`receiver` is set once the link
    is open, `loop` once the event loop runs: the stall watchdog thread posts to it)."""

    def __init__(
        self,
        cfg: SwarmConfig,
        vid: int,
        ap: AutopilotClient,
        sm: FlightStateMachine,
        control: ControlState,
        fs: FailsafeState,
        nbrs: NeighbourTable,
        fanout: FanoutPlanner,
        *,
        note: Note,
        spawn: Spawn,
    ) -> None:
        self.cfg = cfg
        self.vid = vid
        self.ap = ap
        self.sm = sm
        self.control = control
        self.fs = fs
        self.nbrs = nbrs
        self.fanout = fanout
        self.note = note
        self.spawn = spawn
        self.receiver: CommandReceiver | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._action_task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------------------ commands
    def command(self, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        """Decide one command and carry it out; the ack's status and reason."""
        snap = self.ap.snapshot()
        out = decide(
            cmd,
            self.sm,
            self.control.motion,
            self.cfg,
            self.vid,
            unready=snap.unready(),
        )
        status, reason = self._carry_out(out, cmd, sender)
        self.note(
            "command",
            f"{cmd.kind.value} id={cmd.cmd_id} {status.value}" + (f": {reason}" if reason else ""),
        )
        return status, reason

    def _carry_out(self, out: CommandOutcome, cmd: Command, sender: int) -> tuple[AckStatus, str]:
        c = self.control
        if out.land_now:
            self.land_now()  # at once, before anything else (the ack follows)
        if out.motion is not None:
            c.motion = out.motion
        if out.takeoff:
            self.fs.sup = self.fs.sup.new_sortie()
            self.fs.takeoff_cmd = (cmd.cmd_id, sender)
        if out.params is not None:
            c.params = out.params
            self.fanout.set_comm_range(c.params.comm_range)
            c.params_version = int(cmd.version or 0)
        for kind, detail in out.events:
            self.note(kind, detail)
        d = out.decision
        if out.status is AckStatus.ACCEPTED and d is not None:
            if d.changed:
                self.fs.reason = ""  # an operator decision supersedes the last failsafe
            if d.action is not None:
                self.start_action(d.action)
        return out.status, out.reason

    def transitioned(self, tr: Transition) -> None:
        """A state change: offboard is no longer watched outside formation flight, and a
        takeoff command is done (hovering) or rejected (anything but arming / taking off)."""
        fs = self.fs
        if tr.new != FlightState.FORMATION:
            fs.sup = dataclasses.replace(fs.sup, offboard_t0=None)
        if fs.takeoff_cmd is not None and self.receiver is not None:
            cmd_id, sender = fs.takeoff_cmd
            if tr.new == FlightState.HOVERING:
                fs.takeoff_cmd = None
                self.receiver.complete(cmd_id, sender)
            elif tr.new not in (FlightState.ARMING, FlightState.TAKING_OFF):
                fs.takeoff_cmd = None
                self.receiver.complete(
                    cmd_id,
                    sender,
                    f"takeoff ended in {tr.new.value}: {tr.reason}",
                    AckStatus.REJECTED,
                )

    # ------------------------------------------------------------------------------ actions
    def start_action(self, action: Action) -> None:
        if action == Action.START_OFFBOARD:
            self._enter_formation()
        if self._action_task is not None and not self._action_task.done():
            self._action_task.cancel()  # a newer decision wins (e.g. LAND during arming)
        self._action_task = self.spawn(self._run_action(action), f"action:{action.value}")

    def _enter_formation(self) -> None:
        c = self.control
        own = c.own
        if c.motion.target is None and own is not None:
            nbrs = self.nbrs.select(time.time(), (own.x, own.y), c.params.comm_range)
            c.motion = dataclasses.replace(
                c.motion, target=centroid(np.array([own.x, own.y]), nbrs)
            )
            x, y = c.motion.target or (math.nan, math.nan)
            self.note("info", f"no target given: using the centroid ({x:.2f}, {y:.2f})")
        c.entered_formation(self.ap.heading_deg())

    async def _run_action(self, action: Action) -> None:
        ap = self.ap
        try:
            if action == Action.TAKEOFF:
                try:
                    await ap.set_takeoff_altitude(self.control.motion.takeoff_alt)
                except AutopilotError as exc:
                    self.note("info", f"takeoff altitude not set ({exc}); autopilot default")
                left = await ap.select_arming_mode(ARM_MODE_CONFIRM_S)
                if left:
                    self.note(
                        "info",
                        f"autopilot was in {left} on the ground: Hold selected before arming",
                    )
                waited = await ap.wait_armable(ARMABLE_WAIT_S)
                if waited > 0.5:
                    self.note("info", f"waited {waited:.1f} s for the autopilot to be armable")
                await ap.arm()
                await ap.takeoff()
            elif action == Action.START_OFFBOARD:
                ap.set_velocity_ned(0.0, 0.0, 0.0, self.control.yaw_deg)
                await ap.start_offboard()
                self.fs.sup = self.fs.sup.offboard_started(time.monotonic())
            elif action == Action.HOLD:
                await ap.hold()
            elif action == Action.LAND:
                await ap.land()
            elif action == Action.RETURN:
                await ap.return_to_launch()
            elif action == Action.KILL:
                await ap.kill()
            elif action == Action.EMERGENCY_LAND:
                pass  # Land was sent at once by land_now; the telemetry task re-asserts it
        except AutopilotError as exc:
            self.note("info", f"autopilot refused {action.value}: {exc}")
            d = self.sm.action_failed(action, str(exc))
            if action == Action.START_OFFBOARD:
                self.fs.reason = "offboard_lost"
            if d.action is not None:
                self.start_action(d.action)

    def land_now(self) -> None:
        """Send Land now (the command leaves before this returns); the answer is awaited."""
        self.fs.sup = self.fs.sup.land_sent(time.monotonic())
        try:
            fut = self.ap.land_now()
        except AutopilotError as exc:
            self.note("info", f"emergency land not sent: {exc}")
            return
        self.spawn(self._land_answer(fut), "land-now")

    async def _land_answer(self, fut: asyncio.Future[None]) -> None:
        try:
            await fut
        except AutopilotError as exc:
            self.note("info", f"emergency land not acknowledged yet: {exc}")

    # ------------------------------------------------------------------------------ failsafes
    def _apply_failsafe(self, reason: str, action: str, send: bool = True) -> None:
        d = self.sm.failsafe(reason, action)
        if d.accepted:  # a refused one did not cause the state we are in: keep its cause
            self.fs.reason = reason
        detail = "" if send else " (the autopilot flies it already: not sent)"
        self.note(
            "failsafe",
            f"{reason} -> {action}" + (detail if d.accepted else f" (no change: {d.reason})"),
        )
        if d.accepted and d.action is not None and send:
            self.start_action(d.action)

    def supervision(self, actions: Iterable[sv.SupervisionAction]) -> None:
        """Carry out supervision's answer, in order (agent/supervision.py)."""
        for act in actions:
            if isinstance(act, sv.Failsafe):
                self._apply_failsafe(act.reason, act.action, act.send)
            elif isinstance(act, sv.Observe):
                if act.adopt:
                    self.sm.adopt(act.obs)
                self.sm.observe(act.obs)
            elif isinstance(act, sv.Reassert):
                self.start_action(act.action)
            elif isinstance(act, sv.LandNow):
                self.land_now()
            elif isinstance(act, sv.Note):
                self.note("info", act.detail)
            elif isinstance(act, sv.ClearFailsafe):
                self.fs.reason = ""

    def on_loop_stall(self, late_by: float) -> None:
        """Watchdog thread: Hold at once from this thread, then tell the event loop."""
        try:
            self.ap.hold_now()
            held = "hold sent"
        except AutopilotError as exc:
            held = f"hold failed: {exc}"
        loop = self.loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._stall_reported, late_by, held)

    def _stall_reported(self, late_by: float, held: str) -> None:
        self.note("info", f"control loop stalled {late_by:.2f} s; {held}")
        self.supervision(sv.loop_stall())

    def tick_failed(self, exc: Exception) -> None:
        """A control tick raised: logged (the first few, or any in formation flight), and in
        formation flight it is a loop stall (Hold)."""
        self.control.tick_errors += 1
        watched = sv.stall_watched(self.sm.state)
        if self.control.tick_errors <= 3 or watched:
            log.error("control tick failed", exc_info=exc)
            self.note("info", f"control tick failed: {exc!r}")
        if watched:
            self.supervision(sv.loop_stall())
