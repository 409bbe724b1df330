"""Codec: schema evolution (appended optional fields), header versions, and fuzzing."""

from __future__ import annotations

import os
import struct

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmlink import (
    Ack,
    AckStatus,
    Command,
    CommandKind,
    DecodeError,
    DropReason,
    Signer,
    VehicleState,
    decode,
    dev_key,
    encode,
)
from swarmlink.codec import pack_list, to_list
from swarmlink.signing import HEADER_BYTES, MAGIC
from tests.link.test_schema import EVERY_MESSAGE, full_state


def test_newer_writer_extra_trailing_fields_are_ignored_by_this_reader() -> None:
    """A newer schema appends optional fields; today's reader must still accept the message."""
    for msg in EVERY_MESSAGE:
        newer = [*to_list(msg), 3.5, "new-field", {"nested": [1, 2]}]  # type: ignore[arg-type]
        assert decode(pack_list(newer)) == msg


def test_older_writer_missing_trailing_fields_take_defaults() -> None:
    """A reader with more fields than the writer fills the missing ones with defaults."""
    full = full_state()
    older = to_list(full)[: 1 + 4]  # an old writer that only knew id, time, position, velocity
    assert decode(pack_list(older)) == VehicleState(
        full.vehicle_id, full.timestamp, full.position, full.velocity
    )
    ack_older = to_list(Ack(3, 4, AckStatus.DONE, "why"))[:-1]  # before `reason` existed
    assert decode(pack_list(ack_older)) == Ack(3, 4, AckStatus.DONE)


def test_missing_required_field_is_a_decode_error() -> None:
    with pytest.raises(DecodeError, match="needs 4"):
        decode(pack_list(to_list(full_state())[:4]))


def test_wrong_wire_type_names_the_field() -> None:
    body = to_list(full_state())
    body[6] = b"OFFBOARD"  # mode as bytes
    with pytest.raises(DecodeError, match=r"VehicleState\.mode"):
        decode(pack_list(body))
    body = to_list(Command.takeoff(1, 10.0))
    body[1] = "teleport"
    with pytest.raises(DecodeError, match="unknown command kind"):
        decode(pack_list(body))


def test_signed_but_semantically_invalid_command_is_rejected() -> None:
    body = to_list(Command.kill(1, "KILL-DISARM-IN-AIR"))
    body[17] = "please"  # body[0] is the type code; confirm is the 17th field
    with pytest.raises(DecodeError, match="confirm"):
        decode(pack_list(body))


def test_unknown_message_type_and_non_array_bodies() -> None:
    for body in ([99, 1, 2], [], {"_": 1}, "text", [True]):
        with pytest.raises(DecodeError) as ei:
            decode(msgpack.packb(body))
        assert ei.value.reason is DropReason.UNDECODABLE


def test_unknown_header_version_is_rejected_cleanly() -> None:
    signer = Signer(dev_key("v"), 1)
    good = signer.seal(Command.simple(CommandKind.LAND, 1))
    for version in (0, 2, 255):
        bad = MAGIC + bytes([version]) + good[3:]
        with pytest.raises(DecodeError) as ei:
            signer.verify(bad)
        assert ei.value.reason is DropReason.BAD_VERSION
    # a future version with another header layout is refused by its version, not its size
    with pytest.raises(DecodeError) as ei:
        signer.verify(MAGIC + b"\x02")
    assert ei.value.reason is DropReason.BAD_VERSION


# --- fuzz: only DecodeError ever escapes ------------------------------------------------------

_FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_SIGNER = Signer(dev_key("fuzz"), 1)

_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=8)
)
_values = (
    _scalars
    | st.lists(_scalars, max_size=4).map(tuple)
    | st.dictionaries(st.text(max_size=5) | st.integers(0, 70000), _scalars, max_size=4)
)


@_FUZZ
@given(st.binary(max_size=1400))
def test_random_bytes_into_decoder(data: bytes) -> None:
    try:
        decode(data)
    except DecodeError:
        pass
    try:
        _SIGNER.open(data)
    except DecodeError:
        pass


@_FUZZ
@given(
    st.sampled_from(EVERY_MESSAGE),
    st.lists(st.tuples(st.integers(0, 40), _values), min_size=1, max_size=4),
)
def test_valid_messages_with_fields_replaced_by_garbage(
    msg: object, replacements: list[tuple[int, object]]
) -> None:
    """Right type code and length, arbitrary values in some fields (reaches __post_init__)."""
    body = to_list(msg)  # type: ignore[arg-type]
    for index, value in replacements:
        body[index % len(body)] = value
    try:
        out = decode(pack_list(body))
    except DecodeError:
        return
    assert decode(encode(out)) == out  # anything accepted is a valid, re-encodable message


@_FUZZ
@given(st.sampled_from(EVERY_MESSAGE), st.integers(0, 10_000), st.integers(0, 255))
def test_mutated_valid_bodies(msg: object, pos: int, byte: int) -> None:
    body = bytearray(encode(msg))  # type: ignore[arg-type]
    body[pos % len(body)] = byte
    try:
        out = decode(bytes(body))
    except DecodeError:
        return
    assert decode(encode(out)) == out


@_FUZZ
@given(st.sampled_from(EVERY_MESSAGE), st.integers(0, 1300), st.binary(min_size=1, max_size=8))
def test_mutated_signed_frames_never_verify(msg: object, pos: int, junk: bytes) -> None:
    frame = _SIGNER.seal(msg)  # type: ignore[arg-type]
    p = pos % len(frame)
    mutated = frame[:p] + junk + frame[p + len(junk) :]
    if mutated == frame:
        return
    with pytest.raises(DecodeError):
        _SIGNER.open(mutated)


def test_random_bytes_bulk() -> None:
    for n in [*range(64), HEADER_BYTES + 16, 500, 1199, 1200, 1201, 5000]:
        for _ in range(20):
            data = os.urandom(n)
            for candidate in (data, MAGIC + b"\x01" + data, MAGIC + b"\x01\x01" + data):
                try:
                    _SIGNER.open(candidate)
                except DecodeError:
                    pass


def test_header_layout_is_documented_size() -> None:
    assert HEADER_BYTES == struct.calcsize(">2sBBBHIIdH") == 25
