"""LinkStats' swarm-wide state loss, kept as running totals, against its definition."""

from __future__ import annotations

import random

import pytest

from swarmlink import LinkStats


def _by_definition(stats: LinkStats) -> float:
    """The weighted loss over all peers, summed from scratch."""
    expected = lost = 0
    for p in stats.peers.values():
        e, lo = p.expected_lost()
        expected += e
        lost += lo
    return 100.0 * lost / expected if expected else 0.0


@pytest.mark.parametrize("seed", range(5))
def test_running_loss_equals_the_sum_over_peers(seed: int) -> None:
    rng = random.Random(seed)
    stats = LinkStats()
    assert stats.loss_pct == 0.0
    seqs = {v: rng.randrange(-3, 50) for v in range(1, 30)}
    lossy = 0
    for _ in range(3000):
        v = rng.randrange(1, 30)
        r = rng.random()
        if r < 0.15:
            seqs[v] += rng.randrange(2, 6)  # a gap: lost states
        elif r < 0.2:
            seqs[v] = rng.randrange(0, 5)  # a restarted sender counts from the start again
        elif r < 0.3:
            seqs[v] -= rng.randrange(1, 4)  # a late (reordered) or repeated state
        else:
            seqs[v] += 1
        stats.note_state(v, seqs[v])
        assert stats.loss_pct == _by_definition(stats)
        lossy += 0.0 < stats.loss_pct < 100.0
    assert lossy > 1000  # the sequence did lose states
