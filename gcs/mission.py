"""The mission runner and the `gcs.Mission` API for scripted flights.

A step sends its command (if any), checks that every vehicle accepted it, then polls the model
until its success condition holds or its timeout passes; a vehicle that later reports the command
failed (a takeoff that could not arm) ends the step at once with its reason. While waiting, every
step also checks the swarm's health: a vehicle that reports a failsafe, is killed or leaves the
air ends the mission with an error naming it. A vehicle that stops reporting is handled by the
mission's `on_vehicle_lost` policy: by default the mission goes on with the others (commands are
then addressed to them only). The mission file schema is in gcs.mission_file.

    async with Mission.connect(load_swarm("configs/sitl-3.yaml")) as m:
        await m.takeoff(10)
        await m.set_formation("triangle")
        await m.wait_formed(tolerance=0.5, hold_s=5)
        await m.land()
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from cvpf import CvpfError
from duss.errors import DussError
from flightlog import EventLogWriter
from gcs.client import SwarmClient
from gcs.mission_file import (
    DEFAULT_ON_VEHICLE_LOST,
    ON_VEHICLE_LOST,
    GotoStep,
    HoverStep,
    LandStep,
    MissionSpec,
    SetFormationStep,
    Step,
    TakeoffStep,
    WaitFormedStep,
    describe,
    step_name,
)
from gcs.model import VehicleView
from swarmconfig import SwarmConfig
from swarmlink import Ack, AckStatus

POLL_S = 0.1
CONNECT_TIMEOUT_S = 30.0
LAND_ALL_TIMEOUT_S = 10.0
#: States in which a vehicle has left the mission (the runner did not ask for it).
LEFT_STATES = frozenset({"landing", "emergency_land", "landed", "returning", "killed"})


class MissionError(DussError):
    """A step failed or timed out; the message names the step, the vehicle and the reason."""


class VehicleLostError(MissionError):
    """A vehicle went silent and the `on_vehicle_lost` policy (hold, land_all, abort) ends the
    mission; `policy` says what the runner sends to the others."""

    def __init__(self, message: str, vehicle_id: int, policy: str) -> None:
        super().__init__(message)
        self.vehicle_id = vehicle_id
        self.policy = policy


@dataclass(frozen=True)
class Progress:
    """What the runner reports to its progress callback."""

    kind: str  # "start" | "tick" | "ok" | "fail" | "lost" (a vehicle left behind, detail says)
    index: int  # 0-based step index
    total: int
    step: str  # describe(step)
    elapsed_s: float  # in this step
    detail: str = ""


@dataclass(frozen=True)
class StepOutcome:
    index: int
    step: str
    ok: bool
    duration_s: float
    reason: str = ""


@dataclass(frozen=True)
class MissionResult:
    """`ok` only if every step succeeded with every vehicle; `lost` names the vehicles the
    mission went on without, `followup` what was sent after a failure (e.g. "on_failure: land")."""

    name: str
    ok: bool
    outcomes: tuple[StepOutcome, ...]
    reason: str = ""
    lost: tuple[int, ...] = ()
    followup: str = ""

    @property
    def failed_step(self) -> StepOutcome | None:
        return next((o for o in self.outcomes if not o.ok), None)


ProgressFn = Callable[[Progress], None]


class Mission:
    """Fly steps on a swarm through a SwarmClient; each method returns when its step succeeded."""

    def __init__(
        self,
        client: SwarmClient,
        *,
        events: EventLogWriter | None = None,
        epoch: float | None = None,
        poll_s: float = POLL_S,
        on_vehicle_lost: str = DEFAULT_ON_VEHICLE_LOST,
    ) -> None:
        if on_vehicle_lost not in ON_VEHICLE_LOST:
            raise ValueError(f"on_vehicle_lost must be one of {', '.join(ON_VEHICLE_LOST)}")
        self.client = client
        self.model = client.model
        self.events = events
        self.epoch = time.time() if epoch is None else epoch
        self.poll_s = poll_s
        self.on_vehicle_lost = on_vehicle_lost  # run() takes the mission file's
        #: Vehicles the mission goes on without (on_vehicle_lost: continue), with why.
        self.lost: dict[int, str] = {}
        self._tick: Callable[[str], None] = lambda _detail: None
        self._note_lost: Callable[[str], None] = lambda _detail: None
        self._step_text = ""
        self.stopped = False  # stop(): no step runs, no failure action is sent

    def stop(self) -> None:
        """After an EMERGENCY LAND-ALL: no further step of `run` commands anything.

        Cancelling the task that runs the mission is not enough on its own: Python 3.11's
        `asyncio.wait_for` returns the result instead of raising when its inner future (a
        command's acks) completes in the same loop turn as the cancel, and the mission went on
        to its next step (which, once the vehicles have landed, may be a takeoff). A stopped
        mission's next step raises CancelledError instead, and a step that fails is not
        followed up."""
        if not self.stopped:
            self.stopped = True
            self.log("info", "mission stopped: no further step is sent")

    @classmethod
    @contextlib.asynccontextmanager
    async def connect(
        cls,
        config: SwarmConfig,
        *,
        run_dir: str | Path | None = None,
        epoch: float | None = None,
        bind: tuple[str, int] | None = None,
    ) -> AsyncIterator[Mission]:
        """Open the swarm link (GCS heartbeats start at once) and close it on exit.

        Leaving the block never lands the swarm by itself; call land()/land_all() for that.
        """
        events = EventLogWriter(Path(run_dir) / "events.csv") if run_dir is not None else None
        client = await SwarmClient.open(config, bind=bind)
        beat = asyncio.create_task(client.run(), name="gcs-heartbeat")
        mission = cls(client, events=events, epoch=epoch)
        client.on_event = mission.client_event
        try:
            yield mission
        finally:
            beat.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beat
            await client.close()
            if events is not None:
                events.close()

    # --- events ------------------------------------------------------------------------------
    def t(self) -> float:
        return time.time() - self.epoch

    def log(self, kind: str, detail: str, vehicle: int | None = None) -> None:
        if self.events is not None:
            self.events.log(self.t(), vehicle if vehicle is not None else "gcs", kind, detail)

    def client_event(self, level: str, message: str) -> None:
        """The client's event hook: failsafes go into events.csv."""
        if level == "failsafe":
            self.log("failsafe", message)

    # --- who is in the mission -----------------------------------------------------------------
    @property
    def active_ids(self) -> tuple[int, ...]:
        """The vehicles the mission still flies (the roster less the lost ones)."""
        return tuple(v for v in self.model.vehicle_ids if v not in self.lost)

    def _targets(self) -> tuple[int, ...]:
        """Command targets: () (= every vehicle) until one is lost, then the active ones."""
        if not self.lost:
            return ()
        active = self.active_ids
        if not active:
            raise MissionError("every vehicle is lost: " + "; ".join(self.lost.values()))
        return active

    def _views(self) -> list[VehicleView]:
        return [v for v in self.model.views() if v.vehicle_id not in self.lost]

    def flying_ids(self) -> tuple[int, ...]:
        """Reporting vehicles that are armed or in the air (lost ones count again if they
        report again)."""
        return tuple(
            v.vehicle_id
            for v in self.model.views()
            if v.reporting and v.state is not None and (v.state.armed or v.state.in_air)
        )

    async def keep_link_while_flying(
        self, notify: Callable[[tuple[int, ...]], None] | None = None
    ) -> None:
        """Return once no reporting vehicle is armed or in the air. The GCS heartbeats go on
        meanwhile: a runner that quit with vehicles up would hand them to their GCS-loss
        failsafe. `notify(ids)` is called whenever the set of flying vehicles changes."""
        shown: tuple[int, ...] | None = None
        while True:
            up = self.flying_ids()
            if not up:
                return
            if up != shown and notify is not None:
                notify(up)
            shown = up
            await asyncio.sleep(self.poll_s)

    def _vehicle_lost(self, vid: int, why: str) -> None:
        """Apply on_vehicle_lost to a vehicle that went silent; raises unless `continue`."""
        policy = self.on_vehicle_lost
        self.lost[vid] = f"{why} (lost at {self._step_text or 'the start'})"
        if policy != "continue":  # the follow-up then goes to the others only
            raise VehicleLostError(why, vid, policy)
        detail = f"{why}: continuing without it (on_vehicle_lost: continue)"
        self.log("info", detail)
        self._note_lost(detail)
        if self.client.on_event is not None:
            self.client.on_event("warn", f"mission: {detail}")
        self._targets()  # none left: MissionError

    # --- checks ------------------------------------------------------------------------------
    def _check_acks(self, what: str, acks: Mapping[int, Ack], targets: tuple[int, ...]) -> None:
        want = targets or self.model.vehicle_ids
        rejected = [a for a in acks.values() if a.status is AckStatus.REJECTED]
        if rejected:
            parts = ", ".join(
                f"vehicle {a.vehicle_id}: {a.reason or 'no reason'}" for a in rejected
            )
            raise MissionError(f"{what} rejected ({parts})")
        missing = sorted(set(want) - set(acks))
        if missing:
            raise MissionError(f"{what}: no answer from vehicle(s) {', '.join(map(str, missing))}")

    def _check_health(self, *, airborne: bool) -> None:
        for v in self._views():
            s = v.state
            if s is None or v.lost:
                age = "never reported" if s is None else f"silent for {v.age_s:.1f} s"
                self._vehicle_lost(v.vehicle_id, f"vehicle {v.vehicle_id} {age}")
                continue
            if s.failsafe:
                raise MissionError(
                    f"vehicle {v.vehicle_id} failsafe: {s.failsafe} (state {s.agent_state})"
                )
            if s.agent_state == "killed":
                raise MissionError(f"vehicle {v.vehicle_id} was killed")
            if airborne and s.agent_state in LEFT_STATES:
                raise MissionError(f"vehicle {v.vehicle_id} left the mission: {s.agent_state}")

    def _check_reported(self, what: str, cmd_id: int | None) -> None:
        """A vehicle that accepted command `cmd_id` and later reported it failed ends the step."""
        if cmd_id is None:
            return
        acks = self.client.latest_acks(cmd_id)
        failed = [
            a
            for vid, a in sorted(acks.items())
            if a.status is AckStatus.REJECTED and vid not in self.lost
        ]
        if failed:
            parts = ", ".join(f"vehicle {a.vehicle_id}: {a.reason or 'no reason'}" for a in failed)
            raise MissionError(f"{what} failed ({parts})")

    async def _wait(
        self,
        what: str,
        timeout_s: float,
        done: Callable[[], tuple[bool, str]],
        *,
        airborne: bool,
        cmd_id: int | None = None,
    ) -> None:
        """Poll `done` until it is true; raise MissionError on timeout, bad health, or a later
        failure reported for `cmd_id`."""
        start = time.monotonic()
        last_detail = ""
        while True:
            ok, detail = done()
            last_detail = detail
            self._tick(detail)
            if ok:
                return
            self._check_reported(what, cmd_id)
            self._check_health(airborne=airborne)
            if time.monotonic() - start > timeout_s:
                raise MissionError(f"{what}: timed out after {timeout_s:g} s ({last_detail})")
            await asyncio.sleep(self.poll_s)

    def _states(self) -> list[tuple[int, str]]:
        return [(v.vehicle_id, v.state.agent_state if v.state else "?") for v in self._views()]

    def _not_in(self, wanted: frozenset[str]) -> str:
        bad = [f"{vid}:{st}" for vid, st in self._states() if st not in wanted]
        return "waiting for " + " ".join(bad) if bad else ""

    # --- steps -------------------------------------------------------------------------------
    async def wait_connected(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Every vehicle of the roster reports its state and passes its health checks."""

        def done() -> tuple[bool, str]:
            views = self.model.views()
            silent = [v.vehicle_id for v in views if v.state is None or v.stale]
            if silent:
                return False, f"no state yet from {silent}"
            sick = [
                f"{v.vehicle_id}:{','.join(v.state.health) or 'not ok'}"
                for v in views
                if v.state is not None and not v.state.health_ok
            ]
            if sick:
                return False, f"health checks failing: {' '.join(sick)}"
            return True, "all reporting and healthy"

        start = time.monotonic()
        while True:
            ok, detail = done()
            self._tick(detail)
            if ok:
                return
            if time.monotonic() - start > timeout_s:
                raise MissionError(f"connect: timed out after {timeout_s:g} s ({detail})")
            await asyncio.sleep(self.poll_s)

    async def takeoff(self, altitude: float | None = None, timeout_s: float = 60.0) -> None:
        alt = self.client.config.altitude if altitude is None else altitude
        self.log("command", f"takeoff altitude={alt:g}")
        targets = self._targets()
        acks = await self.client.takeoff(alt, targets)
        self._check_acks("takeoff", acks, targets)
        want = frozenset({"hovering"})
        await self._wait(
            "takeoff",
            timeout_s,
            lambda: (not self._not_in(want), self._not_in(want)),
            airborne=False,
            cmd_id=_cmd_id(acks),
        )

    async def hover(self, seconds: float) -> None:
        start = time.monotonic()
        await self._wait(
            "hover",
            seconds + 5.0,
            lambda: (
                time.monotonic() - start >= seconds,
                f"{max(0.0, seconds - (time.monotonic() - start)):.0f} s left",
            ),
            airborne=True,
        )

    async def set_formation(
        self,
        shape: str,
        spacing: float | None = None,
        heading_deg: float | None = None,
        timeout_s: float = 10.0,
    ) -> None:
        _, cur_spacing, cur_heading = self.client.formation
        sp = cur_spacing if spacing is None else spacing
        hd = cur_heading if heading_deg is None else heading_deg
        self.log("formation", f"shape={shape} spacing={sp:g} heading_deg={hd:g}")
        targets = self._targets()
        acks = await asyncio.wait_for(self.client.set_formation(shape, sp, hd, targets), timeout_s)
        self._check_acks(f"set_formation {shape}", acks, targets)
        self._check_health(airborne=True)

    async def wait_formed(
        self, tolerance: float = 0.5, hold_s: float = 5.0, timeout_s: float = 60.0
    ) -> float:
        """Wait until every vehicle flies the commanded formation within `tolerance` for `hold_s`.

        Returns the formation error at the end.
        """
        shape, spacing, _ = self.client.formation
        since: list[float | None] = [None]
        last = [math.nan]

        def done() -> tuple[bool, str]:
            views = self._views()
            behind = [
                v.vehicle_id
                for v in views
                if v.state is None
                or v.state.agent_state != "formation"
                or v.state.formation != shape
                or abs(v.state.spacing - spacing) > 1e-6
            ]
            err, _ = self.model.formation_errors()
            last[0] = err
            now = time.monotonic()
            if behind or not (err <= tolerance):
                since[0] = None
                if behind:
                    return False, f"not yet in {shape}: {behind}"
                return False, f"e_F {err:.2f} m > {tolerance:g} m"
            first = now if since[0] is None else since[0]
            since[0] = first
            held = now - first
            return held >= hold_s, f"e_F {err:.2f} m, held {held:.1f}/{hold_s:g} s"

        await self._wait(f"wait_formed {shape}", timeout_s, done, airborne=True)
        self.log("info", f"formed shape={shape} e_F={last[0]:.3f}")
        return last[0]

    async def goto(
        self,
        x: float,
        y: float,
        speed: float | None = None,
        tolerance: float = 1.0,
        timeout_s: float = 120.0,
    ) -> float:
        """Move the formation target to (x, y); returns the final centroid distance to it."""
        self.log("goto", f"x={x:g} y={y:g} speed={'' if speed is None else f'{speed:g}'}")
        targets = self._targets()
        acks = await self.client.goto(x, y, speed, targets)
        self._check_acks("goto", acks, targets)
        dist = [math.inf]

        def done() -> tuple[bool, str]:
            pos = self.model.positions()
            xy = [pos[v][:2] for v in self.active_ids if v in pos]
            if not xy:
                return False, "no positions"
            cx, cy = (sum(c) / len(xy) for c in zip(*xy, strict=True))
            dist[0] = math.hypot(cx - x, cy - y)
            return dist[0] <= tolerance, f"{dist[0]:.1f} m to go"

        await self._wait(f"goto {x:g},{y:g}", timeout_s, done, airborne=True)
        self.log("info", f"goto reached target_error={dist[0]:.3f}")
        return dist[0]

    async def land(self, timeout_s: float = 90.0) -> None:
        """LAND every vehicle and wait until all report landed and disarmed."""
        self.log("command", "land")
        targets = self._targets()
        acks = await self.client.land(targets)
        self._check_acks("land", acks, targets)

        def done() -> tuple[bool, str]:
            up = [
                v.vehicle_id
                for v in self._views()
                if v.state is None
                or v.state.armed
                or v.state.in_air
                or v.state.agent_state not in ("landed", "idle")
            ]
            return not up, f"still landing: {up}" if up else "all landed"

        await self._wait("land", timeout_s, done, airborne=False)

    async def land_all(self, timeout_s: float = LAND_ALL_TIMEOUT_S) -> dict[int, Ack]:
        """EMERGENCY LAND-ALL to every vehicle; returns the acks received once every active one
        has acked (or `timeout_s`). The link keeps repeating it to the others (a lost vehicle
        that comes back lands too) until they ack or the client closes."""
        self.log("command", "land_all")
        task = asyncio.ensure_future(self.client.land_all())
        await asyncio.sleep(0)  # the burst is out and land_all_progress is this one
        want = set(self.active_ids)
        end = time.monotonic() + timeout_s
        while not task.done() and time.monotonic() < end:
            if want <= set(self.client.land_all_acks()):
                break
            await asyncio.sleep(0.01)
        await asyncio.wait({task}, timeout=0.05)  # every vehicle acked: it ends at once
        if task.done():
            return task.result()
        task.cancel()  # stops only our wait: the sender's repeats go on
        with contextlib.suppress(asyncio.CancelledError):
            await task
        acks = self.client.land_all_acks()
        missing = sorted(set(self.model.vehicle_ids) - set(acks))
        if missing:
            self.log("info", f"land_all: no ack yet from {missing}; still repeating it to them")
        return acks

    # --- whole missions ----------------------------------------------------------------------
    async def run_step(self, step: Step) -> None:
        if isinstance(step, TakeoffStep):
            await self.takeoff(step.altitude, step.timeout_s)
        elif isinstance(step, HoverStep):
            await self.hover(step.seconds)
        elif isinstance(step, SetFormationStep):
            await self.set_formation(step.shape, step.spacing, step.heading_deg, step.timeout_s)
        elif isinstance(step, WaitFormedStep):
            await self.wait_formed(step.tolerance, step.hold_s, step.timeout_s)
        elif isinstance(step, GotoStep):
            await self.goto(step.x, step.y, step.speed, step.tolerance, step.timeout_s)
        elif isinstance(step, LandStep):
            await self.land(step.timeout_s)
        else:  # pragma: no cover - the schema has no other step types
            raise MissionError(f"unknown step {step!r}")

    async def run(
        self,
        spec: MissionSpec,
        progress: ProgressFn | None = None,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
    ) -> MissionResult:
        """Fly every step in order; on the first failure apply `spec.on_failure` and stop.

        Cancellation (Ctrl-C) propagates untouched: the caller decides to send LAND-ALL.
        """
        report = progress or (lambda _p: None)
        total = len(spec.steps)
        outcomes: list[StepOutcome] = []
        self.on_vehicle_lost = spec.on_vehicle_lost
        self.lost.clear()
        self.log("info", f"mission {spec.name} start ({total} steps)")
        steps: list[tuple[str, Step | None]] = [("connect", None)]
        steps += [(describe(s), s) for s in spec.steps]
        for index, (text, step) in enumerate(steps):
            idx = index - 1
            start = time.monotonic()

            def tick(detail: str, idx: int = idx, text: str = text, start: float = start) -> None:
                report(Progress("tick", idx, total, text, time.monotonic() - start, detail))

            def note_lost(
                detail: str, idx: int = idx, text: str = text, start: float = start
            ) -> None:
                report(Progress("lost", idx, total, text, time.monotonic() - start, detail))

            if self.stopped:
                raise asyncio.CancelledError(f"mission {spec.name} stopped")
            self._tick, self._note_lost = tick, note_lost
            self._step_text = "connect" if step is None else f"step {index} {text}"
            report(Progress("start", idx, total, text, 0.0))
            if step is not None:
                self.log("info", f"step {index}/{total} {step_name(step)} start")
            try:
                if step is None:
                    await self.wait_connected(connect_timeout_s)
                else:
                    await self.run_step(step)
            except (DussError, CvpfError, asyncio.TimeoutError) as exc:
                if self.stopped:  # the emergency's rejections: nothing to follow up
                    raise asyncio.CancelledError(f"mission {spec.name} stopped") from exc
                reason = str(exc) or type(exc).__name__
                dur = time.monotonic() - start
                outcomes.append(StepOutcome(idx, text, False, dur, reason))
                report(Progress("fail", idx, total, text, dur, reason))
                self.log("info", f"mission {spec.name} failed at step {index}: {reason}")
                followup = ""
                if step is not None:  # nothing is airborne before the connect step succeeded
                    key, action = self._followup(exc, spec)
                    followup = f"{key}: {action}"
                    await self._on_failure(action)
                return MissionResult(
                    spec.name, False, tuple(outcomes), reason, tuple(self.lost), followup
                )
            finally:
                self._tick = self._note_lost = lambda _detail: None
            dur = time.monotonic() - start
            if step is not None:
                outcomes.append(StepOutcome(idx, text, True, dur))
                self.log("info", f"step {index}/{total} {step_name(step)} ok {dur:.1f}s")
            report(Progress("ok", idx, total, text, dur))
        if self.lost:
            lost = tuple(self.lost)
            reason = f"completed without vehicle(s) {', '.join(map(str, lost))}: " + "; ".join(
                self.lost.values()
            )
            self.log("info", f"mission {spec.name} {reason}")
            return MissionResult(spec.name, False, tuple(outcomes), reason, lost)
        self.log("info", f"mission {spec.name} done")
        return MissionResult(spec.name, True, tuple(outcomes))

    def _followup(self, exc: BaseException, spec: MissionSpec) -> tuple[str, str]:
        """What a failure sends, and which mission key said so: the lost-vehicle policy's
        action (hold, land_all), else on_failure."""
        if isinstance(exc, VehicleLostError) and exc.policy in ("hold", "land_all"):
            return "on_vehicle_lost", exc.policy
        return "on_failure", spec.on_failure

    async def _on_failure(self, action: str) -> None:
        """Send a failure's action to the vehicles still in the mission (a silent one would
        only hold the command up until its deadline); land_all goes to every vehicle."""
        try:
            targets = self._targets()
            if action == "land":
                self.log("command", "land (mission failed)")
                await asyncio.wait_for(self.client.land(targets), LAND_ALL_TIMEOUT_S)
            elif action == "land_all":
                await self.land_all()
            elif action == "hold":
                self.log("command", "hold (mission failed)")
                await asyncio.wait_for(self.client.hold(targets), LAND_ALL_TIMEOUT_S)
        except (DussError, asyncio.TimeoutError):
            pass


def _cmd_id(acks: Mapping[int, Ack]) -> int | None:
    return next((a.cmd_id for a in acks.values()), None)
