"""Malformed datagrams, bad CRCs, unknown ids, foreign targets, NaN/inf: never a crash or stall."""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from duss.stack import world_ports
from sitl import World, WorldConfig
from sitl.mavwire import Decoder, encoder
from tests.sitl.mavclient import MavClient

pytestmark = pytest.mark.timeout(60)


def _frame(msg: Any, sysid: int = 245, compid: int = 190) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(msg.pack(mav))


def _setpoint(
    vals: tuple[float, ...], type_mask: int = 0x09C7, frame: int = 1, target: int = 1
) -> bytes:
    x, y, z, vx, vy, vz, yaw = vals
    return _frame(
        mavlink2.MAVLink_set_position_target_local_ned_message(
            0, target, 1, frame, type_mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0
        )
    )


def _garbage() -> list[bytes]:
    good = _frame(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    unknown = bytearray(good)
    unknown[7:10] = (54321).to_bytes(3, "little")
    return [
        b"",
        b"\xfd",
        b"\xfd\xff",
        os.urandom(300),
        b"\xfe" * 50,
        good[:-3],
        bad_crc,
        bytes(unknown),
        b"\x00" * 1000,
        os.urandom(60000),
        good[:5] + os.urandom(40),
        b"\xfd\x09\x01\x00" + os.urandom(30),  # signed flag with no signature
    ]


@given(st.binary(max_size=400))
@settings(max_examples=200, deadline=None)
def test_decoder_never_raises(data: bytes) -> None:
    d = Decoder()
    assert isinstance(d.feed(data), list)
    assert isinstance(
        d.feed(data + _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))), list
    )


def test_bad_crc_and_unknown_ids_are_counted_not_parsed() -> None:
    d = Decoder()
    garbage = _garbage()
    for g in garbage[:6]:
        assert d.feed(g) == []
    assert d.feed(garbage[6]) == [] and d.bad_frames >= 1  # wrong CRC
    before = d.unknown
    assert d.feed(garbage[7]) == [] and d.unknown == before + 1  # unknown message id
    for g in garbage[8:]:
        assert d.feed(g) == []
    hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert [m.get_type() for m in d.feed(hb + hb)] == ["HEARTBEAT", "HEARTBEAT"]


def test_in_process_world_rejects_nan_setpoints(ports: Any) -> None:
    """NaN/inf setpoints never refresh the offboard signal, so OFFBOARD stays unavailable."""
    w = World(
        WorldConfig(
            count=2,
            **world_ports(ports),
        )
    )
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", ports.spare))
        dest = ("127.0.0.1", ports.api_local)
        for g in _garbage():
            s.sendto(g, dest)
        for vals in [
            (math.nan,) * 7,
            (0, 0, 0, math.inf, 0, 0, 0),
            (0, 0, 0, 1, -math.inf, 0, 0),
            (0, 0, 0, 1e30, 0, 0, 0),
            (0, 0, 0, 0, 0, 0, math.nan),
        ]:
            s.sendto(_setpoint(vals), dest)
        s.sendto(_setpoint((0, 0, 0, 1, 0, 0, 0), frame=3), dest)  # unsupported frame
        s.sendto(_setpoint((0, 0, 0, 1, 0, 0, 0), target=2), dest)  # someone else's
        for _ in range(20):
            w._receive(0.01)
            w.tick()
        v = w.vehicles[0]
        assert v.last_offboard_time == -math.inf
        assert w.vehicles[1].last_offboard_time == -math.inf
        assert w.errors == 0
        s.sendto(_setpoint((0, 0, 0, 1.0, 0, 0, 0)), dest)  # a valid one counts
        w._receive(0.05)
        assert v.last_offboard_time > 0
        s.close()
    finally:
        w.close()


def test_subprocess_survives_a_barrage(start_sim: Any, ports: Any) -> None:
    child = start_sim(1)
    c = MavClient(ports.api_remote)
    try:
        c.hello(1)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", ports.spare))
        dest = ("127.0.0.1", ports.api_local)
        for _ in range(20):
            for g in _garbage():
                s.sendto(g, dest)
        # NaN in every parameter of every command we implement, and foreign targets
        for cmd in (20, 21, 22, 176, 178, 179, 185, 192, 246, 400, 410, 510, 511, 512, 520, 9999):
            c.command(1, cmd, *([math.nan] * 7))
            c.command(1, cmd, *([math.inf] * 7))
            c.command(99, cmd, 1, 1, 1, 1, 1, 1, 1)
        c.mav.command_int_send(
            1, 1, 6, 192, 0, 0, 1, math.nan, 0, math.inf, 2**31 - 1, -(2**31), math.nan
        )
        c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", math.nan, 9)
        c.mav.param_set_send(1, 1, b"\xff\xfe\x00", 1.0, 9)
        s.close()
        # still alive, still beating, still answering (10 s: a machine shared with other suites
        # can starve the simulator for seconds; a barrage that stopped it never recovers)
        assert c.recv("HEARTBEAT", sysid=1, timeout=10.0) is not None
        c.drain()
        assert c.command_ack(1, 512, 148) == 0
        assert c.count("ATTITUDE", 1.0) >= 20  # still streaming (100 Hz when the host is idle)
        c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        pv = c.recv("PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert pv.param_value == pytest.approx(2.5)
        # the next status print (every 2 s) comes after the barrage: wait for it, then read it
        printed = child.log_text().count("errors=")
        deadline = time.monotonic() + 15.0
        while child.log_text().count("errors=") <= printed:
            assert child.alive(), child.log_text()[-2000:]
            assert time.monotonic() < deadline, "no status print within 15 s"
            time.sleep(0.1)
        log = child.log_text()
        assert "Traceback" not in log and int(log.rsplit("errors=", 1)[1].split()[0]) == 0
    finally:
        c.close()


def test_encoder_payload_sizes_match_pymavlink() -> None:
    for name in (
        "ATTITUDE",
        "GLOBAL_POSITION_INT",
        "SYS_STATUS",
        "BATTERY_STATUS",
        "AUTOPILOT_VERSION",
        "HOME_POSITION",
        "GPS_RAW_INT",
    ):
        enc = encoder(name)
        assert enc.length == struct.calcsize(
            getattr(mavlink2, f"MAVLink_{name.lower()}_message").unpacker.format
        )
