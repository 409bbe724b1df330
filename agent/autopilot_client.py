"""What the agent needs of an autopilot connection, whichever client carries it.

Two clients implement it: agent.autopilot.Autopilot (MAVSDK, the default and the field
deployment) and agent.mavlink_autopilot.MavlinkAutopilot (pymavlink on the event loop, for
agent hosts at scale). The agent, its executor and its host depend on the protocol only; the
clients share `ClientCommon`, what they do above the wire.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Protocol

from agent.snapshot import Snapshot
from duss.errors import AutopilotError


class AutopilotClient(Protocol):
    """Connect, read snapshots, command, stream setpoints, close (errors: AutopilotError)."""

    url: str
    on_change: Callable[[], None] | None
    on_status_text: Callable[[str, str], None] | None

    async def connect(self, timeout_s: float) -> None: ...
    async def configure_rates(self, position_hz: float) -> dict[str, str]: ...
    def snapshot(self) -> Snapshot: ...
    def heading_deg(self) -> float: ...
    async def set_takeoff_altitude(self, altitude_m: float) -> None: ...
    async def arm(self) -> None: ...
    async def select_arming_mode(self, timeout_s: float) -> str: ...
    async def wait_armable(self, timeout_s: float) -> float: ...
    async def takeoff(self) -> None: ...
    async def land(self) -> None: ...
    def land_now(self) -> asyncio.Future[None]: ...
    async def hold(self) -> None: ...
    async def return_to_launch(self) -> None: ...
    async def kill(self) -> None: ...
    async def start_offboard(self) -> None: ...
    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float) -> None: ...
    def hold_now(self) -> None: ...
    def close(self) -> None: ...


#: How long one action may take before the agent gives up on it (MAVSDK itself times out at
#: ~2 s).
ACTION_TIMEOUT_S = 5.0
#: How long an acknowledged mode is reported before the heartbeat must confirm it (PX4: 1 Hz).
ACKED_MODE_S = 1.5
#: Modes the agent arms in: Hold (its mode on the ground) and Takeoff (PX4 accepts a takeoff
#: while disarmed and stays in it). Any other mode is left for Hold first: after a landing PX4
#: goes back to the mode it flew before the landing (e.g. OFFBOARD), and it refuses to arm in
#: OFFBOARD without setpoints, in Land/Return (they prevent arming) and in the stick modes
#: without RC (docs/sitl.md, land detector and arming).
ARMING_MODES = frozenset({"HOLD", "TAKEOFF"})
#: How often a wait (a mode confirmed, armable) looks at the newest telemetry.
MODE_POLL_S = 0.05


class ClientCommon:
    """What both clients do above the wire: the flight mode they report, waits on the newest
    telemetry and the choice of a mode to arm in. A client keeps `_flight_mode` (from the
    heartbeat) and answers `_request_hold`, `_armable` and `_failing`."""

    _flight_mode: str
    _connected: bool
    _position_t: float
    _velocity: tuple[float, float, float]
    _armed: bool
    _in_air: bool
    _landed_state: str
    _battery: float
    _last_heard: float
    on_change: Callable[[], None] | None
    on_status_text: Callable[[str, str], None] | None

    def _init_common(self) -> None:
        """The values before the autopilot said anything."""
        self._connected = False
        self._position_t = math.nan  # time.monotonic() of the newest position
        self._velocity = (0.0, 0.0, 0.0)
        self._flight_mode = "UNKNOWN"
        self._armed = False
        self._in_air = False
        self._landed_state = "UNKNOWN"
        self._battery = -1.0
        self._last_heard = math.nan
        self.on_change = None  # mode/armed/landed/connection changes, called on the event loop
        # The autopilot's STATUSTEXT ("Arming denied: ...", "Preflight Fail: ..."), called on the
        # event loop with (severity name, text): a few a flight, the autopilot's own reasons.
        self.on_status_text = None
        # A mode the autopilot acknowledged switching to (COMMAND_ACK ACCEPTED), reported until
        # its 1 Hz heartbeat shows the same mode or ACKED_MODE_S passes: PX4 acks a mode
        # command only after the commander made the transition, so the ack is the autopilot's
        # own word, up to a second before the next heartbeat says it again.
        self._acked_mode: str | None = None
        self._acked_t = math.nan

    def _request_hold(self) -> asyncio.Future[None]:
        raise NotImplementedError

    def _armable(self) -> bool:
        raise NotImplementedError

    def _failing(self) -> tuple[str, ...]:
        raise NotImplementedError

    def _changed(self) -> None:
        raise NotImplementedError

    def _heard_mode(self, mode: str) -> bool:
        """A heartbeat's mode; True if it changed."""
        if mode == self._acked_mode:
            self._acked_mode = None
        if mode == self._flight_mode:
            return False
        self._flight_mode = mode
        return True

    def _accepted(self, mode: str | None) -> None:
        """A command that puts the autopilot in `mode` was accepted."""
        if mode is not None and mode != self._flight_mode:
            self._acked_mode, self._acked_t = mode, time.monotonic()
            self._changed()

    def _snapshot(
        self,
        lat: float,
        lon: float,
        alt_amsl: float,
        rel_alt: float,
        velocity_t: float,
        failing: tuple[str, ...],
        armable: bool,
    ) -> Snapshot:
        """A snapshot of the newest values, the position and health as the client read them."""
        return Snapshot(
            connected=self._connected,
            lat=lat,
            lon=lon,
            alt_amsl=alt_amsl,
            rel_alt=rel_alt,
            position_t=self._position_t,
            vel_ned=self._velocity,
            velocity_t=velocity_t,
            flight_mode=self._reported_mode(),
            armed=self._armed,
            in_air=self._in_air,
            landed_state=self._landed_state,
            battery=self._battery,
            health_ok=not failing,
            armable=armable,
            health_failing=failing,
            last_heard_t=self._last_heard,
        )

    def _reported_mode(self) -> str:
        acked = self._acked_mode
        if acked is not None and time.monotonic() - self._acked_t < ACKED_MODE_S:
            return acked
        return self._flight_mode

    async def select_arming_mode(self, timeout_s: float) -> str:
        """Leave a mode the autopilot will not arm in for Hold, and wait until its heartbeat
        shows Hold (the command's ack alone is not enough: PX4 acks a mode change from its
        MAVLink receiver before the commander has decided). Returns the mode left, "" if the
        current one was fine; AutopilotError names the mode it is stuck in."""
        mode = self._flight_mode
        if mode in ARMING_MODES:
            return ""
        try:
            await self._request_hold()
        except AutopilotError as exc:
            raise AutopilotError(f"autopilot in {mode}, which cannot arm: {exc}") from None
        if not await self._until(lambda: self._flight_mode == "HOLD", timeout_s):
            raise AutopilotError(
                f"autopilot in {self._flight_mode}, which cannot arm: "
                f"Hold not confirmed within {timeout_s:g} s"
            )
        return mode

    async def wait_armable(self, timeout_s: float) -> float:
        """Until the autopilot reports itself armable; returns the seconds waited. PX4 passes
        its arming checks ~1.7 s after its position estimate is valid, so "healthy" comes
        before "armable"; AutopilotError after timeout_s names what still fails."""
        t0 = time.monotonic()
        if not await self._until(self._armable, timeout_s):
            failing = ", ".join(self._failing()) or "none of the health checks"
            raise AutopilotError(f"not armable within {timeout_s:g} s (failing: {failing})")
        return time.monotonic() - t0

    async def _until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        """Look at the newest telemetry every MODE_POLL_S until `cond()` holds (True) or
        timeout_s passes (False)."""
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                return False
            await asyncio.sleep(MODE_POLL_S)
        return True
