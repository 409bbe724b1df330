"""Framing and authentication: a fixed struct header, the msgpack body, a truncated HMAC tag.

Wire format (big-endian), see docs/swarmlink.md:

    magic "DS" | version u8 | flags u8 | key_id u8 | sender u16 | boot u32 | seq u32 |
    timestamp f64 | body_len u16 | body (msgpack) | tag (16 bytes)

tag = HMAC-SHA256(key, header || body)[:16] (HMAC-SHA-256-128, as IPsec's RFC 4868). The
version byte sits right after the magic so a reader rejects unknown versions before it parses
anything else. Checks run cheapest first and never raise anything but DecodeError.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from swarmlink.codec import DecodeError, DropReason, decode, encode
from swarmlink.keys import SwarmKey, key_id
from swarmlink.schema import MAX_DATAGRAM, MAX_NODE_ID, Message

MAGIC = b"DS"
VERSION = 1
FLAG_SIGNED = 0x01
TAG_BYTES = 16
_HEADER = struct.Struct(">2sBBBHIIdH")
HEADER_BYTES = _HEADER.size  # 25
OVERHEAD = HEADER_BYTES + TAG_BYTES
MAX_BODY = MAX_DATAGRAM - OVERHEAD
_SHA256 = hashlib.sha256


@dataclass(frozen=True, slots=True)
class Frame:
    """An authenticated datagram: who sent it (boot, seq, time on their clock) and what."""

    sender_id: int
    boot_id: int
    seq: int
    timestamp: float
    msg: Message


class RawFrame(NamedTuple):
    """A frame whose tag verified but whose body is not yet decoded.

    A NamedTuple, not a frozen dataclass: every datagram received builds one, and a frozen
    dataclass's __init__ (one object.__setattr__ per field) costs three times as much."""

    sender_id: int
    boot_id: int
    seq: int
    timestamp: float
    body: bytes


class _Hmac:
    """HMAC-SHA256 (RFC 2104) with the padded-key hash states computed once per key.

    Identical output to hmac.digest (tested); 2x faster per datagram because the two key
    blocks are not re-hashed for every message.
    """

    __slots__ = ("_inner", "_outer")

    def __init__(self, key: bytes) -> None:
        if len(key) > 64:
            key = _SHA256(key).digest()
        key = key.ljust(64, b"\0")
        self._inner = _SHA256(bytes(b ^ 0x36 for b in key))
        self._outer = _SHA256(bytes(b ^ 0x5C for b in key))

    def tag(self, data: bytes) -> bytes:
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()[:TAG_BYTES]


class Signer:
    """Seals outgoing messages for one sender and verifies incoming datagrams of the swarm.

    The sequence number counts every sealed datagram; `boot_id` is random per Signer, so a
    restarted sender (seq back to 1) is recognised as a new boot rather than as a replay.
    """

    def __init__(
        self,
        key: SwarmKey | bytes,
        sender_id: int,
        *,
        boot_id: int | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if isinstance(key, bytes):
            key = SwarmKey((key,), source="bytes")
        if not 1 <= sender_id <= MAX_NODE_ID:
            raise ValueError(f"sender_id must be in 1..{MAX_NODE_ID}, got {sender_id}")
        self.key = key
        self.sender_id = sender_id
        self.boot_id = secrets.randbits(32) if boot_id is None else boot_id
        self.seq = 0
        self._clock = clock
        self._sign = _Hmac(key.keys[0])
        self._sign_id = key_id(key.keys[0])
        self._verify: dict[int, list[_Hmac]] = {}
        for k in key.keys:
            self._verify.setdefault(key_id(k), []).append(_Hmac(k))

    def seal(self, msg: Message) -> bytes:
        """Header + body + tag for `msg`; raises ValueError if it would exceed MAX_DATAGRAM."""
        return self.seal_body(encode(msg))

    def seal_body(self, body: bytes) -> bytes:
        if len(body) > MAX_BODY:
            raise ValueError(f"message body is {len(body)} bytes; at most {MAX_BODY} fit")
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        header = _HEADER.pack(
            MAGIC,
            VERSION,
            FLAG_SIGNED,
            self._sign_id,
            self.sender_id,
            self.boot_id,
            self.seq,
            self._clock(),
            len(body),
        )
        signed = header + body
        return signed + self._sign.tag(signed)

    def verify(self, data: bytes) -> RawFrame:
        """Check size, magic, version, flags and tag; raises DecodeError with the drop reason."""
        n = len(data)
        if n > MAX_DATAGRAM:
            raise DecodeError(DropReason.OVERSIZED, f"{n} bytes > {MAX_DATAGRAM}")
        if n < 3:
            raise DecodeError(DropReason.TRUNCATED, f"{n} bytes")
        if data[:2] != MAGIC:
            raise DecodeError(DropReason.UNDECODABLE, "bad magic")
        if data[2] != VERSION:
            raise DecodeError(DropReason.BAD_VERSION, f"header version {data[2]}")
        if n < HEADER_BYTES:
            raise DecodeError(DropReason.TRUNCATED, f"{n} bytes < header")
        _, _, flags, kid, sender, boot, seq, ts, body_len = _HEADER.unpack_from(data)
        if not flags & FLAG_SIGNED:
            raise DecodeError(DropReason.UNSIGNED, "signed flag clear")
        end = HEADER_BYTES + body_len
        if n < end + TAG_BYTES:
            raise DecodeError(DropReason.TRUNCATED, f"{n} bytes < {end + TAG_BYTES}")
        if n > end + TAG_BYTES:
            raise DecodeError(DropReason.UNDECODABLE, "trailing bytes after the tag")
        signed = data[:end]
        tag = data[end:]
        for k in self._verify.get(kid, ()):
            if hmac.compare_digest(k.tag(signed), tag):
                break
        else:
            raise DecodeError(DropReason.FORGED, f"tag does not verify (sender {sender})")
        if sender == 0:
            raise DecodeError(DropReason.UNDECODABLE, "sender id 0")
        return RawFrame(sender, boot, seq, ts, data[HEADER_BYTES:end])

    def open(self, data: bytes) -> Frame:
        """verify + decode (no replay check: ReplayGuard is stateful and lives in the endpoint)."""
        raw = self.verify(data)
        return Frame(raw.sender_id, raw.boot_id, raw.seq, raw.timestamp, decode(raw.body))


def unsigned_frame(sender_id: int, seq: int, timestamp: float, body: bytes) -> bytes:
    """A frame with the signed flag clear and no tag: only tests and probes build these."""
    header = _HEADER.pack(MAGIC, VERSION, 0, 0, sender_id, 0, seq, timestamp, len(body))
    return header + body + bytes(TAG_BYTES)
