"""Real swarm-link receivers standing in for agents in the GCS's unit tests.

Each vehicle is a LinkEndpoint + CommandReceiver on its roster port: it records every command it
executes (once per command id, as an agent would) and acks it, and it sends VehicleState
datagrams to the GCS. Nothing here is a mock: the GCS under test talks real signed UDP.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import replace

from duss.stack import swarm_ports
from swarmconfig import SwarmConfig, sitl_swarm
from swarmlink import (
    AckStatus,
    AutopilotText,
    Command,
    CommandKind,
    CommandReceiver,
    GcsHeartbeat,
    LinkEndpoint,
    VehicleState,
    load_key,
)


def swarm_config(ports: object, count: int = 3) -> SwarmConfig:
    """A SITL swarm config on the test's private port block."""
    return sitl_swarm(
        count,
        name=f"gcs-test-{count}",
        **swarm_ports(ports),  # type: ignore[arg-type]
    )


class LinkVehicle:
    def __init__(self, vid: int, endpoint: LinkEndpoint, gcs_addr: tuple[str, int]) -> None:
        self.vid = vid
        self.endpoint = endpoint
        self.gcs_addr = gcs_addr
        self.commands: list[Command] = []
        self.heartbeats: list[GcsHeartbeat] = []
        self.reject: dict[CommandKind, str] = {}
        self.seq = 0
        self.text_seq = 0
        self.state = VehicleState(
            vid, time.time(), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), agent_state="idle", mode="HOLD"
        )
        self.receiver = CommandReceiver(endpoint, self._handle, vehicle_id=vid)
        endpoint.subscribe(GcsHeartbeat, lambda hb, _s, _a: self.heartbeats.append(hb))

    def _handle(self, cmd: Command, sender: int) -> AckStatus | tuple[AckStatus, str]:
        self.commands.append(cmd)
        if cmd.kind in self.reject:
            return AckStatus.REJECTED, self.reject[cmd.kind]
        return AckStatus.ACCEPTED

    def kinds(self) -> list[CommandKind]:
        return [c.kind for c in self.commands]

    def send_text(self, severity: str, text: str, seq: int | None = None) -> AutopilotText:
        """An autopilot's STATUSTEXT as the agent passes it on (seq: the next, unless given)."""
        self.text_seq = self.text_seq + 1 if seq is None else seq
        msg = AutopilotText(self.vid, self.text_seq, severity, text, time.time())
        self.endpoint.send(msg, self.gcs_addr)
        return msg

    def send_state(self, **changes: object) -> VehicleState:
        self.seq += 1
        self.state = replace(self.state, timestamp=time.time(), seq=self.seq, **changes)  # type: ignore[arg-type]
        self.endpoint.send(self.state, self.gcs_addr)
        return self.state


class LinkSwarm:
    """`async with LinkSwarm(cfg) as swarm:` one LinkVehicle per roster entry."""

    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg = cfg
        self.vehicles: dict[int, LinkVehicle] = {}
        self._stream: asyncio.Task[None] | None = None
        self.silent: set[int] = set()  # vehicles that stop streaming (link loss tests)

    async def __aenter__(self) -> LinkSwarm:
        key = load_key(self.cfg.key_file, self.cfg.kind, dev_name=self.cfg.name)
        for v in self.cfg.vehicles:
            ep = await LinkEndpoint.open(v.id, v.link_addr, key)
            self.vehicles[v.id] = LinkVehicle(v.id, ep, self.cfg.gcs_addr)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._stream is not None:
            self._stream.cancel()
        for v in self.vehicles.values():
            v.receiver.close()
            v.endpoint.close()

    def __getitem__(self, vid: int) -> LinkVehicle:
        return self.vehicles[vid]

    def all(self) -> list[LinkVehicle]:
        return list(self.vehicles.values())

    def airborne(self, positions: dict[int, tuple[float, float]], **changes: object) -> None:
        """Every vehicle reports hovering at its position, 10 m up."""
        for vid, (x, y) in positions.items():
            fields: dict[str, object] = dict(
                position=(x, y, 10.0),
                agent_state="hovering",
                mode="HOLD",
                armed=True,
                in_air=True,
                battery=0.9,
            )
            fields.update(changes)
            self.vehicles[vid].send_state(**fields)

    def stream(self, rate_hz: float = 5.0) -> None:
        """Keep re-sending every vehicle's last state (new seq and timestamp), like an agent."""

        async def run() -> None:
            while True:
                await asyncio.sleep(1.0 / rate_hz)
                for v in self.vehicles.values():
                    if v.vid not in self.silent:
                        v.send_state()

        if self._stream is None:
            self._stream = asyncio.create_task(run(), name="link-swarm-stream")


#: Tests that are not about link loss give their GCS model this LOST threshold instead of 5 s: a
#: 2-core machine shared with other suites can starve the test's one event loop (app and
#: vehicles alike) for seconds, and a vehicle then "lost" is the machine, not the GCS.
PATIENT_LOST_S = 60.0


def patient(app_or_model: object) -> None:
    """Give a GcsApp's (or a SwarmModel's) LOST threshold PATIENT_LOST_S."""
    model = getattr(app_or_model, "model", app_or_model)
    model.lost_after_s = PATIENT_LOST_S  # type: ignore[attr-defined]


async def wait_until(cond: Callable[[], object], timeout: float = 15.0, what: str = "") -> None:
    """Poll `cond` every 10 ms; fail the test with `what` if it is not true within `timeout`.

    The deadline is a bound, not an expectation (conditions usually hold within milliseconds):
    it is generous because a 2-core machine shared with other suites can stall the app for
    seconds, and a deadline that trips on a stall is a flaky test."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what or cond}")
        await asyncio.sleep(0.01)
