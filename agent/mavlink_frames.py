"""The two MAVLink frames an offboard client trades 20 times a second, without pymavlink's parser.

GLOBAL_POSITION_INT comes in and SET_POSITION_TARGET_LOCAL_NED goes out at the control rate,
per vehicle: on an agent host of 25 that is 1,000 frames a second. pymavlink reads a frame byte
by byte in Python and builds a message object (~40-100 us a frame on a SITL machine), and packs
one through a message object too (~20 us). These two frames are handled here with one struct
call and pymavlink's own CRC (fastcrc); every other frame, and any frame these functions do not
take whole (MAVLink 1, signed, another message, a bad CRC), goes through pymavlink as before.
The bytes are pymavlink's (tests/agent/test_mavlink_frames.py compares them).
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

_V2_MAGIC = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id (24 bit)
HEADER_LEN = 10

_GPI = mavlink2.MAVLink_global_position_int_message
GPI_ID: int = _GPI.id
_GPI_EXTRA = bytes((_GPI.crc_extra,))
_GPI_STRUCT = struct.Struct(_GPI.unpacker.format)  # lat, lon... in wire order
_GPI_LEN = _GPI_STRUCT.size

_SP = mavlink2.MAVLink_set_position_target_local_ned_message
SETPOINT_ID: int = _SP.id
_SP_EXTRA = bytes((_SP.crc_extra,))
_SP_STRUCT = struct.Struct(_SP.unpacker.format)  # time, x..yaw_rate, mask, target, frame


def _crc(data: bytes) -> int:
    return x25crc(data).crc


def global_position_int(
    frame: bytes, sysid: int, compid: int
) -> tuple[int, int, int, int, int, int, int, int, int] | None:
    """(time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg) if `frame` is exactly one
    unsigned MAVLink 2 GLOBAL_POSITION_INT from (sysid, compid) with a good CRC, else None."""
    n = len(frame)
    if n < HEADER_LEN + 3 or frame[0] != _V2_MAGIC or frame[2] != 0:  # incompat 0: unsigned
        return None
    plen = frame[1]
    if (
        n != HEADER_LEN + plen + 2
        or plen > _GPI_LEN
        or frame[7] != GPI_ID
        or frame[8] != 0
        or frame[9] != 0
        or frame[5] != sysid
        or frame[6] != compid
    ):
        return None
    end = HEADER_LEN + plen
    if _crc(frame[1:end] + _GPI_EXTRA) != frame[end] | frame[end + 1] << 8:
        return None
    payload = frame[HEADER_LEN:end]
    if plen < _GPI_LEN:  # MAVLink 2 drops a payload's trailing zero bytes
        payload += bytes(_GPI_LEN - plen)
    return _GPI_STRUCT.unpack(payload)  # type: ignore[return-value]


def set_position_target_local_ned(
    seq: int,
    sysid: int,
    compid: int,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    coordinate_frame: int,
    type_mask: int,
    values: tuple[float, ...],
) -> bytes:
    """The unsigned MAVLink 2 frame pymavlink packs for these fields; `values` are x, y, z, vx,
    vy, vz, afx, afy, afz, yaw, yaw_rate (pymavlink's wire order)."""
    payload = _SP_STRUCT.pack(
        time_boot_ms, *values, type_mask, target_system, target_component, coordinate_frame
    )
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    body = (
        _HEADER.pack(
            _V2_MAGIC, plen, 0, 0, seq, sysid, compid, SETPOINT_ID & 0xFFFF, SETPOINT_ID >> 16
        )
        + payload[:plen]
    )
    crc = _crc(body[1:] + _SP_EXTRA)
    return body + bytes((crc & 0xFF, crc >> 8))
