"""The GCS side of the swarm link: one endpoint, a CommandSender, GCS heartbeats, the model feed.

Runs in the caller's asyncio loop (a Textual worker in the TUI, the main task headless). Every
command is logged through `on_event(level, message)` when sent, and every first answer of every
vehicle (accepted, rejected with its reason, done) when it arrives; failsafes reported in
VehicleState are logged when they appear and when they clear.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from cvpf import CvpfError, CvpfParams, assign_slots, formation_offsets
from duss.errors import DussError
from gcs.model import SwarmModel
from swarmconfig import DEFAULT_GCS_ID, SwarmConfig
from swarmlink import (
    KILL_CONFIRM,
    Ack,
    AckStatus,
    AutopilotText,
    Command,
    CommandKind,
    CommandSender,
    GcsHeartbeat,
    LandAllProgress,
    LinkEndpoint,
    Message,
    VehicleState,
    carrier_for,
    configured_impairment,
    load_key,
)

#: The default GCS swarm-link node id (MAVLink's GCS system id; vehicle ids are 1..250). The
#: one in use is the swarm YAML's `gcs.id` (SwarmConfig.gcs_id): agents take commands from it only.
GCS_ID = DEFAULT_GCS_ID

#: The same autopilot text of one vehicle shows in the event log at most once this often (s).
TEXT_REPEAT_S = 10.0

EventFn = Callable[[str, str], None]
Addr = tuple[str, int]


class CommandError(DussError):
    """A command cannot be built from what the GCS knows (e.g. no positions to assign slots)."""


class SwarmClient:
    """Commands to the swarm and its states into a SwarmModel. Open with `await open(config)`."""

    def __init__(
        self,
        config: SwarmConfig,
        endpoint: LinkEndpoint,
        *,
        model: SwarmModel | None = None,
        on_event: EventFn | None = None,
    ) -> None:
        self.config = config
        self.endpoint = endpoint
        self.model = model or SwarmModel(config.vehicle_ids)
        self.on_event = on_event
        self.roster: dict[int, Addr] = config.roster()
        self.sender = CommandSender(endpoint, self.roster)
        self.sender.on_ack = self._on_ack
        endpoint.on_message = self._on_message
        f = config.formation
        self.formation: tuple[str, float, float] = (f.shape, f.spacing, f.heading_deg)
        self.params: CvpfParams = config.cvpf
        self.params_version = 0
        self.land_all_progress: LandAllProgress | None = None
        self._labels: dict[int, tuple[str, str]] = {}  # cmd id -> (label, compact label)
        self._seen_acks: set[tuple[int, int, AckStatus]] = set()
        self._latest: dict[int, dict[int, Ack]] = {}  # cmd id -> vehicle -> newest answer
        self._failsafe: dict[int, str] = {}
        self._hb_seq = 0
        self._warned_unknown: set[int] = set()
        self._texts: dict[tuple[int, str], float] = {}  # (vehicle, text) -> last shown (unix s)
        self._text_seq: dict[int, int] = {}  # vehicle -> last AutopilotText.seq

    @classmethod
    async def open(
        cls,
        config: SwarmConfig,
        *,
        model: SwarmModel | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_event: EventFn | None = None,
        bind: Addr | None = None,
    ) -> SwarmClient:
        key = load_key(config.key_file, config.kind, dev_name=config.name)
        endpoint = await LinkEndpoint.open(
            config.gcs_id,
            bind or config.gcs_addr,
            key,
            configured_impairment(config.link),
            zenoh=carrier_for(config.name, config.gcs_id, config.nodes(), config.link),
        )
        if model is None:
            model = SwarmModel(config.vehicle_ids, clock=clock)
        return cls(config, endpoint, model=model, on_event=on_event)

    @property
    def port(self) -> int:
        return self.endpoint.address[1]

    async def run(self) -> None:
        """Send GCS heartbeats at link.gcs_heartbeat_hz until cancelled."""
        period = 1.0 / self.config.link.gcs_heartbeat_hz
        addrs = list(self.roster.values())
        while not self.endpoint.closed:
            self._hb_seq += 1
            self.endpoint.send_many(
                GcsHeartbeat(self.config.gcs_id, self._hb_seq, time.time()), addrs
            )
            await asyncio.sleep(period)

    async def close(self) -> None:
        """Stop retries and close the socket. Never lands anything: agents apply GCS loss."""
        self.sender.close()
        self.endpoint.close()

    # --- receive -----------------------------------------------------------------------------
    def _event(self, level: str, message: str) -> None:
        if self.on_event is not None:
            self.on_event(level, message)

    def _on_message(self, msg: Message, sender: int, addr: Addr) -> None:
        if not isinstance(msg, VehicleState):  # states first: 10 a second per vehicle
            if isinstance(msg, AutopilotText):
                self._on_text(msg)
            return
        if not self.model.update(msg):
            if sender not in self._warned_unknown:
                self._warned_unknown.add(sender)
                self._event(
                    "warn",
                    f"state from vehicle {sender} at {addr[0]}:{addr[1]}, "
                    "which is not in the roster: ignored",
                )
            return
        prev = self._failsafe.get(msg.vehicle_id, "")
        if msg.failsafe != prev:
            self._failsafe[msg.vehicle_id] = msg.failsafe
            if msg.failsafe:
                self._event(
                    "failsafe", f"vehicle {msg.vehicle_id}: {msg.failsafe} -> {msg.agent_state}"
                )
            else:
                self._event("info", f"vehicle {msg.vehicle_id}: failsafe {prev} cleared")

    def _on_text(self, msg: AutopilotText) -> None:
        """An autopilot's warning or worse, in the event log. PX4 repeats some every 2 s while
        they hold ("Preflight Fail: ..."): the same text of one vehicle shows once a
        TEXT_REPEAT_S; a gap in seq says how many texts the link lost."""
        vid = msg.vehicle_id
        if vid not in self.roster:
            return
        last = self._text_seq.get(vid)
        self._text_seq[vid] = max(msg.seq, last or 0)
        lost = msg.seq - last - 1 if last is not None and msg.seq > last + 1 else 0
        key = (vid, msg.text)
        shown = self._texts.get(key)
        if shown is not None and msg.timestamp - shown < TEXT_REPEAT_S and not lost:
            return
        self._texts[key] = msg.timestamp
        more = f" ({lost} earlier text{'s' if lost > 1 else ''} lost)" if lost else ""
        self._event("autopilot", f"vehicle {vid} {msg.severity}: {msg.text}{more}")

    def _on_ack(self, ack: Ack) -> None:
        key = (ack.cmd_id, ack.vehicle_id, ack.status)
        if key in self._seen_acks:
            return
        self._seen_acks.add(key)
        latest = self._latest.setdefault(ack.cmd_id, {})
        prev = latest.get(ack.vehicle_id)
        if prev is None or ack.status is not AckStatus.ACCEPTED:  # a late ACCEPTED changes nothing
            latest[ack.vehicle_id] = ack
        label, short = self._labels.get(ack.cmd_id, (f"command {ack.cmd_id}", f"#{ack.cmd_id}"))
        self.model.record_ack(ack, label, short)
        la = self.land_all_progress
        if la is not None and ack.cmd_id == la.cmd_id:
            self.model.land_all_ack(ack.vehicle_id, ack.status)
        if ack.status is AckStatus.REJECTED:
            self._event(
                "reject",
                f"vehicle {ack.vehicle_id} rejected {label}: {ack.reason or 'no reason given'}",
            )
        else:
            self._event("ack", f"vehicle {ack.vehicle_id} {ack.status.value} {label}")

    def latest_acks(self, cmd_id: int) -> dict[int, Ack]:
        """Each vehicle's newest answer to a command: a takeoff first ACCEPTED can end DONE, or
        REJECTED with the reason it failed (the agent reports that when it happens)."""
        return dict(self._latest.get(cmd_id, {}))

    # --- commands ----------------------------------------------------------------------------
    def _who(self, targets: tuple[int, ...]) -> str:
        return "all" if not targets else ",".join(map(str, targets))

    async def send(self, command: Command, label: str, short: str | None = None) -> dict[int, Ack]:
        """Send one command until every target answers or the sender's deadline passes.

        `label` names the command in the event log, `short` in the table's narrow ack column.
        """
        unknown = [t for t in command.targets if t not in self.roster]
        if unknown:
            raise CommandError(f"{label}: vehicle(s) {unknown} are not in the roster")
        self._labels[command.cmd_id] = (label, short or label)
        self._event("cmd", f"{label} -> {self._who(command.targets)}")
        acks = await self.sender.send(command)
        missing = sorted(set(command.targets or self.roster) - set(acks))
        if missing:
            self._event("warn", f"{label}: no answer from vehicle(s) {','.join(map(str, missing))}")
        return acks

    def _cid(self) -> int:
        return self.sender.new_cmd_id()

    async def takeoff(self, altitude: float, targets: tuple[int, ...] = ()) -> dict[int, Ack]:
        self.model.goto_target = None
        return await self.send(
            Command.takeoff(self._cid(), altitude, targets, time.time()),
            f"takeoff {altitude:g} m",
            f"takeoff {altitude:g}m",
        )

    async def _simple(self, kind: CommandKind, targets: tuple[int, ...]) -> dict[int, Ack]:
        self.model.goto_target = None
        return await self.send(Command.simple(kind, self._cid(), targets, time.time()), kind.value)

    async def land(self, targets: tuple[int, ...] = ()) -> dict[int, Ack]:
        return await self._simple(CommandKind.LAND, targets)

    async def hold(self, targets: tuple[int, ...] = ()) -> dict[int, Ack]:
        return await self._simple(CommandKind.HOLD, targets)

    async def return_home(self, targets: tuple[int, ...] = ()) -> dict[int, Ack]:
        return await self._simple(CommandKind.RETURN, targets)

    async def goto(
        self, x: float, y: float, speed: float | None = None, targets: tuple[int, ...] = ()
    ) -> dict[int, Ack]:
        sp = "" if speed is None else f" at {speed:g} m/s"
        acks = await self.send(
            Command.goto(self._cid(), x, y, speed, targets, time.time()),
            f"goto {x:g},{y:g}{sp}",
            f"goto {x:g},{y:g}",
        )
        if any(a.status is not AckStatus.REJECTED for a in acks.values()):
            self.model.goto_target = (x, y)
        return acks

    def formation_command(
        self, shape: str, spacing: float, heading_deg: float, targets: tuple[int, ...] = ()
    ) -> Command:
        """SET_FORMATION with slots assigned from the current positions (cvpf.assign_slots) and
        the target: the active goto point, else the current centroid of the vehicles."""
        ids = targets or self.model.vehicle_ids
        positions = self.model.positions()
        missing = [vid for vid in ids if vid not in positions]
        if missing:
            raise CommandError(
                f"formation {shape}: no recent position from vehicle(s) "
                f"{','.join(map(str, missing))}, cannot assign slots"
            )
        pos = np.array([positions[vid][:2] for vid in ids], dtype=float)
        try:
            offsets = formation_offsets(shape, len(ids), spacing, heading_deg)
            slot_of = assign_slots(pos, offsets)
        except CvpfError as exc:
            raise CommandError(f"formation {shape}: {exc}") from None
        slots = {vid: int(s) for vid, s in zip(ids, slot_of, strict=True)}
        if self.model.goto_target is not None:
            target = self.model.goto_target
        else:
            c = pos.mean(axis=0)
            target = (float(c[0]), float(c[1]))
        return Command.set_formation(
            self._cid(),
            shape,
            spacing,
            heading_deg,
            slots,
            target,
            targets=targets,
            issued_at=time.time(),
        )

    async def set_formation(
        self, shape: str, spacing: float, heading_deg: float = 0.0, targets: tuple[int, ...] = ()
    ) -> dict[int, Ack]:
        cmd = self.formation_command(shape, spacing, heading_deg, targets)
        self.formation = (shape, spacing, heading_deg)
        return await self.send(
            cmd,
            f"formation {shape} {spacing:g} m {heading_deg:g} deg",
            f"{shape} {spacing:g}m {heading_deg:g}°",
        )

    async def set_params(
        self, params: CvpfParams, version: int, targets: tuple[int, ...] = ()
    ) -> dict[int, Ack]:
        mapping: Mapping[str, Any] = params.to_mapping()
        cmd = Command.set_params(self._cid(), version, mapping, targets, time.time())
        acks = await self.send(cmd, f"CVPF params v{version}", f"params v{version}")
        self.params, self.params_version = params, version
        return acks

    async def kill(self, targets: tuple[int, ...] = ()) -> dict[int, Ack]:
        cmd = Command.kill(self._cid(), KILL_CONFIRM, targets, time.time())
        return await self.send(cmd, "KILL (disarm in air)", "KILL")

    def begin_land_all(self) -> LandAllProgress:
        """EMERGENCY LAND-ALL, synchronous part: the first burst is on the wire and the model
        shows the LAND-ALL when this returns, so a key handler can call it and repaint at once."""
        progress = self.sender.land_all()
        self.land_all_progress = progress
        self._labels[progress.cmd_id] = ("LAND-ALL", "LAND-ALL")
        self.model.goto_target = None
        self.model.start_land_all()
        self._event("cmd", "LAND-ALL -> all (burst, repeating until every vehicle acks)")
        return progress

    async def land_all(self) -> dict[int, Ack]:
        """EMERGENCY LAND-ALL: first burst goes out before the first await; returns all acks."""
        return await self.finish_land_all(self.begin_land_all())

    async def finish_land_all(self, progress: LandAllProgress) -> dict[int, Ack]:
        """Wait for a begun LAND-ALL's acks (or its deadline); log the outcome."""
        await progress
        if progress.complete:
            ms = (max(progress.acked_at.values()) - progress.started_at) * 1000
            self._event("ack", f"LAND-ALL acked by every vehicle in {ms:.0f} ms")
        else:
            self._event("failsafe", f"LAND-ALL: no ack from {sorted(progress.pending)}")
        return dict(progress.acks)

    def land_all_acks(self) -> dict[int, Ack]:
        return dict(self.land_all_progress.acks) if self.land_all_progress else {}
