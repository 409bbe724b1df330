"""Link counters an endpoint keeps and agents/GCS report: sent, received, drops by reason.

Loss per peer is measured from VehicleState.seq gaps (states are broadcast at a fixed rate, so a
gap is a lost or refused state), not from header sequence numbers, which count datagrams to all
destinations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarmlink.codec import DropReason


@dataclass
class PeerStats:
    received: int = 0
    states: int = 0
    first_state_seq: int | None = None
    last_state_seq: int = 0
    last_rx_time: float = 0.0
    unauthorized: int = 0  # datagrams of a type this node may not send us (dropped)

    @property
    def loss_pct(self) -> float:
        """Percentage of this peer's states (by their seq) that never arrived."""
        expected, lost = self.expected_lost()
        return 100.0 * lost / expected if expected > 0 else 0.0

    def expected_lost(self) -> tuple[int, int]:
        """(states expected from the seqs seen, states of them that never arrived)."""
        if self.first_state_seq is None:
            return 0, 0
        expected = self.last_state_seq - self.first_state_seq + 1
        return expected, max(0, expected - self.states)


@dataclass
class LinkStats:
    """Mutable counters owned by one LinkEndpoint (read them, do not write them)."""

    sent: int = 0  # datagrams handed to the socket (after impairment drops)
    in_process: int = 0  # of them, handed to an endpoint of our InProcessExchange instead
    send_errors: int = 0
    impaired_drops: int = 0  # datagrams the test impairment shim dropped on purpose
    received: int = 0  # datagrams accepted and delivered
    drops: dict[DropReason, int] = field(default_factory=lambda: dict.fromkeys(DropReason, 0))
    handler_errors: int = 0  # on_message callbacks that raised (logged, never propagated)
    peers: dict[int, PeerStats] = field(default_factory=dict)
    _expected: int = field(default=0, repr=False)  # sum of the peers' expected states
    _lost: int = field(default=0, repr=False)  # sum of their states never arrived

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    def drop(self, reason: DropReason) -> None:
        self.drops[reason] += 1

    def peer(self, sender: int) -> PeerStats:
        p = self.peers.get(sender)
        if p is None:
            p = self.peers[sender] = PeerStats()
        return p

    def note_state(self, sender: int, state_seq: int) -> None:
        p = self.peer(sender)
        if state_seq == p.last_state_seq + 1 and p.first_state_seq is not None:
            # The next state in order (nearly every one): one more expected and received, as
            # many lost as before.
            p.states += 1
            p.last_state_seq = state_seq
            self._expected += 1
            return
        before = p.expected_lost()
        p.states += 1
        if p.first_state_seq is None or state_seq < p.first_state_seq:
            p.first_state_seq = state_seq
        if state_seq > p.last_state_seq:
            p.last_state_seq = state_seq
        after = p.expected_lost()
        self._expected += after[0] - before[0]
        self._lost += after[1] - before[1]

    @property
    def loss_pct(self) -> float:
        """State loss over all peers, weighted by the states each one sent.

        Kept as running totals by `note_state` (a state report reads it 10 times a second and
        an agent of a 100-vehicle swarm has 99 peers to sum over otherwise)."""
        expected, lost = self._expected, self._lost
        return 100.0 * lost / expected if expected else 0.0

    def as_dict(self) -> dict[str, object]:
        """A JSON-friendly snapshot (metrics.json, logs)."""
        return {
            "sent": self.sent,
            "received": self.received,
            "send_errors": self.send_errors,
            "impaired_drops": self.impaired_drops,
            "handler_errors": self.handler_errors,
            "loss_pct": round(self.loss_pct, 3),
            "drops": {r.value: n for r, n in self.drops.items()},
        }
