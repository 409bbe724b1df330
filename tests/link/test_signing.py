"""Signing and replay protection: every bad datagram gets the right drop reason."""

from __future__ import annotations

import hmac
import os

import pytest

from swarmlink import Command, CommandKind, DecodeError, DropReason, ReplayGuard, Signer, dev_key
from swarmlink.keys import SwarmKey
from swarmlink.replay import MAX_AGE_S, MAX_FUTURE_S, WINDOW
from swarmlink.signing import TAG_BYTES, _Hmac, unsigned_frame

LAND = Command.simple(CommandKind.LAND, 1)


def reason_of(signer: Signer, data: bytes) -> DropReason:
    with pytest.raises(DecodeError) as ei:
        signer.open(data)
    return ei.value.reason


@pytest.mark.parametrize("n", [1, 16, 32, 63, 64, 65, 200])
def test_precomputed_hmac_equals_stdlib(n: int) -> None:
    key, msg = os.urandom(n), os.urandom(300)
    assert _Hmac(key).tag(msg) == hmac.digest(key, msg, "sha256")[:TAG_BYTES]


def test_tag_covers_header_and_body() -> None:
    s = Signer(dev_key("a"), 3)
    frame = s.seal(LAND)
    for pos in range(len(frame)):  # every single-bit flip anywhere is refused
        flipped = bytearray(frame)
        flipped[pos] ^= 0x01
        reason_of(s, bytes(flipped))
    flipped = bytearray(frame)
    flipped[3] ^= 0x01  # the signed flag
    assert reason_of(s, bytes(flipped)) is DropReason.UNSIGNED
    # flipping a bit of sender/seq/time specifically is a forgery, not anything else
    for pos in (5, 9, 13, 17):
        flipped = bytearray(frame)
        flipped[pos] ^= 0x80
        assert reason_of(s, bytes(flipped)) is DropReason.FORGED


def test_wrong_key_is_forged() -> None:
    frame = Signer(dev_key("attacker"), 3).seal(LAND)
    assert reason_of(Signer(dev_key("swarm"), 1), frame) is DropReason.FORGED


def test_size_and_format_reasons() -> None:
    s = Signer(dev_key("a"), 3)
    frame = s.seal(LAND)
    assert reason_of(s, frame[:-1]) is DropReason.TRUNCATED
    assert reason_of(s, frame[:10]) is DropReason.TRUNCATED
    assert reason_of(s, b"") is DropReason.TRUNCATED
    assert reason_of(s, frame + b"x") is DropReason.UNDECODABLE
    assert reason_of(s, frame + bytes(1300)) is DropReason.OVERSIZED
    assert reason_of(s, b"XX" + frame[2:]) is DropReason.UNDECODABLE
    assert reason_of(s, unsigned_frame(3, 1, 0.0, b"\x91\x01")) is DropReason.UNSIGNED


def test_key_rotation_two_keys_accepted_during_rollover() -> None:
    old, new = os.urandom(32), os.urandom(32)
    old_node = Signer(SwarmKey((old,), "old"), 1)
    new_node = Signer(SwarmKey((new, old), "rollover"), 2)  # signs with new, accepts both
    assert new_node.open(old_node.seal(LAND)).sender_id == 1
    assert reason_of(old_node, new_node.seal(LAND)) is DropReason.FORGED  # old can't read new
    done = Signer(SwarmKey((new,), "after"), 3)
    assert done.open(new_node.seal(LAND)).sender_id == 2
    assert reason_of(done, old_node.seal(LAND)) is DropReason.FORGED


def test_sequence_numbers_increase_and_boot_ids_differ() -> None:
    a, b = Signer(dev_key("a"), 1), Signer(dev_key("a"), 1)
    seqs = [a.open(a.seal(LAND)).seq for _ in range(3)]
    assert seqs == [1, 2, 3]
    assert a.boot_id != b.boot_id


# --- ReplayGuard ------------------------------------------------------------------------------

NOW = 1_765_000_000.0


def test_replay_guard_duplicates_and_reordering() -> None:
    g = ReplayGuard()
    assert g.check(1, 7, 10, NOW, NOW) is None
    assert g.check(1, 7, 10, NOW, NOW) is DropReason.REPLAYED
    assert g.check(1, 7, 12, NOW, NOW) is None
    assert g.check(1, 7, 11, NOW, NOW) is None  # late but never seen: accepted once
    assert g.check(1, 7, 11, NOW, NOW) is DropReason.REPLAYED
    assert g.check(1, 7, 12, NOW, NOW) is DropReason.REPLAYED
    assert g.check(1, 7, 12 + WINDOW, NOW, NOW) is None
    assert g.check(1, 7, 12, NOW, NOW) is DropReason.REORDERED  # beyond the window: too late
    assert g.check(1, 7, 13, NOW, NOW) is None  # inside the window, unseen
    assert g.check(2, 9, 10, NOW, NOW) is None  # senders are independent


def test_replay_guard_time_window() -> None:
    g = ReplayGuard()
    assert g.check(1, 7, 1, NOW - MAX_AGE_S - 0.01, NOW) is DropReason.STALE
    assert g.check(1, 7, 2, NOW + MAX_FUTURE_S + 0.01, NOW) is DropReason.STALE
    assert g.check(1, 7, 3, float("nan"), NOW) is DropReason.STALE
    assert g.check(1, 7, 4, NOW - MAX_AGE_S + 0.5, NOW) is None


def test_restarted_sender_is_accepted_but_old_boot_replays_are_not() -> None:
    g = ReplayGuard()
    for seq in range(1, 100):
        assert g.check(1, 1111, seq, NOW + seq * 0.01, NOW + 1) is None
    # the sender restarts: new boot id, seq from 1 again, later timestamps
    assert g.check(1, 2222, 1, NOW + 1.5, NOW + 1.5) is None
    assert g.check(1, 2222, 2, NOW + 1.6, NOW + 1.6) is None
    # an attacker replays a datagram recorded from the first boot (still inside the window)
    assert g.check(1, 1111, 50, NOW + 0.5, NOW + 1.7) is DropReason.REPLAYED
    assert g.check(1, 2222, 3, NOW + 1.8, NOW + 1.8) is None  # the live boot is unaffected
