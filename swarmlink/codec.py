"""Message body codec: a dataclass <-> one msgpack map. Framing and signing live in signing.py.

Why msgpack: a map keyed by field name is self-describing, so a reader skips keys it does not
know (an added optional field never breaks an older agent) and a missing optional key takes its
dataclass default (a newer reader accepts an older writer); the C packer does a 30-field state in
a few microseconds and a 100-vehicle SET_FORMATION in ~450 bytes. The fixed header is a `struct`
(signing.py) because the fields checked before the HMAC must be parsed without a decoder.

The body map holds "_": type code plus the fields that are not None. Decoding checks every wire
type before building the dataclass, and `decode` raises only `DecodeError`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import MISSING, fields
from enum import Enum
from types import MappingProxyType
from typing import Any

import msgpack

from duss.errors import LinkError
from swarmlink.schema import (
    Ack,
    AckStatus,
    Command,
    CommandKind,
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


class DecodeError(LinkError):
    """A datagram or body could not be accepted; `reason` is the drop counter it goes to."""

    def __init__(self, reason: DropReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


TYPE_KEY = "_"
TYPE_CODES: dict[type, int] = {VehicleState: 1, Command: 2, Ack: 3, GcsHeartbeat: 4}
_BY_CODE = {v: k for k, v in TYPE_CODES.items()}

Conv = Callable[[Any], Any]


class _Bad(Exception):
    pass


def _float(v: Any) -> float:
    t = type(v)
    if t is float:
        return v  # type: ignore[no-any-return]
    if t is int:
        return float(v)
    raise _Bad(f"expected a number, got {t.__name__}")


def _int(v: Any) -> int:
    if type(v) is int:
        return v  # type: ignore[no-any-return]
    raise _Bad(f"expected an integer, got {type(v).__name__}")


def _bool(v: Any) -> bool:
    if type(v) is bool:
        return v  # type: ignore[no-any-return]
    raise _Bad(f"expected a bool, got {type(v).__name__}")


def _str(v: Any) -> str:
    if type(v) is str:
        return v  # type: ignore[no-any-return]
    raise _Bad(f"expected a string, got {type(v).__name__}")


def _vec(n: int) -> Conv:
    def conv(v: Any) -> tuple[float, ...]:
        if type(v) is not tuple or len(v) != n:
            raise _Bad(f"expected {n} numbers")
        for c in v:
            if type(c) is not float:
                return tuple(_float(c) for c in v)  # ints on the wire: convert
        return v  # type: ignore[no-any-return]

    return conv


def _opt(conv: Conv) -> Conv:
    def opt(v: Any) -> Any:
        return None if v is None else conv(v)

    return opt


def _tuple_of(t: type) -> Conv:
    def tup(v: Any) -> tuple[Any, ...]:
        if type(v) is not tuple:
            raise _Bad("expected an array")
        for c in v:
            if type(c) is not t:
                raise _Bad(f"expected an array of {t.__name__}")
        return v  # type: ignore[no-any-return]

    return tup


def _slots(v: Any) -> Mapping[int, int]:
    if type(v) is not dict:
        raise _Bad("expected a map")
    return MappingProxyType({_int(k): _int(i) for k, i in v.items()})


def _param_value(v: Any) -> Any:
    if type(v) in (bool, int, float, str):
        return v
    raise _Bad(f"parameter value of type {type(v).__name__}")


def _params(v: Any) -> Mapping[str, Any]:
    if type(v) is not dict:
        raise _Bad("expected a map")
    return MappingProxyType({_str(k): _param_value(i) for k, i in v.items()})


def _enum(cls: type[Enum]) -> Conv:
    def conv(v: Any) -> Any:
        try:
            return cls(_str(v))
        except ValueError:
            raise _Bad(f"unknown {cls.__name__} {v!r}") from None

    return conv


# Per message type: fields whose wire value must be exactly one scalar type (checked inline,
# the hot path), and fields that need a converter. An int is accepted where a float is expected.
_F, _I, _B, _S = float, int, bool, str
_SIMPLE: dict[type, dict[str, type]] = {
    VehicleState: {
        "vehicle_id": _I, "timestamp": _F, "seq": _I, "mode": _S, "armed": _B, "in_air": _B,
        "battery": _F, "health_ok": _B, "agent_state": _S, "formation": _S, "slot": _I,
        "formation_version": _I, "spacing": _F, "params_version": _I, "mission_phase": _S,
        "last_cmd_id": _I, "failsafe": _S, "link_sent": _I, "link_received": _I,
        "link_loss_pct": _F, "nbr_age_p50": _F, "nbr_age_p99": _F, "loop_p50_ms": _F,
        "loop_p99_ms": _F, "missed_deadlines": _I,
    },
    Command: {"cmd_id": _I, "issued_at": _F},
    Ack: {"cmd_id": _I, "vehicle_id": _I, "reason": _S},
    GcsHeartbeat: {"gcs_id": _I, "seq": _I, "time": _F},
}
_SPECIAL: dict[type, dict[str, Conv]] = {
    VehicleState: {
        "position": _vec(3), "velocity": _vec(3), "health": _tuple_of(str),
        "offset": _vec(2), "target": _opt(_vec(2)), "neighbours": _tuple_of(int),
    },
    Command: {
        "kind": _enum(CommandKind), "targets": _tuple_of(int),
        "altitude": _opt(_float), "x": _opt(_float), "y": _opt(_float),
        "speed": _opt(_float), "shape": _opt(_str), "spacing": _opt(_float),
        "heading_deg": _opt(_float), "slots": _slots, "target": _opt(_vec(2)),
        "version": _opt(_int), "params": _params, "mission": _opt(_str), "confirm": _opt(_str),
    },
    Ack: {"status": _enum(AckStatus)},
    GcsHeartbeat: {},
}  # fmt: skip


def _defaults(cls: type) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(cls):
        if f.default is not MISSING:
            out[f.name] = f.default
        elif f.default_factory is not MISSING:
            out[f.name] = f.default_factory()
    return out


_NAMES = {cls: tuple(f.name for f in fields(cls)) for cls in _SIMPLE}
_DEFAULTS = {cls: _defaults(cls) for cls in _SIMPLE}
_REQUIRED = {cls: frozenset(_NAMES[cls]) - _DEFAULTS[cls].keys() for cls in _SIMPLE}
for _cls in _SIMPLE:  # the tables must cover each dataclass exactly
    assert _SIMPLE[_cls].keys() | _SPECIAL[_cls].keys() == set(_NAMES[_cls]), _cls
    assert not _SIMPLE[_cls].keys() & _SPECIAL[_cls].keys(), _cls


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, Enum):
        return obj.value
    raise TypeError(f"cannot encode {type(obj).__name__}")


_packer = msgpack.Packer(default=_pack_default, use_bin_type=True)


def to_map(msg: Message) -> dict[str, Any]:
    """The body map of `msg` (fields that are None are left out)."""
    cls = type(msg)
    try:
        out: dict[str, Any] = {TYPE_KEY: TYPE_CODES[cls]}
    except KeyError:
        raise TypeError(f"not a swarm-link message: {cls.__name__}") from None
    for name, v in msg.__dict__.items():  # dataclass fields, in order
        if v is not None:
            out[name] = v
    return out


def pack_map(body: Mapping[str, Any]) -> bytes:
    """msgpack bytes of a body map (also used by tests to write 'newer' bodies)."""
    return _packer.pack(body)


def encode(msg: Message) -> bytes:
    """The msgpack body of a message (unsigned; `Signer.seal` frames and signs it)."""
    return _packer.pack(to_map(msg))


def decode(body: bytes) -> Message:
    """Parse a body back into its dataclass; raises DecodeError (only) on any bad input."""
    try:
        data = msgpack.unpackb(body, raw=False, use_list=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise DecodeError(DropReason.UNDECODABLE, f"not msgpack: {exc}") from None
    if type(data) is not dict:
        raise DecodeError(DropReason.UNDECODABLE, "body is not a map")
    code = data.get(TYPE_KEY)
    cls = _BY_CODE.get(code) if type(code) is int else None
    if cls is None:
        raise DecodeError(DropReason.UNDECODABLE, f"unknown message type {code!r}")
    simple = _SIMPLE[cls]
    special = _SPECIAL[cls]
    kwargs: dict[str, Any] = {}
    name: Any = None
    try:
        for name, value in data.items():
            t = simple.get(name) if type(name) is str else None
            if t is not None:
                vt = type(value)
                if vt is not t:
                    if t is float and vt is int:
                        value = float(value)
                    else:
                        raise _Bad(f"expected {t.__name__}, got {vt.__name__}")
                kwargs[name] = value
                continue
            c = special.get(name) if type(name) is str else None
            if c is not None:  # unknown keys: fields added by a newer writer, ignored
                kwargs[name] = c(value)
    except _Bad as exc:
        raise DecodeError(DropReason.UNDECODABLE, f"{cls.__name__}.{name}: {exc}") from None
    missing = _REQUIRED[cls] - kwargs.keys()
    if missing:
        raise DecodeError(
            DropReason.UNDECODABLE, f"{cls.__name__} lacks {', '.join(sorted(missing))}"
        )
    # Build without the generated __init__ (the wire types are checked above; __post_init__
    # still runs every value check), which halves the cost of decoding a state.
    msg: Message = object.__new__(cls)
    d = msg.__dict__
    d.update(_DEFAULTS[cls])
    d.update(kwargs)
    try:
        msg.__post_init__()
    except (MessageError, TypeError, ValueError) as exc:
        raise DecodeError(DropReason.UNDECODABLE, f"invalid {cls.__name__}: {exc}") from None
    return msg
