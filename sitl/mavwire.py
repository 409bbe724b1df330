"""MAVLink 2 framing for the simulator: a fast encoder and a crash-proof decoder.

pymavlink's `pack` computes the X.25 CRC byte by byte in Python, which dominates the cost of a
100-vehicle swarm streaming PX4's default rates. The encoder here packs the payload with one
precompiled `struct.Struct` per message and computes the CRC in C: CRC-16/MCRF4XX (MAVLink's
X.25) is the bit-reflection of CRC-16/CCITT-FALSE, so `binascii.crc_hqx` on bit-reversed bytes,
bit-reversed back, gives the same checksum. Frames are not payload-truncated (valid MAVLink 2;
every parser zero-fills). `VectorFramer` makes the same frames for many rows at once with numpy.
Decoding uses pymavlink's parser (CRC checked) behind a wrapper that never raises.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

_REV = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_REV16 = [int(f"{v:016b}"[::-1], 2) for v in range(65536)]
_HEADER = struct.Struct("<BBBBBBBHB")


_crc_hqx = binascii.crc_hqx
_CRC_BYTES = [v.to_bytes(2, "little") for v in range(65536)]


def x25crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX, computed in C via crc_hqx on bit-reversed bytes."""
    return _REV16[binascii.crc_hqx(data.translate(_REV), 0xFFFF)]


class Encoder:
    """Packs one message type; `frame(seq, sysid, compid, *values)` returns wire bytes.

    values are in the message's wire order (`ordered_fieldnames`), arrays flattened.
    """

    __slots__ = (
        "crc_extra",
        "extra_rev",
        "length",
        "msgid",
        "msgid_hi",
        "msgid_lo",
        "name",
        "payload",
    )

    def __init__(self, msgcls: Any) -> None:
        self.payload = struct.Struct(msgcls.unpacker.format)
        self.length = self.payload.size
        self.msgid = int(msgcls.id)
        self.crc_extra = bytes([msgcls.crc_extra])
        self.extra_rev = self.crc_extra.translate(_REV)
        self.msgid_lo = self.msgid & 0xFFFF
        self.msgid_hi = self.msgid >> 16
        self.name = str(msgcls.msgname)

    def frame(self, seq: int, sysid: int, compid: int, *values: Any) -> bytes:
        return self.frame_payload(seq, sysid, compid, self.payload.pack(*values))

    def frame_payload(self, seq: int, sysid: int, compid: int, payload: bytes) -> bytes:
        """Frame an already packed payload (payloads are shared between links)."""
        head = _HEADER.pack(
            0xFD, self.length, 0, 0, seq & 0xFF, sysid, compid, self.msgid_lo, self.msgid_hi
        )
        body = head + payload
        crc = _REV16[_crc_hqx(self.extra_rev, _crc_hqx(body[1:].translate(_REV), 0xFFFF))]
        return body + _CRC_BYTES[crc]


_ENCODERS: dict[str, Encoder] = {}


def encoder(name: str) -> Encoder:
    """The cached Encoder of a message by its MAVLink name, e.g. "ATTITUDE"."""
    enc = _ENCODERS.get(name)
    if enc is None:
        cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
        enc = _ENCODERS[name] = Encoder(cls)
    return enc


class VectorFramer:
    """Frames of one message type for many (seq, sysid, payload) rows at once, with numpy.

    The frame's CRC (X.25 over the header after the magic byte, the payload and CRC_EXTRA) is
    affine in the frame's bytes: it is the CRC of the all-zero frame XOR one table entry per byte
    that varies (seq, sysid, every payload byte). The tables are built from `Encoder`'s own
    frames, so the bytes are the ones `Encoder.frame_payload` makes.
    """

    def __init__(self, name: str, compid: int) -> None:
        enc = encoder(name)
        n = self.length = enc.length
        self.size = 10 + n + 2
        zero = bytes(n)
        f0 = enc.frame_payload(0, 0, compid, zero)
        self._header = np.frombuffer(f0[:10], np.uint8)
        self._c0 = int.from_bytes(f0[-2:], "little")

        def delta(seq: int, sysid: int, payload: bytes) -> int:
            crc = int.from_bytes(enc.frame_payload(seq, sysid, compid, payload)[-2:], "little")
            return crc ^ self._c0

        def table(bit_deltas: list[int]) -> np.ndarray:
            t = np.zeros(256, np.uint16)
            values = np.arange(256)
            for j, d in enumerate(bit_deltas):
                t[(values >> j) & 1 == 1] ^= d
            return t

        self._seq = table([delta(1 << j, 0, zero) for j in range(8)])
        self._sysid = table([delta(0, 1 << j, zero) for j in range(8)])
        self._payload = np.stack(
            [
                table(
                    [delta(0, 0, bytes(k) + bytes([1 << j]) + bytes(n - k - 1)) for j in range(8)]
                )
                for k in range(n)
            ]
        )
        self._cols = np.arange(n)

    def payload_crc(self, payloads: np.ndarray) -> np.ndarray:
        """(m,) the payload bytes' part of the CRC of each row of (m, length) uint8."""
        return np.bitwise_xor.reduce(self._payload[self._cols, payloads], axis=1)

    def frames(
        self, seq: np.ndarray, sysid: np.ndarray, payloads: np.ndarray, payload_crc: np.ndarray
    ) -> bytes:
        """m frames back to back (each `size` bytes); seq, sysid (m,) in 0..255."""
        out = np.empty((len(seq), self.size), np.uint8)
        out[:, :10] = self._header
        out[:, 4] = seq
        out[:, 5] = sysid
        out[:, 10 : 10 + self.length] = payloads
        crc = self._c0 ^ self._seq[seq] ^ self._sysid[sysid] ^ payload_crc
        out[:, -2] = crc & 0xFF
        out[:, -1] = crc >> 8
        return out.tobytes()


_FRAMERS: dict[tuple[str, int], VectorFramer] = {}


def vector_framer(name: str, compid: int) -> VectorFramer:
    """The cached VectorFramer of a message sent by component `compid`."""
    got = _FRAMERS.get((name, compid))
    if got is None:
        got = _FRAMERS[(name, compid)] = VectorFramer(name, compid)
    return got


class FastMessage:
    """A decoded message with pymavlink's attribute names and accessors (fast path)."""

    __slots__ = ("__dict__", "_comp", "_name", "_sys")

    def __init__(self, name: str, sysid: int, compid: int, fields: dict[str, Any]) -> None:
        self._name = name
        self._sys = sysid
        self._comp = compid
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:
        return self._sys

    def get_srcComponent(self) -> int:
        return self._comp


class _Fast:
    __slots__ = ("extra_rev", "fields", "length", "name", "unpack")

    def __init__(self, msgcls: Any) -> None:
        st = struct.Struct(msgcls.unpacker.format)
        self.unpack = st.unpack
        self.length = st.size
        self.fields = tuple(msgcls.ordered_fieldnames)
        self.name = str(msgcls.msgname)
        self.extra_rev = bytes([msgcls.crc_extra]).translate(_REV)


# The messages clients stream (offboard setpoints at 20 Hz, heartbeats): decoded without
# pymavlink's byte-by-byte parser. Everything else goes through pymavlink.
_FAST = {
    int(c.id): _Fast(c)
    for c in (
        mavlink2.MAVLink_set_position_target_local_ned_message,
        mavlink2.MAVLink_set_position_target_global_int_message,
        mavlink2.MAVLink_heartbeat_message,
    )
}


@dataclass
class Decoder:
    """One parser per link (pymavlink keeps per-stream state); never raises on bad input.

    stream=True (a serial port): reads cut frames anywhere, so a partial frame is kept for the
    next read instead of being discarded at the end of a datagram.
    """

    stream: bool = False
    bad_frames: int = 0
    unknown: int = 0
    _mav: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def feed(self, data: bytes) -> list[Any]:
        """Every good message in a datagram; bad CRCs, junk and unknown ids are counted."""
        if not self.stream:
            fast = self._fast(data)
            if fast is not None:
                return fast
        out: list[Any] = []
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:
            self.bad_frames += 1
            self._reset()
            return out
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self.bad_frames += 1
            elif t == "UNKNOWN" or t.startswith("UNKNOWN"):
                self.unknown += 1
            else:
                out.append(m)
        # A datagram is a whole unit on UDP: never carry a partial frame into the next one.
        if not self.stream and self._mav.buf_len() > 0:
            self._reset()
        return out

    def _fast(self, data: bytes) -> list[Any] | None:
        """A datagram holding exactly one frequent MAVLink 2 frame; None = use pymavlink."""
        n = len(data)
        if n < 12 or data[0] != 0xFD:
            return None
        plen = data[1]
        if n != 12 + plen + (13 if data[2] & 1 else 0):
            return None
        spec = _FAST.get(data[7] | (data[8] << 8) | (data[9] << 16))
        if spec is None or plen > spec.length:
            return None
        crc = _REV16[
            _crc_hqx(spec.extra_rev, _crc_hqx(data[1 : 10 + plen].translate(_REV), 0xFFFF))
        ]
        if crc != data[10 + plen] | (data[11 + plen] << 8):
            self.bad_frames += 1
            return []
        payload = data[10 : 10 + plen]
        if plen < spec.length:  # MAVLink 2 trailing-zero truncation
            payload += bytes(spec.length - plen)
        values = spec.unpack(payload)
        return [
            FastMessage(spec.name, data[5], data[6], dict(zip(spec.fields, values, strict=True)))
        ]

    def _reset(self) -> None:
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True
