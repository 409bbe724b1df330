"""A pymavlink client checks the simulator's wire behaviour against PX4's (docs/sitl.md)."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest

from sitl import PARAM_DEFS
from tests.sitl.mavclient import MavClient

pytestmark = pytest.mark.timeout(90)

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
HOLD_MODE = (4 << 16) | (3 << 24)


@pytest.fixture
def client(start_sim: Any, ports: Any) -> Iterator[MavClient]:
    start_sim(2, "--no-gps", "1")
    c = MavClient(ports.api_remote)
    try:
        c.hello(1)
        yield c
    finally:
        c.close()


def _decode_custom(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def test_heartbeat_fields_and_custom_mode(client: MavClient, ports: Any) -> None:
    hb = client.recv("HEARTBEAT", sysid=1, timeout=3.0)
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
    assert hb.get_srcComponent() == 1
    # disarmed in Hold, armable (standby) once the estimate is valid, 3.0 s after start (PX4
    # SITL: 3.4-3.9 s after its launcher starts, of which our simulator needs ~1 s to come up)
    hb = client.recv("HEARTBEAT", sysid=1, timeout=8.0, cond=lambda h: h.system_status == 3)
    assert client.recv("SYSTEM_TIME", sysid=1, timeout=2.0).time_boot_ms >= 3000
    assert hb.base_mode == 29 and hb.custom_mode == HOLD_MODE
    assert _decode_custom(hb.custom_mode) == (4, 3)
    # Position mode while disarmed is accepted (two acks, PX4's receiver then commander)
    client.command(1, 176, 1, 3, 0)
    assert client.ack(176) == ACCEPTED
    assert client.ack(176) == ACCEPTED
    hb = client.recv("HEARTBEAT", sysid=1, timeout=3.0, cond=lambda h: h.custom_mode != HOLD_MODE)
    assert _decode_custom(hb.custom_mode) == (3, 0) and hb.base_mode == 81
    # no RC in SITL: Position cannot arm, so system_status is not standby
    assert hb.system_status == 0
    sys_status = client.recv("SYS_STATUS", sysid=1, timeout=2.0)
    assert sys_status.onboard_control_sensors_health & (1 << 5)  # GPS healthy
    assert not sys_status.onboard_control_sensors_health & (1 << 28)  # not armable here

    # vehicle 2 (system id 2) has no GPS fix: not armable, no position messages
    other = MavClient(ports.api_remote + 1)
    try:
        other.hello(2)
        gps = other.recv("GPS_RAW_INT", sysid=2, timeout=2.0)
        assert gps.fix_type <= 1 and gps.satellites_visible == 0
        st = other.recv("SYS_STATUS", sysid=2, timeout=2.0)
        assert st.onboard_control_sensors_present & (1 << 5)
        assert not st.onboard_control_sensors_health & ((1 << 5) | (1 << 28))
        assert other.recv("GLOBAL_POSITION_INT", sysid=2, timeout=1.0) is None
        assert other.recv("HEARTBEAT", sysid=2, timeout=2.0).system_status == 0
        # arm with no position: refused with PX4's answer
        assert other.command_ack(2, 400, 1) == TEMP_REJECTED
        assert other.wait_text("Arming denied") is not None
    finally:
        other.close()


def test_gcs_link_sees_every_vehicle(start_sim: Any, ports: Any) -> None:
    start_sim(3)
    gcs = MavClient(ports.gcs_remote)
    try:
        seen: set[int] = set()
        deadline = time.monotonic() + 4.0
        while len(seen) < 3 and time.monotonic() < deadline:
            hb = gcs.recv("HEARTBEAT", timeout=1.0)
            if hb is not None:
                seen.add(hb.get_srcSystem())
        assert seen == {1, 2, 3}
    finally:
        gcs.close()


def test_param_list_complete_and_consistent(client: MavClient) -> None:
    client.mav.param_request_list_send(1, 1)
    got: dict[int, Any] = {}
    count = None
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (count is None or len(got) < count):
        m = client.recv("PARAM_VALUE", timeout=1.0, sysid=1)
        if m is None:
            continue
        count = m.param_count
        got[m.param_index] = m
    assert count == len(PARAM_DEFS)
    assert sorted(got) == list(range(count))
    names = [got[k].param_id for k in range(count)]
    assert names == [d.name for d in PARAM_DEFS] and len(set(names)) == count
    for k, d in enumerate(PARAM_DEFS):
        assert got[k].param_type == int(d.type)
    sys_id = next(m for m in got.values() if m.param_id == "MAV_SYS_ID")
    assert sys_id.param_type == 6
    assert struct.unpack("<i", struct.pack("<f", sys_id.param_value))[0] == 1  # bytewise

    # set a REAL32 and read it back by name and by index
    client.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.0, 9)
    echo = client.recv("PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(4.0) and echo.param_type == 9
    client.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    assert client.recv(
        "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT"
    ).param_value == pytest.approx(4.0)
    idx = [d.name for d in PARAM_DEFS].index("COM_OBL_RC_ACT")
    client.mav.param_request_read_send(1, 1, b"", idx)
    assert (
        client.recv("PARAM_VALUE", cond=lambda m: m.param_index == idx).param_id == "COM_OBL_RC_ACT"
    )
    # INT32 set with the bytewise encoding
    wire = struct.unpack("<f", struct.pack("<i", 5))[0]
    client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, 6)
    echo = client.recv("PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 5
    # wrong type: value unchanged, the echo carries the real type, and a STATUSTEXT says why
    client.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.0, 6)
    echo = client.recv("PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(4.0) and echo.param_type == 9
    assert client.wait_text("type mismatch") is not None
    client.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert client.wait_text("unknown param") is not None

    # QGC's mission, fence and rally downloads: empty lists
    for mission_type in (0, 1, 2):
        client.mav.mission_request_list_send(1, 1, mission_type)
        mc = client.recv("MISSION_COUNT", cond=lambda m, t=mission_type: m.mission_type == t)
        assert mc is not None and mc.count == 0


def test_message_intervals_and_requests(client: MavClient) -> None:
    assert 50 <= client.count("ATTITUDE", 1.0) <= 150  # PX4 ONBOARD default 100 Hz
    assert client.command_ack(1, 511, 30, 100000) == ACCEPTED  # ATTITUDE at 10 Hz
    client.drain()
    assert 6 <= client.count("ATTITUDE", 2.0) <= 14 * 2
    assert client.command_ack(1, 511, 30, -1) == ACCEPTED  # off
    # Telemetry already batched before the command may still follow the ack. Two SYS_STATUS
    # (5 Hz) later, the second was made after the command, and everything sent before it has
    # been read past: from there on no ATTITUDE may come (a barrier, not a fixed sleep).
    for _ in range(2):
        assert client.recv("SYS_STATUS", timeout=5.0) is not None
    assert client.count("ATTITUDE", 1.0) == 0
    assert client.command_ack(1, 511, 30, 0) == ACCEPTED  # back to default
    client.drain()
    assert client.count("ATTITUDE", 1.0) >= 50
    assert client.command_ack(1, 511, 0, 100000) == FAILED  # HEARTBEAT cannot be changed
    assert client.command_ack(1, 511, 9999, 100000) == FAILED  # unknown stream
    client.command(1, 510, 33)
    mi = client.recv("MESSAGE_INTERVAL", cond=lambda m: m.message_id == 33)
    assert mi.interval_us == 20000
    # REQUEST_MESSAGE and the legacy requests
    client.command(1, 512, 148)
    av = client.recv("AUTOPILOT_VERSION", sysid=1)
    assert av.capabilities & (1 << 13) and av.capabilities & 16  # MAVLINK2, bytewise params
    assert (av.flight_sw_version >> 24) == 1 and ((av.flight_sw_version >> 16) & 0xFF) == 16
    assert client.ack(512) == ACCEPTED
    client.command(1, 520, 1)
    assert client.recv("AUTOPILOT_VERSION", sysid=1) is not None
    client.command(1, 512, 242)
    home = client.recv("HOME_POSITION", sysid=1)
    # the estimated position at boot, as PX4's: within EKF2's error (~0.2 m) of the spawn point
    assert home.latitude == pytest.approx(473977420, abs=90)
    client.command(1, 410)
    assert client.recv("HOME_POSITION", sysid=1) is not None
    assert client.command_ack(1, 512, 12345) == FAILED


def test_rejections_are_answered(client: MavClient) -> None:
    # standby (armable) once the estimate is valid: 3.0 s after start, as PX4 SITL (measured)
    assert (
        client.recv("HEARTBEAT", sysid=1, cond=lambda h: h.system_status == 3, timeout=8.0)
        is not None
    )
    # unknown command, commands for another system, DO_REPOSITION without CHANGE_MODE
    assert client.command_ack(1, 31000) == UNSUPPORTED
    client.command(7, 400, 1)
    assert client.ack(400) == FAILED
    client.command(1, 400, 1, target_component=42)
    assert client.ack(400) == FAILED
    assert client.command_ack(1, 192, -1, 0, 0, math.nan, 47.0, 8.0, 500.0) == UNSUPPORTED
    assert client.command_ack(1, 185, 1) == DENIED  # termination while disarmed
    # arm, take off, then ask for things PX4 refuses in the air
    assert client.command_ack(1, 400, 1) == ACCEPTED
    assert client.command_ack(1, 22) == ACCEPTED
    assert client.wait_text("Using default takeoff altitude") is not None
    alt = client.recv(
        "GLOBAL_POSITION_INT", sysid=1, timeout=12.0, cond=lambda m: m.relative_alt > 1500
    )
    assert alt is not None
    assert client.command_ack(1, 400, 0) == TEMP_REJECTED  # disarm in the air
    assert client.wait_text("Disarming denied") is not None
    client.command(1, 176, 1, 6, 0)  # OFFBOARD without setpoints
    assert client.ack(176) == ACCEPTED  # MAVLink receiver
    assert client.ack(176) == TEMP_REJECTED  # commander
    assert client.wait_text("Switching to Offboard is currently not available") is not None
    hb = client.recv("HEARTBEAT", sysid=1, timeout=2.0)
    assert hb.custom_mode != (6 << 16)
    # kill: forced disarm in the air
    assert client.command_ack(1, 400, 0, 21196) == ACCEPTED
    hb = client.recv("HEARTBEAT", sysid=1, timeout=2.0)
    assert not hb.base_mode & 128
