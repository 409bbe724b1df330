"""agent.mavlink_autopilot: the pymavlink client on the event loop, against a scripted autopilot
on loopback (a plain UDP socket speaking pymavlink) for the wire protocol, then flying `duss
sitl` and real PX4 for the whole flight (tests/agent/test_mavlink_client.py flies agents)."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agent.mavlink_autopilot import (
    COMMAND_RETRIES,
    MavlinkAutopilot,
    flight_mode_of,
    health_of,
    parse_udpin,
)
from duss.errors import AutopilotError

HOLD_BASE, HOLD_CUSTOM = 29, (4 << 16) | (3 << 24)
_SENSORS = 1 | 2 | 4 | 8 | 32  # gyro, accel, mag, baro, GPS
_PREARM = 1 << 28


async def _until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        await asyncio.sleep(0.01)


class FakeAutopilot(asyncio.DatagramProtocol):
    """A PX4-like peer: sends from its own port to the client's, records what it gets, and
    answers commands with `answer(msg)` (None: silence)."""

    def __init__(self, client_port: int, sysid: int = 1) -> None:
        self.client = ("127.0.0.1", client_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.got: list[Any] = []
        self.answer: Callable[[Any], int | None] = lambda msg: 0
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for msg in self.rx.parse_buffer(data) or ():
            self.got.append(msg)
            if msg.get_type() == "COMMAND_LONG":
                result = self.answer(msg)
                if result is not None:
                    self.send(
                        mavlink2.MAVLink_command_ack_message(msg.command, result, 0, 0, 245, 190)
                    )

    def send(self, msg: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(msg.pack(self.mav), self.client)

    def raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data, self.client)

    def heartbeat(self, base: int = HOLD_BASE, custom: int = HOLD_CUSTOM, compid: int = 1) -> None:
        hb = mavlink2.MAVLink_heartbeat_message(2, 12, base, custom, 3, 3)
        if compid == 1:
            self.send(hb)
        else:
            other = mavlink2.MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=compid)
            self.raw(hb.pack(other))

    def commands(self, cmd: int) -> list[Any]:
        return [m for m in self.got if m.get_type() == "COMMAND_LONG" and m.command == cmd]


async def _pair(ports: Any) -> tuple[MavlinkAutopilot, FakeAutopilot]:
    """A connected client and its fake autopilot (one heartbeat sent)."""
    port = ports.api_remote
    loop = asyncio.get_running_loop()
    _, fake = await loop.create_datagram_endpoint(
        lambda: FakeAutopilot(port), local_addr=("127.0.0.1", ports.api_local)
    )
    ap = MavlinkAutopilot(f"udpin://127.0.0.1:{port}")
    connecting = asyncio.ensure_future(ap.connect(5.0))
    while not connecting.done():
        fake.heartbeat()
        await asyncio.sleep(0.05)
    await connecting
    return ap, fake


def _close(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
    ap.close()
    assert fake.transport is not None
    fake.transport.close()


def _run(ports: Any, body: Callable[[MavlinkAutopilot, FakeAutopilot], Awaitable[None]]) -> None:
    async def main() -> None:
        ap, fake = await _pair(ports)
        try:
            await body(ap, fake)
        finally:
            _close(ap, fake)

    asyncio.run(main())


# -- pure parts ---------------------------------------------------------------------------------
def test_px4_modes_read_as_mavsdk_names_them() -> None:
    cases = {
        (4, 3): "HOLD",
        (4, 2): "TAKEOFF",
        (4, 5): "RETURN_TO_LAUNCH",
        (4, 6): "LAND",
        (6, 0): "OFFBOARD",
        (3, 0): "POSCTL",
        (4, 9): "UNKNOWN",  # precision land: a sub mode MAVSDK does not know
        (10, 0): "MANUAL",  # flight termination
    }
    for (main, sub), name in cases.items():
        assert flight_mode_of(1 | 128, (main << 16) | (sub << 24)) == name, (main, sub)
    assert flight_mode_of(128, 6 << 16) is None  # no custom mode: nothing to say


def test_health_follows_mavsdk_s_rules() -> None:
    assert health_of(_SENSORS, _SENSORS, seen_local_ned=False, home=True) == ()
    no_gps = _SENSORS & ~32
    assert health_of(_SENSORS, no_gps, False, True) == ("local_position", "global_position")
    # a LOCAL_POSITION_NED counts as local position ok, as in MAVSDK
    assert health_of(_SENSORS, no_gps, True, True) == ("global_position",)
    assert health_of(_SENSORS, _SENSORS & ~1, False, False) == (
        "gyrometer_calibration",
        "home_position",
    )
    # a sensor not present is not failing
    assert health_of(_SENSORS & ~4, _SENSORS & ~4, False, True) == ()


def test_only_udpin_urls_are_taken() -> None:
    assert parse_udpin("udpin://127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert parse_udpin("udpin://:14541") == ("0.0.0.0", 14541)
    for bad in ("serial:///dev/ttyTHS1:921600", "udpout://127.0.0.1:14540", "udpin://x", "14540"):
        with pytest.raises(AutopilotError, match="udpin://HOST:PORT"):
            MavlinkAutopilot(bad)


# -- on the wire --------------------------------------------------------------------------------
def test_an_autopilot_that_never_speaks_is_a_clear_error(ports) -> None:
    async def main() -> None:
        ap = MavlinkAutopilot(f"udpin://127.0.0.1:{ports.api_remote}")
        with pytest.raises(AutopilotError, match=r"no autopilot answered within 0\.5 s"):
            await ap.connect(0.5)
        ap.close()  # a second close is harmless

    asyncio.run(main())


def test_a_busy_port_is_a_clear_error(ports) -> None:
    async def main() -> None:
        first = MavlinkAutopilot(f"udpin://127.0.0.1:{ports.api_remote}")
        second = MavlinkAutopilot(f"udpin://127.0.0.1:{ports.api_remote}")
        connecting = asyncio.ensure_future(first.connect(2.0))
        await asyncio.sleep(0.1)
        with pytest.raises(AutopilotError, match="cannot open"):
            await second.connect(1.0)
        connecting.cancel()
        first.close()

    asyncio.run(main())


def test_telemetry_and_garbage(ports) -> None:
    """Malformed datagrams are dropped and the link goes on; telemetry reads as MAVSDK's."""

    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        changes: list[float] = []
        ap.on_change = lambda: changes.append(time.monotonic())
        for junk in (b"", b"\xfd", b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00garbage", bytes(300)):
            fake.raw(junk)
        good = mavlink2.MAVLink_global_position_int_message(
            1000, 473977418, 85455938, 493000, 5000, 150, -50, 20, 9000
        )
        frame = bytearray(good.pack(fake.mav))
        frame[-3] ^= 0xFF  # a bad CRC: dropped
        fake.raw(bytes(frame))
        await asyncio.sleep(0.1)
        assert math.isnan(ap.snapshot().lat)
        fake.send(good)
        fake.send(
            mavlink2.MAVLink_sys_status_message(
                _SENSORS | _PREARM, _SENSORS | _PREARM, _SENSORS | _PREARM,
                250, 16000, 100, 87, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip
        fake.send(mavlink2.MAVLink_extended_sys_state_message(0, 2))
        fake.heartbeat(base=HOLD_BASE | 128)
        await _until(lambda: ap.snapshot().landed_state == "IN_AIR", 2.0, "landed state")
        s = ap.snapshot()
        assert s.connected and s.armed and s.in_air and s.flight_mode == "HOLD"
        assert (s.lat, s.lon) == pytest.approx((47.3977418, 8.5455938))
        assert (s.alt_amsl, s.rel_alt) == pytest.approx((493.0, 5.0))
        assert s.vel_ned == pytest.approx((1.5, -0.5, 0.2))
        assert s.position_t == s.velocity_t and math.isfinite(s.position_t)
        assert ap.heading_deg() == pytest.approx(90.0)
        assert s.battery == pytest.approx(0.87)
        assert s.armable and s.health_failing == ("home_position",) and not s.health_ok
        fake.send(mavlink2.MAVLink_home_position_message(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
        fake.send(mavlink2.MAVLink_battery_status_message(0, 0, 0, 0, [0] * 10, 0, 0, 0, 42))
        fake.send(
            mavlink2.MAVLink_sys_status_message(
                *([_SENSORS | _PREARM] * 3), 0, 0, 0, 87, *([0] * 6)
            )
        )
        await _until(lambda: ap.snapshot().health_ok, 2.0, "home position ok")
        assert ap.snapshot().battery == pytest.approx(0.42)  # BATTERY_STATUS wins once seen
        # another component's heartbeat says nothing of the autopilot's mode or arming
        fake.heartbeat(base=29, custom=6 << 16, compid=100)
        await asyncio.sleep(0.1)
        assert ap.snapshot().flight_mode == "HOLD" and ap.snapshot().armed
        assert changes  # armed, mode and landed state changes were told

    _run(ports, body)


def test_heartbeats_out_and_the_connection_s_timeout(ports) -> None:
    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        lost = asyncio.Event()
        ap.on_change = lambda: lost.set() if not ap.snapshot().connected else None
        await _until(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.got), 3.0, "a heartbeat")
        hb = next(m for m in fake.got if m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (245, 190, 6)
        t0 = time.monotonic()
        await asyncio.wait_for(lost.wait(), 6.0)  # no heartbeat from the autopilot since connect
        assert time.monotonic() - t0 > 2.5  # not before the 3 s (checked once a second)
        fake.heartbeat()
        await _until(lambda: ap.snapshot().connected, 2.0, "connected again")

    _run(ports, body)


def test_commands_retry_and_time_out_as_mavsdk_s(ports) -> None:
    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        fake.answer = lambda msg: None  # silence
        t0 = time.monotonic()
        with pytest.raises(AutopilotError, match="arm: TIMEOUT"):
            await ap.arm()
        took = time.monotonic() - t0
        sent = fake.commands(400)
        assert [m.confirmation for m in sent] == list(range(COMMAND_RETRIES + 1))
        assert took > 1.8, took  # all four tries waited for (the message says TIMEOUT, not 5 s)
        assert (sent[0].target_system, sent[0].target_component, sent[0].param1) == (1, 1, 1.0)

        fake.answer = lambda msg: 1  # TEMPORARILY_REJECTED
        with pytest.raises(AutopilotError, match="takeoff: COMMAND_DENIED"):
            await ap.takeoff()
        assert all(
            math.isnan(p) for p in (fake.commands(22)[0].param1, fake.commands(22)[0].param7)
        )
        fake.answer = lambda msg: 3
        with pytest.raises(AutopilotError, match="kill: UNSUPPORTED"):
            await ap.kill()
        assert fake.commands(400)[-1].param2 == 21196.0

        fake.answer = lambda msg: 0
        await ap.return_to_launch()
        rtl = fake.commands(176)[-1]
        assert (rtl.param1, rtl.param2, rtl.param3) == (1.0, 4.0, 5.0)
        assert ap.snapshot().flight_mode == "RETURN_TO_LAUNCH"  # the ack, until a heartbeat

        # two Lands at once (LAND_ALL, then the state machine's): one ack answers both
        fake.answer = lambda msg: None
        first, second = ap.land_now(), ap.land_now()
        await asyncio.sleep(0.1)
        fake.send(mavlink2.MAVLink_command_ack_message(21, 0, 0, 0, 245, 190))
        await asyncio.wait_for(asyncio.gather(first, second), 1.0)

        with pytest.raises(AutopilotError, match="NO_SETPOINT_SET"):
            await ap.start_offboard()

    _run(ports, body)


def test_offboard_setpoints_stream_and_stop_as_mavsdk_s(ports) -> None:
    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        def setpoints() -> list[Any]:
            return [m for m in fake.got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]

        ap.set_velocity_ned(1.0, -2.0, 0.5, 90.0)
        await _until(lambda: len(setpoints()) >= 1, 1.0, "the first setpoint")
        sp = setpoints()[0]
        assert (sp.coordinate_frame, sp.type_mask) == (1, 0x09C7)
        assert (sp.vx, sp.vy, sp.vz, sp.yaw) == pytest.approx((1.0, -2.0, 0.5, math.pi / 2))
        await ap.start_offboard()
        offboard = fake.commands(176)[-1]
        assert (offboard.param2, offboard.param3) == (6.0, 0.0)
        n0 = len(setpoints())  # the agent sends none now: the re-send keeps PX4's > 2 Hz
        await _until(lambda: len(setpoints()) - n0 >= 5, 3.0, "five re-sent setpoints")
        # heartbeats in Hold for longer than 3 s after the start: the stream stops
        end = time.monotonic() + 3.5
        while time.monotonic() < end:
            fake.heartbeat()
            await asyncio.sleep(0.2)
        n1 = len(setpoints())
        await asyncio.sleep(0.5)
        assert len(setpoints()) == n1
        ap.set_velocity_ned(0.0, 0.0, 0.0, 0.0)  # an explicit setpoint still leaves
        await _until(lambda: len(setpoints()) == n1 + 1, 1.0, "the explicit setpoint")

    _run(ports, body)


def test_hold_now_from_another_thread_and_the_takeoff_altitude(ports) -> None:
    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        done = threading.Event()

        def watchdog() -> None:
            ap.hold_now()
            done.set()

        threading.Thread(target=watchdog).start()
        await _until(done.is_set, 2.0, "hold_now")
        await _until(lambda: bool(fake.commands(176)), 2.0, "the hold command")
        hold = fake.commands(176)[-1]
        assert (hold.param2, hold.param3) == (4.0, 3.0)

        def echo() -> None:
            sets = [m for m in fake.got if m.get_type() == "PARAM_SET"]
            if sets:
                fake.send(
                    mavlink2.MAVLink_param_value_message(
                        b"MIS_TAKEOFF_ALT", sets[-1].param_value, 9, 1, 0
                    )
                )

        task = asyncio.ensure_future(ap.set_takeoff_altitude(6.5))
        await _until(lambda: any(m.get_type() == "PARAM_SET" for m in fake.got), 1.0, "PARAM_SET")
        echo()
        await asyncio.wait_for(task, 2.0)
        ps = next(m for m in fake.got if m.get_type() == "PARAM_SET")
        assert (ps.param_id, ps.param_value, ps.param_type) == ("MIS_TAKEOFF_ALT", 6.5, 9)

    _run(ports, body)


def test_chunked_status_texts_are_joined(ports) -> None:
    async def body(ap: MavlinkAutopilot, fake: FakeAutopilot) -> None:
        texts: list[tuple[str, str]] = []
        ap.on_status_text = lambda sev, text: texts.append((sev, text))
        fake.send(mavlink2.MAVLink_statustext_message(4, b"Arming denied: check", 0, 0))
        long = "Preflight Fail: " + "x" * 60
        fake.send(mavlink2.MAVLink_statustext_message(3, long[:50].encode(), 7, 0))
        fake.send(mavlink2.MAVLink_statustext_message(3, long[50:].encode(), 7, 1))
        await _until(lambda: len(texts) == 2, 2.0, "two texts")
        assert texts == [("WARNING", "Arming denied: check"), ("ERROR", long)]

    _run(ports, body)
