"""The client's own GLOBAL_POSITION_INT reader and setpoint packer against pymavlink's."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from agent import mavlink_frames as frames

u8 = st.integers(0, 255)
i32 = st.integers(-(2**31), 2**31 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


def _gpi(values: tuple[int, ...], seq: int = 0, sysid: int = 1, compid: int = 1) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(mavlink2.MAVLink_global_position_int_message(*values).pack(mav))


gpi_values = st.tuples(
    st.integers(0, 2**32 - 1), i32, i32, i32, i32, i16, i16, i16, st.integers(0, 65535)
)


@given(gpi_values, u8)
def test_a_position_frame_reads_as_pymavlink_reads_it(values: tuple[int, ...], seq: int) -> None:
    frame = _gpi(values, seq)
    rx = mavlink2.MAVLink(None)
    (msg,) = rx.parse_buffer(frame)
    ref = tuple(getattr(msg, f) for f in msg.ordered_fieldnames)
    assert frames.global_position_int(frame, 1, 1) == ref == values


def test_zeros_at_the_end_are_restored() -> None:
    values = (1000, 473977418, 85455940, 500000, 0, 0, 0, 0, 0)
    frame = _gpi(values)
    assert frame[1] < 28  # pymavlink truncated the payload
    assert frames.global_position_int(frame, 1, 1) == values
    assert frames.global_position_int(_gpi((0,) * 9), 1, 1) == (0,) * 9


def test_anything_else_is_left_to_pymavlink() -> None:
    values = (1000, 473977418, 85455940, 500000, 6000, 1, 2, 3, 9000)
    good = _gpi(values)
    assert frames.global_position_int(good, 1, 1) == values
    bad_crc = good[:-1] + bytes(((good[-1] + 1) & 0xFF,))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
    v1 = bytes(mavlink2.MAVLink_global_position_int_message(*values).pack(mav, force_mavlink1=True))
    signed = bytearray(good)
    signed[2] = 1  # the signed flag: pymavlink checks signatures, this reader does not
    for frame in (
        bad_crc,
        heartbeat,
        v1,
        bytes(signed),
        good[:-1],  # truncated
        good + good,  # two frames in one datagram
        good + b"\x00",
        b"",
        b"\xfd",
        _gpi(values, sysid=2),  # another system
        _gpi(values, compid=191),  # another component
    ):
        assert frames.global_position_int(frame, 1, 1) is None, frame


@given(
    u8,
    st.integers(0, 2**32 - 1),
    u8,
    u8,
    u8,
    st.integers(0, 65535),
    st.tuples(*[f32] * 11),
)
def test_a_setpoint_packs_to_pymavlink_s_bytes(
    seq: int, ms: int, tsys: int, tcomp: int, frame_id: int, mask: int, vals: tuple[float, ...]
) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    mav.seq = seq
    ref = mavlink2.MAVLink_set_position_target_local_ned_message(
        ms, tsys, tcomp, frame_id, mask, *vals
    ).pack(mav)
    got = frames.set_position_target_local_ned(seq, 245, 190, ms, tsys, tcomp, frame_id, mask, vals)
    assert got == bytes(ref)
    rx = mavlink2.MAVLink(None)
    (msg,) = rx.parse_buffer(got)
    assert msg.get_msgId() == frames.SETPOINT_ID
    assert msg.vx == vals[3] or (math.isnan(msg.vx) and math.isnan(vals[3]))
