"""Thin MAVSDK 4.x adapter: connect, keep a telemetry snapshot, send setpoints and actions.

Why it looks like this:
- MAVSDK calls back on its own thread. Telemetry callbacks only store the newest value (one
  attribute write under the GIL, no event-loop wake-up per message), and the control loop reads
  a snapshot at its own rate. That keeps an agent cheap enough to run 100 per machine.
- Each callback makes MAVSDK's thread win the GIL from the event loop: in a 25-vehicle agent
  host a position sample with its two callbacks cost ~0.2 ms of CPU, MAVSDK's parsing of the
  message included (docs/scale.md). So one GLOBAL_POSITION_INT is one callback: the
  position's, which also stamps the sample; its velocity, already stored by MAVSDK before the
  callback is queued, is read on the event loop's thread once per new position sample.
- PX4 streams ATTITUDE at 100 Hz and GLOBAL_POSITION_INT at 50 Hz on the onboard link by default
  (docs/px4-contract.md section 2); `configure_rates` lowers what we use and turns down what we
  do not, so neither the autopilot link nor MAVSDK's parser does work nobody reads.
- Actions use MAVSDK's callback (`*_async`) variants resolved into asyncio futures, so no thread
  blocks for the 2 s a command can take to time out. Errors become `AutopilotError`.
- `set_velocity_ned` is a plain non-blocking C call (MAVSDK re-sends the last setpoint at 20 Hz),
  and `hold_now` is a blocking call meant for the loop-stall watchdog's own thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration
from mavsdk.exceptions import MavsdkError
from mavsdk.mavsdk import Mavsdk
from mavsdk.plugins.action import Action, ActionError, ActionResult
from mavsdk.plugins.offboard import Offboard, OffboardResult, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry, TelemetryResult

from agent.autopilot_client import ACTION_TIMEOUT_S, ClientCommon
from agent.mavsdk_callbacks import keep_thread_state
from agent.mavsdk_hub import HUB_RESCAN_S, MavsdkHub
from agent.snapshot import Snapshot
from duss.errors import AutopilotError

#: Stream rates we ask for (Hz). -1 disables a stream; MAVSDK sends SET_MESSAGE_INTERVAL.
#: Position/velocity (GLOBAL_POSITION_INT) is set from the control rate in `configure_rates`.
STREAM_RATES: dict[str, float] = {
    "landed_state": 2.0,  # EXTENDED_SYS_STATE (MAVSDK's Action plugin sets 1 Hz on enable)
    "battery": 0.5,
    "home": 0.5,
    "attitude_euler": 1.0,  # ATTITUDE: PX4 default 100 Hz on the onboard link
    "attitude_quaternion": 1.0,
    "position_velocity_ned": 1.0,  # LOCAL_POSITION_NED: 30 Hz default
    "imu": 1.0,  # HIGHRES_IMU: 50 Hz default
    "odometry": 1.0,
    "raw_gps": 1.0,  # GPS_RAW_INT: "unlimited" default
    "altitude": 1.0,
    "fixedwing_metrics": 1.0,  # VFR_HUD
}

#: The MAVSDK Health checks a snapshot reports as failing (is_armable is reported apart).
HEALTH_FIELDS = (
    "is_gyrometer_calibration_ok",
    "is_accelerometer_calibration_ok",
    "is_magnetometer_calibration_ok",
    "is_local_position_ok",
    "is_global_position_ok",
    "is_home_position_ok",
)

#: (names of the failing health checks, all of them ok, armable)
HealthSummary = tuple[tuple[str, ...], bool, bool]


def health_summary(h: Any) -> HealthSummary:
    """What a snapshot reports of one MAVSDK Health: the failing checks by short name
    ("is_local_position_ok" -> "local_position"), whether none fails, and is_armable."""
    failing = tuple(
        f.removeprefix("is_").removesuffix("_ok") for f in HEALTH_FIELDS if not getattr(h, f)
    )
    return failing, not failing, bool(h.is_armable)


class Autopilot(ClientCommon):
    """One autopilot (`udpin://...` or `serial://...:baud`), on a MAVSDK instance of its own,
    or on a shared MavsdkHub as system `sysid` (an agent host's vehicles)."""

    def __init__(self, url: str, *, hub: MavsdkHub | None = None, sysid: int | None = None) -> None:
        if hub is not None and sysid is None:
            raise ValueError("a shared MAVSDK hub needs the autopilot's system id")
        self.url = url
        self._hub = hub
        self._sysid = sysid
        self._conn: Any = None
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._telemetry: Telemetry | None = None
        self._action: Action | None = None
        self._offboard: Offboard | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        # Latest values, written by MAVSDK's callback thread.
        self._init_common()
        self._position: Any = None
        self._velocity_t = math.nan
        # (failing checks, health ok, armable) of the newest health report, summed up once
        # per report (~1 Hz) rather than in every snapshot (40 a second).
        self._health: HealthSummary = (("no_health_report",), False, False)

    # -- connection ------------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        """Open the link and wait (bounded) for an autopilot; AutopilotError if none answers."""
        self._loop = asyncio.get_running_loop()
        if self._hub is not None:
            system = await self._connect_shared(self._hub, timeout_s)
        else:
            system = await self._connect_own(timeout_s)
        self._system = system
        self._telemetry = Telemetry(system)
        self._action = Action(system)
        self._offboard = Offboard(system)
        self._connected = True
        self._last_heard = time.monotonic()
        self._subscribe()

    async def _connect_own(self, timeout_s: float) -> Any:
        assert self._loop is not None
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(cfg)
        try:
            self._mavsdk.add_any_connection_with_handle(self.url)
        except (MavsdkError, ConnectionError, OSError) as exc:
            raise AutopilotError(f"autopilot {self.url}: cannot open: {exc}") from None
        fut: asyncio.Future[Any] = self._loop.create_future()
        loop = self._loop

        def found(system: Any) -> None:
            loop.call_soon_threadsafe(_resolve, fut, system)

        handle = self._mavsdk.first_autopilot_async(timeout_s, found)
        try:
            system = await asyncio.wait_for(fut, timeout_s + 2.0)
        except asyncio.TimeoutError:
            system = None
        finally:
            self._mavsdk.cancel_first_autopilot(handle)
        if system is None:
            raise AutopilotError(
                f"autopilot {self.url}: no autopilot answered within {timeout_s:g} s"
            )
        return system

    async def _connect_shared(self, hub: MavsdkHub, timeout_s: float) -> Any:
        loop = self._loop
        assert loop is not None and self._sysid is not None
        try:
            self._conn = hub.add_connection(self.url)
        except (MavsdkError, ConnectionError, OSError) as exc:
            raise AutopilotError(f"autopilot {self.url}: cannot open: {exc}") from None
        fut: asyncio.Future[Any] = loop.create_future()

        def found(system: Any) -> None:
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(_resolve, fut, system)

        hub.wait_system(self._sysid, found)
        end = loop.time() + timeout_s
        try:
            while True:  # MAVSDK tells of new systems, not of their components: look again
                try:
                    return await asyncio.wait_for(asyncio.shield(fut), HUB_RESCAN_S)
                except asyncio.TimeoutError:
                    if loop.time() >= end:
                        break
                    await asyncio.to_thread(hub.rescan)
        finally:
            hub.cancel(self._sysid)
        raise AutopilotError(
            f"autopilot {self.url}: no autopilot with system id "
            f"{self._sysid} answered within {timeout_s:g} s"
        )

    def _subscribe(self) -> None:
        tel = self._telemetry
        assert tel is not None and self._system is not None

        def heard() -> None:
            self._last_heard = time.monotonic()

        def on_position(p: Any, _ud: Any) -> None:
            self._position = p
            self._position_t = time.monotonic()
            self._last_heard = self._position_t

        def on_mode(m: FlightMode, _ud: Any) -> None:
            heard()
            if self._heard_mode(m.name):
                self._changed()

        def on_armed(a: bool, _ud: Any) -> None:
            heard()
            if bool(a) != self._armed:
                self._armed = bool(a)
                self._changed()

        def on_landed(s: LandedState, _ud: Any) -> None:
            in_air = s in (LandedState.IN_AIR, LandedState.TAKING_OFF, LandedState.LANDING)
            changed = s.name != self._landed_state
            self._landed_state = s.name
            if s != LandedState.UNKNOWN:
                self._in_air = in_air
            if changed:
                self._changed()

        def on_battery(b: Any, _ud: Any) -> None:
            pct = b.remaining_percent
            self._battery = -1.0 if not math.isfinite(pct) or pct < 0 else min(1.0, pct / 100.0)

        def on_health(h: Any, _ud: Any) -> None:
            self._health = health_summary(h)

        def on_connected(c: bool, _ud: Any) -> None:
            if bool(c) != self._connected:
                self._connected = bool(c)
                self._changed()

        def on_status_text(st: Any, _ud: Any) -> None:
            self._post(self.on_status_text, st.type.name, st.text)

        kept = keep_thread_state  # MAVSDK's threads call these ~25 times a second
        tel.subscribe_position(kept(on_position))
        tel.subscribe_flight_mode(kept(on_mode))
        tel.subscribe_armed(kept(on_armed))
        tel.subscribe_landed_state(kept(on_landed))
        tel.subscribe_battery(kept(on_battery))
        tel.subscribe_health(kept(on_health))
        tel.subscribe_status_text(kept(on_status_text))
        self._system.subscribe_is_connected(kept(on_connected))

    def _changed(self) -> None:
        self._post(self.on_change)

    def _post(self, cb: Callable[..., None] | None, *args: Any) -> None:
        """Call `cb(*args)` on the event loop (from MAVSDK's thread)."""
        loop = self._loop
        if cb is not None and loop is not None:
            try:
                loop.call_soon_threadsafe(cb, *args)
            except RuntimeError:  # loop closed during shutdown
                pass

    async def configure_rates(self, position_hz: float) -> dict[str, str]:
        """Ask for the stream rates we need; returns {stream: result name} (failures are not
        fatal: a simulator or an older PX4 may refuse some)."""
        tel = self._telemetry
        assert tel is not None and self._loop is not None
        rates = {"position": position_hz, "velocity_ned": position_hz, **STREAM_RATES}
        futs: dict[str, asyncio.Future[Any]] = {}
        for name, hz in rates.items():
            fut: asyncio.Future[Any] = self._loop.create_future()
            futs[name] = fut
            getattr(tel, f"set_rate_{name}_async")(hz, self._resolver(fut))
        results: dict[str, str] = {}
        for name, fut in futs.items():
            try:
                res = await asyncio.wait_for(fut, ACTION_TIMEOUT_S)
                results[name] = TelemetryResult(res).name
            except asyncio.TimeoutError:
                results[name] = "TIMEOUT"
        return results

    def _resolver(self, fut: asyncio.Future[Any]) -> Callable[[Any, Any], None]:
        loop = self._loop
        assert loop is not None

        def done(result: Any, _ud: Any = None) -> None:
            try:
                loop.call_soon_threadsafe(_resolve, fut, result)
            except RuntimeError:
                pass

        return keep_thread_state(done)

    # -- reading ---------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        p = self._position
        if p is not None and self._velocity_t != self._position_t:
            self._read_velocity()
        failing, _, armable = self._health
        if p is None:
            return self._snapshot(
                math.nan, math.nan, math.nan, math.nan, self._velocity_t, failing, armable
            )
        return self._snapshot(
            p.latitude_deg,
            p.longitude_deg,
            p.absolute_altitude_m,
            p.relative_altitude_m,
            self._velocity_t,
            failing,
            armable,
        )

    def _read_velocity(self) -> None:
        """The velocity of the newest position sample (GLOBAL_POSITION_INT carries both)."""
        t = self._position_t
        tel = self._telemetry
        if tel is None:
            return
        try:
            v = tel.velocity_ned()
        except MavsdkError:
            return  # kept: the previous sample's velocity, with its own time
        self._velocity = (v.north_m_s, v.east_m_s, v.down_m_s)
        self._velocity_t = t

    def heading_deg(self) -> float:
        """Latest heading (deg from north, NaN if unknown): a cached poll, not a stream."""
        if self._telemetry is None:
            return math.nan
        try:
            return float(self._telemetry.heading().heading_deg)
        except MavsdkError:
            return math.nan

    # -- commanding ------------------------------------------------------------------------
    def begin(
        self,
        what: str,
        start: Callable[[Callable[..., None]], None],
        ok: Any = ActionResult.SUCCESS,
        mode: str | None = None,
    ) -> asyncio.Future[None]:
        """Issue an action now (the MAVLink command leaves before this returns); the future
        resolves when the autopilot answers and fails with AutopilotError on refusal.

        `mode` is the flight mode an accepted command puts the autopilot in (see _acked_mode).
        """
        loop = self._loop
        assert loop is not None
        raw: asyncio.Future[Any] = loop.create_future()
        try:
            start(self._resolver(raw))
        except (MavsdkError, RuntimeError) as exc:
            raw.cancel()
            raise AutopilotError(f"{what}: {exc}") from None
        return asyncio.ensure_future(self._outcome(what, raw, ok, mode))

    async def _outcome(
        self, what: str, raw: asyncio.Future[Any], ok: Any, mode: str | None = None
    ) -> None:
        try:
            result = await asyncio.wait_for(raw, ACTION_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise AutopilotError(f"{what}: no answer within {ACTION_TIMEOUT_S:g} s") from None
        if result != ok:
            raise AutopilotError(f"{what}: {getattr(result, 'name', result)}")
        self._accepted(mode)

    async def _action_call(
        self,
        what: str,
        start: Callable[[Callable[..., None]], None],
        ok: Any = ActionResult.SUCCESS,
        mode: str | None = None,
    ) -> None:
        await self.begin(what, start, ok, mode)

    def _act(self) -> Action:
        if self._action is None:
            raise AutopilotError("autopilot not connected")
        return self._action

    def _off(self) -> Offboard:
        if self._offboard is None:
            raise AutopilotError("autopilot not connected")
        return self._offboard

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        """A parameter write, on a worker thread: MAVSDK's `_async` variant of it runs the
        parameter protocol in the calling thread (seen blocking the event loop for the whole
        3 s retry when an autopilot did not answer: every agent of a host stood still)."""
        act = self._act()
        try:
            result = await asyncio.wait_for(
                asyncio.to_thread(act.set_takeoff_altitude, altitude_m), ACTION_TIMEOUT_S
            )
        except asyncio.TimeoutError:
            raise AutopilotError(
                f"set_takeoff_altitude: no answer within {ACTION_TIMEOUT_S:g} s"
            ) from None
        except ActionError as exc:
            raise AutopilotError(f"set_takeoff_altitude: {exc.result.name}") from None
        except (MavsdkError, RuntimeError) as exc:
            raise AutopilotError(f"set_takeoff_altitude: {exc}") from None
        if result != ActionResult.SUCCESS:
            raise AutopilotError(f"set_takeoff_altitude: {getattr(result, 'name', result)}")

    async def arm(self) -> None:
        await self._action_call("arm", self._act().arm_async)

    def _request_hold(self) -> asyncio.Future[None]:
        return self.begin("hold", self._act().hold_async)

    def _armable(self) -> bool:
        return self._health[2]

    def _failing(self) -> tuple[str, ...]:
        return self._health[0]

    async def takeoff(self) -> None:
        await self._action_call("takeoff", self._act().takeoff_async)

    async def land(self) -> None:
        await self._action_call("land", self._act().land_async, mode="LAND")

    def land_now(self) -> asyncio.Future[None]:
        """Send Land before returning (LAND_ALL must not wait for the event loop)."""
        return self.begin("land", self._act().land_async, mode="LAND")

    async def hold(self) -> None:
        await self._action_call("hold", self._act().hold_async, mode="HOLD")

    async def return_to_launch(self) -> None:
        await self._action_call(
            "return_to_launch", self._act().return_to_launch_async, mode="RETURN_TO_LAUNCH"
        )

    async def kill(self) -> None:
        await self._action_call("kill", self._act().kill_async)

    async def start_offboard(self) -> None:
        await self._action_call("offboard start", self._off().start_async, OffboardResult.SUCCESS)

    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float) -> None:
        """Update the offboard velocity setpoint (non-blocking; MAVSDK repeats it at 20 Hz)."""
        try:
            self._off().set_velocity_ned(VelocityNedYaw(north, east, down, yaw_deg))
        except MavsdkError as exc:
            raise AutopilotError(f"set_velocity_ned: {exc}") from None

    def hold_now(self) -> None:
        """Blocking Hold for a thread that must not depend on the event loop (loop watchdog)."""
        try:
            self._act().hold()
        except MavsdkError as exc:
            raise AutopilotError(f"hold: {exc}") from None

    def close(self) -> None:
        """Release MAVSDK (its threads and sockets); safe to call twice."""
        m, self._mavsdk = self._mavsdk, None
        self._telemetry = self._action = self._offboard = None
        system, self._system = self._system, None
        if m is not None:
            m.destroy()
        elif self._hub is not None:  # shared: release only this vehicle's part
            if system is not None:
                system.destroy()
            conn, self._conn = self._conn, None
            if conn is not None:
                self._hub.remove_connection(conn)
            if self._sysid is not None:
                self._hub.release(self._sysid)


def _resolve(fut: asyncio.Future[Any], value: Any) -> None:
    if not fut.done():
        fut.set_result(value)
