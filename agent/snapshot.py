"""The autopilot telemetry snapshot, apart from the MAVSDK adapter that fills it
(agent/autopilot.py): the pure parts (supervision, outbound, the control tick) depend on this
data only, and their tests build snapshots by hand."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Snapshot:
    """The newest autopilot telemetry at one instant (geodetic, NED: converted by the caller).

    `position_t` / `velocity_t` are time.monotonic() of the newest sample, NaN if none yet.
    """

    connected: bool
    lat: float
    lon: float
    alt_amsl: float
    rel_alt: float
    position_t: float
    vel_ned: tuple[float, float, float]
    velocity_t: float
    flight_mode: str
    armed: bool
    in_air: bool
    landed_state: str
    battery: float  # remaining fraction 0..1, -1 unknown
    health_ok: bool
    armable: bool
    health_failing: tuple[str, ...]
    last_heard_t: float  # time.monotonic() of the newest message of any kind we track

    def unready(self) -> str:
        """Why the autopilot is not ready to arm, for a takeoff's refusal; empty when it is."""
        if not self.connected:
            return "autopilot not connected"
        if not self.health_ok:
            failing = ", ".join(self.health_failing)
            return f"health checks failing: {failing}" if failing else "health checks failing"
        return ""
