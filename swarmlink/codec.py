"""Message body codec: a dataclass <-> one msgpack array. Framing and signing: signing.py.

The body is `[type_code, field_1, field_2, ...]` in dataclass field order. Why msgpack arrays:
the C packer/unpacker does a 31-field state in ~2 us each way and keeps it to ~230 bytes (a map
keyed by name costs ~5x the decode time and twice the bytes), and msgpack's self-delimiting values
let the schema grow by appending: the evolution rule is that fields are never removed or
reordered, only appended, and always with a default. An older reader drops trailing elements it
does not know; a newer reader fills the missing trailing fields of an older writer with their
defaults. Incompatible changes bump the header version instead (signing.py), which old readers
refuse cleanly. The fixed header is a `struct` because it is checked before the HMAC.

Decoding checks the wire type of every top-level field (one cached type-signature lookup), then
runs the dataclass's own `__post_init__` value checks; `decode` raises only `DecodeError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, fields
from enum import Enum
from operator import attrgetter, itemgetter
from typing import Any, NamedTuple

import msgpack

from duss.errors import LinkError
from swarmlink.schema import (
    MAX_NODE_ID,
    Ack,
    AutopilotText,
    Command,
    GcsHeartbeat,
    Message,
    MessageError,
    VehicleState,
)


class DropReason(str, Enum):
    """Why a received datagram was dropped; LinkStats counts drops by these values."""

    TRUNCATED = "truncated"  # shorter than its header says
    OVERSIZED = "oversized"  # larger than MAX_DATAGRAM
    UNDECODABLE = "undecodable"  # not a DUSS frame, or a body that does not decode
    BAD_VERSION = "bad_version"  # unknown header version
    UNSIGNED = "unsigned"  # a frame without a tag (signed flag clear)
    FORGED = "forged"  # tag does not verify with any accepted key
    STALE = "stale"  # timestamp outside the acceptance window
    REPLAYED = "replayed"  # sequence number already seen (duplicate or replay), or old boot
    REORDERED = "reordered"  # older than the newest accepted sequence number from that sender
    SPOOFED = "spoofed"  # body names another vehicle than the authenticated sender
    UNAUTHORIZED = "unauthorized"  # an authenticated node this endpoint takes no such message from


class DecodeError(LinkError):
    """A datagram or body could not be accepted; `reason` is the drop counter it goes to."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


TYPE_CODES: dict[type, int] = {
    VehicleState: 1,
    Command: 2,
    Ack: 3,
    GcsHeartbeat: 4,
    AutopilotText: 5,
}
_BY_CODE = {v: k for k, v in TYPE_CODES.items()}

_NONE = type(None)
_F = frozenset({float, int})
_I = frozenset({int})
_B = frozenset({bool})
_S = frozenset({str})
_T = frozenset({tuple})
_M = frozenset({dict})
_OF = _F | {_NONE}
_OI = _I | {_NONE}
_OS = _S | {_NONE}
_OT = _T | {_NONE}

# Wire types allowed per field, in field order. Container contents and value ranges are checked
# by each dataclass's __post_init__ (which also turns enum strings into enums).
_WIRE: dict[type, dict[str, frozenset[type]]] = {
    VehicleState: {
        "vehicle_id": _I,
        "timestamp": _F,
        "position": _T,
        "velocity": _T,
        "seq": _I,
        "mode": _S,
        "armed": _B,
        "in_air": _B,
        "battery": _F,
        "health_ok": _B,
        "health": _T,
        "agent_state": _S,
        "formation": _S,
        "slot": _I,
        "offset": _T,
        "formation_version": _I,
        "spacing": _F,
        "target": _OT,
        "params_version": _I,
        "mission_phase": _S,
        "last_cmd_id": _I,
        "failsafe": _S,
        "neighbours": _T,
        "link_sent": _I,
        "link_received": _I,
        "link_loss_pct": _F,
        "nbr_age_p50": _F,
        "nbr_age_p99": _F,
        "loop_p50_ms": _F,
        "loop_p99_ms": _F,
        "missed_deadlines": _I,
    },
    Command: {
        "kind": _S,
        "cmd_id": _I,
        "targets": _T,
        "issued_at": _F,
        "altitude": _OF,
        "x": _OF,
        "y": _OF,
        "speed": _OF,
        "shape": _OS,
        "spacing": _OF,
        "heading_deg": _OF,
        "slots": _M,
        "target": _OT,
        "version": _OI,
        "params": _M,
        "mission": _OS,
        "confirm": _OS,
    },
    Ack: {"cmd_id": _I, "vehicle_id": _I, "status": _S, "reason": _S},
    GcsHeartbeat: {"gcs_id": _I, "seq": _I, "time": _F},
    AutopilotText: {"vehicle_id": _I, "seq": _I, "severity": _S, "text": _S, "timestamp": _F},
}


class _Spec:
    """Everything decode needs for one message type, precomputed."""

    def __init__(self, cls: type) -> None:
        names = tuple(f.name for f in fields(cls))
        wire = _WIRE[cls]
        assert tuple(wire) == names, f"_WIRE[{cls.__name__}] must list the fields in order"
        self.cls = cls
        self.names = names
        self.allowed = tuple(wire[n] for n in names)
        self.n_required = sum(
            1 for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING
        )
        # Every field, in order, with its default (required ones are always overwritten).
        self.defaults = {
            f.name: (
                f.default
                if f.default is not MISSING
                else f.default_factory()
                if f.default_factory is not MISSING
                else None
            )
            for f in fields(cls)
        }
        self.getter = attrgetter(*names)
        self.sig_ok: dict[tuple[type, ...], bool] = {}

    def check_types(self, vals: tuple[Any, ...]) -> None:
        sig = tuple(map(type, vals))
        ok = self.sig_ok.get(sig)
        if ok is None:
            ok = all(t in a for t, a in zip(sig, self.allowed, strict=False))
            if len(self.sig_ok) < 256:  # bounded: garbage must not grow the cache
                self.sig_ok[sig] = ok
        if not ok:
            for name, t, a in zip(self.names, sig, self.allowed, strict=False):
                if t not in a:
                    want = "/".join(sorted(x.__name__ for x in a))
                    raise DecodeError(
                        DropReason.UNDECODABLE,
                        f"{self.cls.__name__}.{name}: expected {want}, got {t.__name__}",
                    )


_SPECS = {cls: _Spec(cls) for cls in TYPE_CODES}
_setattr = object.__setattr__  # frozen dataclasses refuse normal assignment


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, Enum):
        return obj.value
    raise TypeError(f"cannot encode {type(obj).__name__}")


_packer = msgpack.Packer(default=_pack_default, use_bin_type=True)


def to_list(msg: Message) -> list[Any]:
    """The body array of `msg`: type code then every field in order."""
    cls = type(msg)
    try:
        code = TYPE_CODES[cls]
    except KeyError:
        raise TypeError(f"not a swarm-link message: {cls.__name__}") from None
    return [code, *_SPECS[cls].getter(msg)]


def pack_list(body: list[Any]) -> bytes:
    """msgpack bytes of a body array (tests use it to write 'newer' or 'older' bodies)."""
    return _packer.pack(body)


def encode(msg: Message) -> bytes:
    """The msgpack body of a message (unsigned; `Signer.seal` frames and signs it)."""
    return _packer.pack(to_list(msg))


def decode(body: bytes) -> Message:
    """Parse a body back into its dataclass; raises DecodeError (only) on any bad input."""
    try:
        data = msgpack.unpackb(body, raw=False, use_list=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise DecodeError(DropReason.UNDECODABLE, f"not msgpack: {exc}") from None
    if type(data) is not tuple or not data:
        raise DecodeError(DropReason.UNDECODABLE, "body is not a non-empty array")
    code = data[0]
    cls = _BY_CODE.get(code) if type(code) is int else None
    if cls is None:
        raise DecodeError(DropReason.UNDECODABLE, f"unknown message type {code!r}")
    spec = _SPECS[cls]
    vals = data[1 : 1 + len(spec.names)]  # trailing fields of a newer writer are ignored
    if len(vals) < spec.n_required:
        raise DecodeError(
            DropReason.UNDECODABLE,
            f"{cls.__name__} has {len(vals)} fields, needs {spec.n_required}",
        )
    spec.check_types(vals)
    # Build without the generated __init__ (wire types are checked above; __post_init__ runs
    # every value check), which roughly halves the cost of decoding a state.
    msg: Message = object.__new__(cls)
    if len(vals) == len(spec.names):  # the common case: a writer of this schema version
        _setattr(msg, "__dict__", dict(zip(spec.names, vals, strict=True)))
    else:
        d = dict(spec.defaults)
        d.update(zip(spec.names, vals, strict=False))
        _setattr(msg, "__dict__", d)
    try:
        msg.__post_init__()
    except (MessageError, TypeError, ValueError, AttributeError) as exc:
        raise DecodeError(DropReason.UNDECODABLE, f"invalid {cls.__name__}: {exc}") from None
    return msg


class StateDigest(NamedTuple):
    """The fields of a VehicleState that a peer's control law reads, decoded lazily.

    A vehicle hears every neighbour's state at 10 Hz and uses nine of its 31 fields; the rest
    (link counters, timing percentiles, mission phase, ...) are for the GCS. An endpoint
    opened with `state_digests=True` hands these instead of VehicleState objects: after the
    tag verified, only these fields are type- and range-checked (a bad one drops the datagram
    as `undecodable`), the others are never looked at. A NamedTuple (immutable like the
    message): a frozen dataclass's __init__ costs three times as much, once per datagram.
    """

    vehicle_id: int
    timestamp: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    seq: int
    health: tuple[str, ...]
    agent_state: str
    slot: int
    offset: tuple[float, float]


_VS_NAMES = _SPECS[VehicleState].names
#: Where each digest field sits in the body array (after the type code at 0).
_DIGEST_AT = tuple(1 + _VS_NAMES.index(f) for f in StateDigest._fields)
_digest_fields = itemgetter(*_DIGEST_AT)
_VS_CODE = TYPE_CODES[VehicleState]
_ARRAY16 = 0xDC


def body_type_code(body: bytes) -> int | None:
    """The message type code of a body without decoding it (None if it does not look like one)."""
    if len(body) > 3 and body[0] == _ARRAY16:
        return body[3] if body[3] < 0x80 else None
    if len(body) > 1 and 0x91 <= body[0] <= 0x9F:
        return body[1] if body[1] < 0x80 else None
    return None


def decode_state_digest(body: bytes) -> StateDigest:
    """A VehicleState body's StateDigest; raises DecodeError (only) on any bad input."""
    try:
        data = msgpack.unpackb(body, raw=False, use_list=False, strict_map_key=False)
    except Exception as exc:
        raise DecodeError(DropReason.UNDECODABLE, f"not msgpack: {exc}") from None
    if type(data) is not tuple or len(data) <= _DIGEST_AT[-1] or data[0] != _VS_CODE:
        raise DecodeError(DropReason.UNDECODABLE, "not a VehicleState body")
    vid, ts, p, v, seq, health, state, slot, off = _digest_fields(data)
    try:
        ok = (
            type(vid) is int
            and 1 <= vid <= MAX_NODE_ID
            and type(seq) is int
            and type(slot) is int
            and type(state) is str
            and type(health) is tuple
            and type(p) is tuple
            and len(p) == 3
            and type(v) is tuple
            and len(v) == 3
            and type(off) is tuple
            and len(off) == 2
            and math.isfinite(ts + sum(p) + sum(v) + sum(off))  # numbers (TypeError if not)
            and (not health or all(type(h) is str for h in health))
        )
    except (TypeError, OverflowError):
        ok = False
    if not ok:
        raise DecodeError(DropReason.UNDECODABLE, "invalid VehicleState (digest fields)")
    return StateDigest(vid, float(ts), p, v, seq, health, state, slot, off)
