"""Replay protection: per-sender sequence numbers in a sliding window, boot ids, a time window.

A datagram is accepted only if its timestamp is within [now - MAX_AGE_S, now + MAX_FUTURE_S]
and its sequence number (per sender and boot) has not been accepted before. Like IPsec/DTLS,
the last WINDOW numbers below the highest are remembered: an unseen number among them (a
datagram the radio re-ordered) is accepted once, a seen one is REPLAYED, anything older than the
window is REORDERED (too late) and dropped. Why not strictly increasing only: with 200-600 ms
jitter most datagrams overtake one another, and refusing them would turn jitter into loss for
commands and acks; states are instead made "newest only" by the endpoint (an older VehicleState
than the newest accepted from that vehicle is dropped as REORDERED).

A restarted sender picks a new random boot id and starts again at seq 1. A new boot id is
accepted when its timestamp is newer than the newest one accepted from that sender, so a replay
of an older boot's datagram (older timestamp) is still refused.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarmlink.codec import DropReason

#: Datagrams older than this (sender clock vs receiver clock) are stale. Covers the radio's
#: 200-600 ms delay with margin for clock skew between GPS/NTP-synchronised hosts.
MAX_AGE_S = 5.0
#: Datagrams stamped further ahead than this are refused (a clock that runs too far ahead).
MAX_FUTURE_S = 2.0
#: How many sequence numbers below the highest are remembered (late datagrams still accepted).
WINDOW = 64
_WINDOW = WINDOW
_MASK = (1 << _WINDOW) - 1


@dataclass
class _Peer:
    boot: int
    last_seq: int
    seen: int  # bit i set: last_seq - i was accepted
    last_ts: float


class ReplayGuard:
    """Per-sender acceptance state; `check` returns None to accept or the DropReason."""

    def __init__(self, max_age_s: float = MAX_AGE_S, max_future_s: float = MAX_FUTURE_S) -> None:
        self.max_age_s = max_age_s
        self.max_future_s = max_future_s
        self._peers: dict[int, _Peer] = {}

    def check(self, sender: int, boot: int, seq: int, ts: float, now: float) -> DropReason | None:
        if not (now - self.max_age_s <= ts <= now + self.max_future_s):  # also rejects NaN
            return DropReason.STALE
        p = self._peers.get(sender)
        if p is None:
            self._peers[sender] = _Peer(boot, seq, 1, ts)
            return None
        if boot != p.boot:
            if ts <= p.last_ts:
                return DropReason.REPLAYED  # an older boot's datagram
            p.boot, p.last_seq, p.seen, p.last_ts = boot, seq, 1, ts
            return None
        if seq > p.last_seq:
            shift = seq - p.last_seq
            p.seen = ((p.seen << shift) | 1) & _MASK if shift < _WINDOW else 1
            p.last_seq = seq
            if ts > p.last_ts:
                p.last_ts = ts
            return None
        back = p.last_seq - seq
        if back >= _WINDOW:
            return DropReason.REORDERED  # too old to tell a replay from a late datagram
        bit = 1 << back
        if p.seen & bit:
            return DropReason.REPLAYED
        p.seen |= bit
        return None

    def forget(self, sender: int) -> None:
        self._peers.pop(sender, None)
