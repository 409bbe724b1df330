"""The swarm link's side of an agent: what it heard and whom it tells.

Neighbour states (agent/neighbours.py) and GCS heartbeats come in through `heard`, commands
prove the GCS alive through `command_heard`; the fan-out (agent/fanout.py) says which peers
get our state, and refused nodes are noted (agent/supervision.py). No I/O: the daemon's link
callback and tasks feed it, tests/agent/test_link_state.py feeds it by hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from agent import supervision as sv
from agent.fanout import FanoutPlanner
from agent.neighbours import NeighbourState, NeighbourTable
from agent.outbound import NO_POSITION
from agent.watchdog import GcsLossWatchdog
from swarmconfig import SwarmConfig
from swarmlink import GcsHeartbeat, StateDigest


@dataclass
class LinkState:
    """The swarm link's side of the agent: the neighbours heard, the GCS heartbeats' watchdog,
    which peers get our state (agent/fanout.py), refused nodes, the last command and state."""

    nbrs: NeighbourTable
    gcs_wd: GcsLossWatchdog
    roster: dict[int, tuple[str, int]]  # the other vehicles' link addresses
    fanout: FanoutPlanner
    refused: sv.RefusedNotes
    last_cmd_id: int = 0
    state_seq: int = 0

    def heard(self, msg: Any, sender: int, now: float) -> None:
        """A message the link let through (`now`: time.monotonic()): a peer's state feeds the
        neighbour table and the fan-out, a GCS heartbeat the GCS-loss watchdog."""
        if isinstance(msg, StateDigest):  # a peer's state, decoded lazily (swarmlink codec)
            if NO_POSITION in msg.health:  # the link takes states from the other vehicles only
                return
            x, y, z = msg.position
            vx, vy, _ = msg.velocity
            offset = msg.offset if msg.slot >= 0 else None
            self.fanout.heard(sender, x, y)
            self.nbrs.update(
                NeighbourState(sender, msg.timestamp, x, y, z, vx, vy, offset, msg.agent_state)
            )
        elif isinstance(msg, GcsHeartbeat):  # from a GCS id: the link drops every other one
            self.gcs_wd.heartbeat(now)

    def command_heard(self, cmd_id: int, now: float) -> None:
        """A command came (only a GCS id gets one through): it also proves the GCS alive."""
        self.gcs_wd.heartbeat(now)
        self.last_cmd_id = cmd_id

    @classmethod
    def build(cls, cfg: SwarmConfig, vid: int, params_comm_range: float, now: float) -> LinkState:
        roster = {v: addr for v, addr in cfg.roster().items() if v != vid}
        # Peers get our state at the full rate within their comm range, the others by time to
        # contact at the swarm's top closing speed (agent/fanout.py).
        fanout = FanoutPlanner(
            roster,
            params_comm_range,
            closing_speed=2.0 * max(cfg.cvpf_for(v).v_limit for v in cfg.vehicle_ids),
            state_period_s=1.0 / cfg.link.state_rate_hz,
        )
        a = cfg.agent
        return cls(
            NeighbourTable(vid, a.neighbour_timeout_s),
            GcsLossWatchdog(a.gcs_loss_hold_s, a.gcs_loss_land_s, now),
            roster,
            fanout,
            sv.RefusedNotes(cfg.gcs_ids),
        )
