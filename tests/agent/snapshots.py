"""Autopilot snapshots for the pure agent tests: a healthy vehicle flying at one instant."""

from __future__ import annotations

import dataclasses

from agent.snapshot import Snapshot


def flying(t: float, **kw: object) -> Snapshot:
    """A healthy, armed, airborne snapshot whose samples are all from monotonic time `t`;
    keywords change single fields."""
    base = Snapshot(
        connected=True,
        lat=47.0,
        lon=8.0,
        alt_amsl=500.0,
        rel_alt=10.0,
        position_t=t,
        vel_ned=(0.0, 0.0, 0.0),
        velocity_t=t,
        flight_mode="HOLD",
        armed=True,
        in_air=True,
        landed_state="IN_AIR",
        battery=0.9,
        health_ok=True,
        armable=True,
        health_failing=(),
        last_heard_t=t,
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]
