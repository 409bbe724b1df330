"""A minimal GCS stand-in for agent tests and benchmarks: swarm link, heartbeats, commands.

It uses only swarmlink's public API (LinkEndpoint, CommandSender, GcsHeartbeat), exactly like the
real GCS, and the processes it talks to are real `duss sitl` / `duss agent` processes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import re
import socket
import struct
import time
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from duss.launch import Child, ProcessGroup
from duss.stack import start_agents, start_sim, swarm_ports, wait_sim_ready
from swarmconfig import (
    AgentConfig,
    LinkConfig,
    SwarmConfig,
    dump_swarm,
    load_swarm,
    sitl_swarm,
)
from swarmlink import (
    Ack,
    AutopilotText,
    Command,
    CommandKind,
    CommandSender,
    GcsHeartbeat,
    LinkEndpoint,
    VehicleState,
    load_key,
)
from tests.conftest import px4_bin
from tests.flight_profile import BRISK_TAKEOFF_AND_LANDING

GCS_ID = 255  # the default GCS id (swarm YAML gcs.id); the driver uses its config's


class Driver:
    """Sends commands and heartbeats as the GCS would, and keeps the newest state per vehicle."""

    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg = cfg
        self.states: dict[int, VehicleState] = {}
        self.history: dict[int, list[VehicleState]] = {}
        self.texts: list[AutopilotText] = []  # the autopilots' warnings the agents passed on
        self.heartbeats = True
        self.link: LinkEndpoint | None = None
        self.sender: CommandSender | None = None
        self._hb_task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Driver:
        key = load_key(self.cfg.key_file, self.cfg.kind, dev_name=self.cfg.name)
        self.link = await LinkEndpoint.open(
            self.cfg.gcs_id, self.cfg.gcs_addr, key, on_message=self._on_message
        )
        self.sender = CommandSender(self.link, self.cfg.roster())
        self._hb_task = asyncio.create_task(self._heartbeat(), name="driver-heartbeat")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._hb_task is not None:
            self._hb_task.cancel()
        if self.sender is not None:
            self.sender.close()
        if self.link is not None:
            self.link.close()

    def _on_message(self, msg: object, sender: int, addr: tuple[str, int]) -> None:
        if isinstance(msg, AutopilotText):
            self.texts.append(msg)
        if isinstance(msg, VehicleState):
            self.states[msg.vehicle_id] = msg
            self.history.setdefault(msg.vehicle_id, []).append(msg)

    async def _heartbeat(self) -> None:
        seq = 0
        period = 1.0 / self.cfg.link.gcs_heartbeat_hz
        while True:
            if self.heartbeats and self.link is not None:
                seq += 1
                self.link.send_many(
                    GcsHeartbeat(self.cfg.gcs_id, seq, time.time()), self.cfg.roster().values()
                )
            await asyncio.sleep(period)

    def new_id(self) -> int:
        assert self.sender is not None
        return self.sender.new_cmd_id()

    async def send(self, cmd: Command, deadline_s: float = 5.0) -> dict[int, Ack]:
        assert self.sender is not None
        return await self.sender.send(cmd, deadline_s=deadline_s)

    async def wait_for(
        self, pred: Callable[[dict[int, VehicleState]], bool], timeout: float, what: str
    ) -> float:
        """Poll the newest states until `pred` holds; returns the wait, raises on timeout."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if pred(self.states):
                return time.monotonic() - t0
            await asyncio.sleep(0.05)
        summary = {
            v: (s.agent_state, s.mode, round(s.position[2], 1), s.failsafe)
            for v, s in sorted(self.states.items())
        }
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}; states {summary}")

    def all_in(
        self, vids: Sequence[int], *states: str
    ) -> Callable[[dict[int, VehicleState]], bool]:
        def pred(st: dict[int, VehicleState]) -> bool:
            return all(v in st and st[v].agent_state in states for v in vids)

        return pred


def write_config(cfg: SwarmConfig, path: Path) -> Path:
    dump_swarm(cfg, path)
    load_swarm(path)  # what the agents will read: fail here, not in three processes
    return path


# ------------------------------------------------------------------------------ MAVLink view
#: PX4 custom_mode main modes (docs/px4-contract.md section 1).
PX4_MAIN_OFFBOARD = 6


@dataclass
class MavVehicle:
    custom_mode: int = 0
    armed: bool = False
    heartbeats: int = 0
    last_rx: float = 0.0  # time.monotonic() of the newest HEARTBEAT

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF


class _MavProtocol(asyncio.DatagramProtocol):
    def __init__(self, monitor: MavMonitor) -> None:
        self.monitor = monitor

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.monitor._feed(data, addr)


def heartbeat_frames(data: bytes) -> list[bytes]:
    """The MAVLink 2 HEARTBEAT frames of a datagram, found by their headers alone.

    A GCS link streams hundreds of messages a second per vehicle (PX4's SITL rates); decoding
    only the heartbeats keeps this test process light on a loaded machine.
    """
    out = []
    i = data.find(b"\xfd")
    while i >= 0 and i + 12 <= len(data):
        plen, incompat = data[i + 1], data[i + 2]
        if plen <= 9 and data[i + 7] == data[i + 8] == data[i + 9] == 0:  # message id 0
            # a candidate: the caller's parser checks its CRC (a false start fails it)
            out.append(data[i : i + 12 + plen + (13 if incompat & 1 else 0)])
        i = data.find(b"\xfd", i + 1)
    return out


#: Ask for this much receive buffer: a starved test loop must not drop the 1 Hz heartbeats
#: among a GCS link's other datagrams (the kernel caps it at net.core.rmem_max).
MONITOR_RCVBUF = 4 << 20


class MavMonitor:
    """Listens where the simulator's GCS links send (QGC's port) and keeps each vehicle's mode.

    An independent view of the autopilots: it sees what a killed agent no longer reports.
    """

    def __init__(self) -> None:
        self.vehicles: dict[int, MavVehicle] = {}
        self.addrs: dict[int, tuple[str, int]] = {}  # each vehicle's GCS link (its source)
        self._transport: asyncio.DatagramTransport | None = None

    async def open(self, port: int) -> MavMonitor:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, MONITOR_RCVBUF)
        sock.bind(("127.0.0.1", port))
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _MavProtocol(self), sock=sock
        )
        return self

    def _feed(self, data: bytes, addr: tuple[str, int]) -> None:
        msgs = []
        for frame in heartbeat_frames(data):
            parser = mavlink2.MAVLink(None)  # one per frame: a false start leaves no state
            parser.robust_parsing = True
            try:
                msgs += [m for m in parser.parse_buffer(frame) or [] if m.get_type() == "HEARTBEAT"]
            except Exception:
                continue
        for msg in msgs:
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                v = self.vehicles.setdefault(msg.get_srcSystem(), MavVehicle())
                v.custom_mode = msg.custom_mode
                v.armed = bool(msg.base_mode & 128)
                v.heartbeats += 1
                v.last_rx = time.monotonic()
                self.addrs[msg.get_srcSystem()] = addr

    async def fresh(self, sysid: int, timeout: float = 3.0) -> MavVehicle:
        """The vehicle's view from a HEARTBEAT received after this call (1 Hz on PX4)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            v = self.vehicles.get(sysid)
            if v is not None and v.last_rx > t0:
                return v
            await asyncio.sleep(0.02)
        raise AssertionError(
            f"no HEARTBEAT from system {sysid} on the GCS link for {timeout:g} s "
            f"({self.vehicles.get(sysid)})"
        )

    def set_param(self, sysid: int, name: str, value: float | int) -> None:
        """PARAM_SET over the vehicle's GCS link, as a ground station would (an int goes
        bytewise in the float field, PX4's encoding)."""
        assert self._transport is not None and sysid in self.addrs, f"no GCS link of {sysid}"
        if isinstance(value, int):
            ptype, wire = 6, struct.unpack("<f", struct.pack("<i", value))[0]  # INT32
        else:
            ptype, wire = 9, float(value)  # REAL32
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        frame = mav.param_set_encode(sysid, 1, name.encode(), wire, ptype).pack(mav)
        self._transport.sendto(frame, self.addrs[sysid])

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


# ------------------------------------------------------------------------------ a flight
@dataclass
class Rig:
    """The simulator (or PX4) and the agents of a test, and an independent MAVLink view."""

    cfg: SwarmConfig
    cfg_path: Path
    run_dir: Path
    epoch: float
    procs: ProcessGroup
    mav: MavMonitor
    sim: Child
    agents: dict[int, Child] = field(default_factory=dict)

    @property
    def vids(self) -> tuple[int, ...]:
        return self.cfg.vehicle_ids

    def crashed(self) -> str:
        """Name and log tail of a process of the rig that exited (the rig is broken), or ""."""
        for c in (self.sim, *self.agents.values()):
            if not c.alive():
                return f"{c.name} exited with {c.popen.returncode}:\n{c.log_text()[-3000:]}"
        return ""


@dataclass
class Flight(Rig):
    """A rig plus the test driver standing in for the GCS."""

    driver: Driver = field(kw_only=True)

    async def healthy(self, timeout: float = 40.0) -> None:
        d = self.driver
        await d.wait_for(
            lambda st: all(
                v in st and st[v].health_ok and st[v].agent_state == "idle" for v in self.vids
            ),
            timeout,
            "every vehicle idle and healthy",
        )

    async def take_off(self, altitude: float | None = None, timeout: float = 60.0) -> None:
        await self.healthy()
        d = self.driver
        acks = await d.send(Command.takeoff(d.new_id(), altitude or self.cfg.altitude))
        assert all(a.status.value == "accepted" for a in acks.values()), acks
        await d.wait_for(d.all_in(self.vids, "hovering"), timeout, "hovering")

    async def formation(
        self,
        shape: str,
        spacing: float,
        target: tuple[float, float] | None = None,
        slots: dict[int, int] | None = None,
    ) -> dict[int, Ack]:
        d = self.driver
        acks = await d.send(
            Command.set_formation(d.new_id(), shape, spacing, slots=slots, target=target)
        )
        assert all(a.status.value == "accepted" for a in acks.values()), acks
        return acks

    async def land(self, timeout: float = 60.0) -> None:
        """LAND every vehicle; returns when all are landed and disarmed."""
        d = self.driver
        acks = await d.send(Command.simple(CommandKind.LAND, d.new_id()))
        assert all(a.status.value == "accepted" for a in acks.values()), acks
        await d.wait_for(
            lambda st: all(not st[v].armed and st[v].agent_state == "landed" for v in self.vids),
            timeout,
            "landed and disarmed",
        )


def own_threads(pid: int) -> list[str]:
    """The names of a process's threads, uvloop's resolver pool (idle, 4 threads) left out."""
    names = [(t / "comm").read_text().strip() for t in Path(f"/proc/{pid}/task").iterdir()]
    return sorted(n for n in names if n != "libuv-worker")


def tolerant_agent(**changes: Any) -> AgentConfig:
    """Agent settings for tests whose subject is not a timing failsafe.

    The suite runs beside other rooms' flights on 2 cores: a starved process must not trip the
    loop-stall or position-loss failsafes of a test about something else. Tests of those
    failsafes pass their own limits.
    """
    base: dict[str, Any] = {
        "loop_stall_s": 1.5,
        "position_timeout_s": 2.5,
        "autopilot_timeout_s": 5.0,
        "neighbour_timeout_s": 2.0,
    }
    base.update(changes)
    return AgentConfig(**base)


@asynccontextmanager
async def rig(
    procs: ProcessGroup,
    ports: Any,
    tmp_path: Path,
    count: int,
    *,
    autopilot: str = "sim",
    altitude: float = 5.0,
    agent: AgentConfig | None = None,
    cvpf: Any = None,
    link: LinkConfig | None = None,
    agent_env: dict[int, dict[str, str]] | None = None,
    sim_spacing: float = 5.0,
    gcs_id: int = GCS_ID,
    serial: bool = False,
    host_size: int = 1,
    host_options: Sequence[str] = (),
    sim_layout: str = "line",
    connect_timeout: float = 20.0,
) -> AsyncIterator[Rig]:
    """Simulator (or real PX4 SITL) and `count` agents, all on the test's ports.

    serial=True: the simulator serves every API link on a pty pair (`--serial-api`) and each
    agent's autopilot URL is `serial:///dev/pts/N:921600`, read from the simulator's output.
    """
    cfg = sitl_swarm(
        count,
        **swarm_ports(ports),
        altitude=altitude,
        agent=agent or tolerant_agent(),
        cvpf=cvpf,
        link=link,
        gcs_id=gcs_id,
    )
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    mav = await MavMonitor().open(ports.gcs_remote)
    px4: str | None = None
    if autopilot == "px4":
        px4 = px4_bin()
        assert px4, "DUSS_PX4_BIN is not set"
    sim = start_sim(
        procs,
        cfg,
        ports,
        spacing=sim_spacing,
        layout=sim_layout,
        status_interval=0,
        px4=px4,
        work_dir=run_dir / "px4" if px4 else None,
        params=BRISK_TAKEOFF_AND_LANDING,
        extra=["--serial-api"] if serial else (),
    )
    await asyncio.to_thread(wait_sim_ready, sim)
    if serial:
        urls = await serial_urls(sim, count)
        cfg = dataclasses.replace(
            cfg, vehicles=tuple(dataclasses.replace(v, autopilot=urls[v.id]) for v in cfg.vehicles)
        )
    cfg_path = write_config(cfg, tmp_path / "swarm.yaml")
    epoch = time.time()
    agents = start_agents(
        procs,
        cfg_path,
        run_dir,
        cfg.vehicle_ids,
        epoch,
        env=agent_env,
        connect_timeout=connect_timeout,
        host_size=host_size,
        host_options=host_options,
    )
    try:
        yield Rig(cfg, cfg_path, run_dir, epoch, procs, mav, sim, agents)
    finally:
        mav.close()


_SERIAL_LINE = re.compile(r"^vehicle (\d+) API serial (\S+) (\d+) baud$", re.M)


async def serial_urls(sim: Child, count: int, timeout: float = 20.0) -> dict[int, str]:
    """MAVSDK URLs of the simulator's serial API links (`serial://PATH:BAUD`), by vehicle id."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = {
            int(m[1]): f"serial://{m[2]}:{m[3]}" for m in _SERIAL_LINE.finditer(sim.log_text())
        }
        if len(found) >= count:
            return found
        if not sim.alive():
            break
        await asyncio.sleep(0.05)
    raise AssertionError(
        f"the simulator printed no serial paths for {count} vehicles:\n{sim.log_text()[-2000:]}"
    )


@asynccontextmanager
async def flight(
    procs: ProcessGroup, ports: Any, tmp_path: Path, count: int, **kwargs: Any
) -> AsyncIterator[Flight]:
    """A rig (same options) and a driver standing in for the GCS."""
    async with rig(procs, ports, tmp_path, count, **kwargs) as r, Driver(r.cfg) as d:
        yield Flight(
            r.cfg, r.cfg_path, r.run_dir, r.epoch, r.procs, r.mav, r.sim, r.agents, driver=d
        )
