"""The link's side of an agent, fed by hand (agent/link_state.py: no sockets, no clock).

A peer's state feeds the neighbour table and the fan-out unless it says it has no position;
GCS heartbeats and commands reset the GCS-loss watchdog; the roster is the other vehicles.
"""

from __future__ import annotations

from agent.link_state import LinkState
from agent.outbound import NO_POSITION
from swarmconfig import sitl_swarm
from swarmlink import GcsHeartbeat, StateDigest

CFG = sitl_swarm(3)
NOW = 50.0


def digest(
    vid: int, x: float, y: float, *, slot: int = 1, health: tuple[str, ...] = ()
) -> StateDigest:
    return StateDigest(
        vehicle_id=vid,
        timestamp=1000.0,
        position=(x, y, 10.0),
        velocity=(0.5, -0.5, 0.0),
        seq=1,
        health=health,
        agent_state="formation",
        slot=slot,
        offset=(8.0, 0.0),
    )


def test_the_roster_is_the_other_vehicles() -> None:
    ls = LinkState.build(CFG, 1, CFG.cvpf_for(1).comm_range, NOW)
    assert sorted(ls.roster) == [2, 3]
    assert ls.roster[2] == CFG.vehicle(2).link_addr


def test_a_peer_state_feeds_the_neighbours_and_the_fanout() -> None:
    ls = LinkState.build(CFG, 1, CFG.cvpf_for(1).comm_range, NOW)
    ls.heard(digest(2, 3.0, 4.0), 2, NOW)
    n = ls.nbrs.latest(2)
    assert n is not None and (n.x, n.y, n.z, n.vx, n.vy) == (3.0, 4.0, 10.0, 0.5, -0.5)
    assert n.t == 1000.0 and n.offset == (8.0, 0.0) and n.state == "formation"
    ls.heard(digest(3, 1.0, 1.0, slot=-1), 3, NOW)  # no slot: no offset
    n3 = ls.nbrs.latest(3)
    assert n3 is not None and n3.offset is None
    # Both positions are known and near: both get every tick's state.
    addrs = {CFG.vehicle(v).link_addr for v in (2, 3)}
    assert set(ls.fanout.due(NOW, (0.0, 0.0))) == addrs
    assert set(ls.fanout.due(NOW + 0.1, (0.0, 0.0))) == addrs


def test_a_state_without_a_position_is_skipped() -> None:
    ls = LinkState.build(CFG, 1, CFG.cvpf_for(1).comm_range, NOW)
    ls.heard(digest(2, 3.0, 4.0), 2, NOW)
    ls.heard(digest(3, 1.0, 1.0, health=("gps", NO_POSITION)), 3, NOW)
    assert ls.nbrs.latest(3) is None
    # Vehicle 3's place is unknown: it is sent to at the slow rate, vehicle 2 every tick.
    assert len(ls.fanout.due(NOW, (0.0, 0.0))) == 2
    assert ls.fanout.due(NOW + 0.1, (0.0, 0.0)) == [CFG.vehicle(2).link_addr]


def test_gcs_heartbeats_and_commands_prove_the_gcs_alive() -> None:
    ls = LinkState.build(CFG, 1, CFG.cvpf_for(1).comm_range, NOW)
    assert ls.gcs_wd.silent_for(NOW + 2.0) == 2.0
    ls.heard(GcsHeartbeat(CFG.gcs_id, 1, 0.0), CFG.gcs_id, NOW + 2.0)
    assert ls.gcs_wd.heartbeats == 1 and ls.gcs_wd.silent_for(NOW + 2.5) == 0.5
    ls.command_heard(42, NOW + 4.0)
    assert ls.last_cmd_id == 42 and ls.gcs_wd.silent_for(NOW + 4.0) == 0.0
    ls.heard(digest(2, 0.0, 0.0), 2, NOW + 9.0)  # a peer's state is no GCS heartbeat
    assert ls.gcs_wd.heartbeats == 2 and ls.gcs_wd.silent_for(NOW + 9.0) == 5.0
