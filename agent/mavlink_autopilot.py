"""An autopilot connection on the agent's own event loop: MAVLink 2 over UDP with pymavlink.

Why it exists: in an agent host (agent/host.py) each vehicle's MAVSDK instance brings three
native threads, two of them waking 50-120 times a second, and every telemetry callback has to
win the GIL from the host's event loop. At 100 simulated vehicles on two cores that is what
the host cannot afford (docs/scale.md). This client has no thread: the event loop receives the
autopilot's datagrams, pymavlink decodes them (CRC checked), and setpoints and commands leave
from the loop. It is for agent hosts on a SITL machine (`duss agent --id 1-100
--mavlink-client`); one process per vehicle keeps MAVSDK (agent/autopilot.py), the field
deployment.

It speaks as MAVSDK does on the wire (docs/px4-contract.md, sections 1-4), so the agent above
it cannot tell them apart:
- a ground station (system 245, component 190), 1 Hz HEARTBEAT once the autopilot is heard;
  `udpin`: it answers the address the autopilot sends from; connected while heartbeats arrive
  (3 s timeout);
- telemetry as MAVSDK reports it: PX4 modes by MAVSDK's FlightMode names, health from
  SYS_STATUS (armable = the PREARM_CHECK bit), home ok once HOME_POSITION arrived, battery from
  BATTERY_STATUS once seen, else SYS_STATUS; STATUSTEXT chunks joined;
- commands as COMMAND_LONG with MAVSDK's retries (0.5 s a try, 3 retries, ack matched on the
  command id and the target); PARAM_SET confirmed by its PARAM_VALUE echo;
- offboard: the first setpoint starts a re-send of the latest one (here 10 Hz, from a timer:
  the agent sends one every control tick itself), which stops as MAVSDK's does when heartbeats
  show a mode other than OFFBOARD more than 3 s after the start.
Different on purpose: a stalled event loop stops the setpoints too (MAVSDK's thread would keep
flying the last one), so PX4's offboard-loss failsafe backs the loop-stall watchdog up.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from agent import mavlink_frames as frames
from agent.autopilot_client import ACTION_TIMEOUT_S, ClientCommon
from agent.snapshot import Snapshot
from duss.errors import AutopilotError

#: MAVSDK's command protocol: each try waits 0.5 s, then up to 3 retries.
COMMAND_TRY_S = 0.5
COMMAND_RETRIES = 3
#: MAVSDK's heartbeat timeout: no HEARTBEAT for this long and the system is disconnected.
HEARTBEAT_TIMEOUT_S = 3.0
#: The latest setpoint is sent again when none was sent for this long (PX4 needs > 2 Hz).
SETPOINT_RESEND_S = 0.1
#: After a start, heartbeats in another mode than OFFBOARD for this long stop the re-send.
OFFBOARD_GRACE_S = 3.0

OWN_SYSID, OWN_COMPID = 245, 190  # MAVSDK's ground-station identity
AUTOPILOT_COMPID = 1

#: Stream intervals (Hz) asked for; -1 turns a stream off. GLOBAL_POSITION_INT is set from the
#: control rate. LOCAL_POSITION_NED stays at 1 Hz because MAVSDK counts it as "local position
#: ok"; the rest of PX4's onboard set nobody reads.
STREAM_RATES: dict[str, float] = {
    "SYS_STATUS": 2.0,
    "EXTENDED_SYS_STATE": 2.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 1.0,
    "ATTITUDE": -1.0,
    "ATTITUDE_QUATERNION": -1.0,
    "GPS_RAW_INT": -1.0,
    "VFR_HUD": -1.0,
    "ALTITUDE": -1.0,
    "HIGHRES_IMU": -1.0,
    "ODOMETRY": -1.0,
}

#: PX4 (main mode, sub mode) -> MAVSDK FlightMode name (px4_custom_mode.h).
PX4_MODES: dict[tuple[int, int], str] = {
    (1, 0): "MANUAL",
    (2, 0): "ALTCTL",
    (3, 0): "POSCTL",
    (4, 1): "READY",
    (4, 2): "TAKEOFF",
    (4, 3): "HOLD",
    (4, 4): "MISSION",
    (4, 5): "RETURN_TO_LAUNCH",
    (4, 6): "LAND",
    (4, 8): "FOLLOW_ME",
    (5, 0): "ACRO",
    (6, 0): "OFFBOARD",
    (7, 0): "STABILIZED",
    (8, 0): "RATTITUDE",
}
#: Flight termination: MAVSDK reports it as MANUAL.
_TERMINATION_MAIN = 10
_MODE_SETS: dict[str, tuple[int, int]] = {v: k for k, v in PX4_MODES.items()}

#: MAV_RESULT -> the MAVSDK result name an error carries.
_RESULTS = {
    0: "SUCCESS",
    1: "COMMAND_DENIED",  # TEMPORARILY_REJECTED
    2: "COMMAND_DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
}
_IN_PROGRESS = 5
_LANDED = {1: "ON_GROUND", 2: "IN_AIR", 3: "TAKING_OFF", 4: "LANDING"}
#: MAV_SEVERITY value -> MAVSDK's StatusTextType name ("MAV_SEVERITY_WARNING" -> "WARNING").
_SEVERITIES = {
    v: e.name.removeprefix("MAV_SEVERITY_")
    for v, e in mavlink2.enums["MAV_SEVERITY"].items()
    if v != mavlink2.MAV_SEVERITY_ENUM_END
}

_GYRO, _ACCEL, _MAG, _GPS = 1, 2, 4, 32
_FLOW, _VISION = 1 << 6, 1 << 11
_PREARM = 1 << 28
_ARMED_FLAG, _CUSTOM_FLAG = 128, 1
#: SET_POSITION_TARGET_LOCAL_NED: position, acceleration and yaw rate ignored (MAVSDK's mask).
_VELOCITY_MASK = 0x09C7
_MAV_CMD = {
    "arm": 400,
    "kill": 400,
    "takeoff": 22,
    "land": 21,
    "set_mode": 176,
    "set_message_interval": 511,
}


def _stream_ids() -> dict[str, int]:
    return {name: getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in STREAM_RATES}


def parse_udpin(url: str) -> tuple[str, int]:
    """`udpin://HOST:PORT` -> (host, port); AutopilotError for anything else (serial
    autopilots and the other URL forms stay with MAVSDK)."""
    scheme, sep, rest = url.partition("://")
    host, colon, port = rest.rpartition(":")
    if scheme != "udpin" or not sep or not colon or not port.isdigit():
        raise AutopilotError(
            f"autopilot {url}: the mavlink client takes udpin://HOST:PORT only "
            "(use the MAVSDK client for serial and other links)"
        )
    return host or "0.0.0.0", int(port)


def health_of(present: int, health: int, seen_local_ned: bool, home: bool) -> tuple[str, ...]:
    """The failing checks, by agent/autopilot.py's short names, of one SYS_STATUS (MAVSDK's
    process_sys_status rules)."""
    gps = bool(present & _GPS and health & _GPS)
    local = (
        gps
        or bool(present & _FLOW and health & _FLOW)
        or bool(present & _VISION and health & _VISION)
        or seen_local_ned
    )
    checks = (
        ("gyrometer_calibration", not present & _GYRO or bool(health & _GYRO)),
        ("accelerometer_calibration", not present & _ACCEL or bool(health & _ACCEL)),
        ("magnetometer_calibration", not present & _MAG or bool(health & _MAG)),
        ("local_position", local),
        ("global_position", gps),
        ("home_position", home),
    )
    return tuple(name for name, ok in checks if not ok)


def flight_mode_of(base_mode: int, custom_mode: int) -> str | None:
    """MAVSDK's FlightMode name of a PX4 heartbeat, None without a custom mode."""
    if not base_mode & _CUSTOM_FLAG:
        return None
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == _TERMINATION_MAIN:
        return "MANUAL"
    return PX4_MODES.get((main, sub if main == 4 else 0), "UNKNOWN")


@dataclass
class _Command:
    """One command in flight: the futures waiting for its ack and its retry timer."""

    frame_args: tuple[Any, ...]
    futures: list[asyncio.Future[str]] = field(default_factory=list)
    tries: int = 0
    timer: asyncio.TimerHandle | None = None


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: MavlinkAutopilot) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner._datagram(data, addr)


class MavlinkAutopilot(ClientCommon):
    """One PX4-family autopilot on `udpin://HOST:PORT`, the same interface as
    agent.autopilot.Autopilot (connect, snapshot, actions, setpoints, close)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._bind = parse_udpin(url)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._transport: asyncio.DatagramTransport | None = None
        self._thread_sock: socket.socket | None = None  # for hold_now from another thread
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self._tx = mavlink2.MAVLink(None, srcSystem=OWN_SYSID, srcComponent=OWN_COMPID)
        self._remote: tuple[str, int] | None = None
        self._target: int | None = None  # the autopilot's system id
        self._found: asyncio.Future[int] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._timer: asyncio.TimerHandle | None = None
        self._commands: dict[int, _Command] = {}
        self._params: dict[str, asyncio.Future[float]] = {}
        self._t0 = time.monotonic()
        # Latest values (written on the event loop only).
        self._init_common()
        self._hb_t = math.nan
        self._lat = self._lon = self._alt = self._rel_alt = math.nan
        self._heading = math.nan
        self._has_battery_status = False
        self._home = False
        self._local_ned = False
        self._health_bits: tuple[int, int] | None = None
        self._failing_checks: tuple[str, ...] = ("no_health_report",)
        self._armable_bit = False
        self._texts: dict[int, list[str]] = {}
        self._setpoint: tuple[float, float, float, float] | None = None
        self._setpoint_sent = -math.inf
        self._offboard_t = math.nan  # when the first setpoint or the last start was
        self._streaming = False

    # -- connection ------------------------------------------------------------------------
    async def connect(self, timeout_s: float) -> None:
        """Bind, then wait (bounded) for an autopilot's heartbeat; AutopilotError if none."""
        loop = self._loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=self._bind
            )
        except OSError as exc:
            raise AutopilotError(f"autopilot {self.url}: cannot open: {exc}") from None
        self._transport = transport
        sock = transport.get_extra_info("socket")
        self._thread_sock = socket.socket(fileno=os.dup(sock.fileno()))
        self._found = loop.create_future()
        try:
            await asyncio.wait_for(asyncio.shield(self._found), timeout_s)
        except asyncio.TimeoutError:
            self.close()
            raise AutopilotError(
                f"autopilot {self.url}: no autopilot answered within {timeout_s:g} s"
            ) from None
        self._tasks.append(asyncio.create_task(self._heartbeats(), name=f"mavlink {self.url}"))
        self._timer = loop.call_later(SETPOINT_RESEND_S, self._resend)

    async def _heartbeats(self) -> None:
        """1 Hz: our HEARTBEAT out, and the connection's timeout (MAVSDK: 3 s)."""
        while True:
            self._send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            if self._connected and time.monotonic() - self._hb_t > HEARTBEAT_TIMEOUT_S:
                self._connected = False
                self._changed()
            await asyncio.sleep(1.0)

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        target = self._target
        if target is not None:  # the position, 20 times a second: without pymavlink's parser
            gpi = frames.global_position_int(data, target, AUTOPILOT_COMPID)
            if gpi is not None:
                self._remote = addr
                self._last_heard = time.monotonic()
                self._position(*gpi)
                return
        try:
            msgs = self._rx.parse_buffer(data)
        except Exception:  # a malformed datagram: robust parsing drops it, never the agent
            return
        if not msgs:
            return
        now = time.monotonic()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            src = msg.get_srcSystem()
            if self._target is None:
                if (
                    msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_HEARTBEAT
                    or msg.get_srcComponent() != AUTOPILOT_COMPID
                    or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
                ):
                    continue
                self._target, self._remote = src, addr
                if self._found is not None and not self._found.done():
                    self._found.set_result(src)
            if src != self._target:
                continue
            self._remote = addr
            self._last_heard = now
            handler = self._HANDLERS.get(msg.get_msgId())
            if handler is not None:
                handler(self, msg)

    # -- telemetry -------------------------------------------------------------------------
    def _on_heartbeat(self, msg: Any) -> None:
        if msg.get_srcComponent() != AUTOPILOT_COMPID:
            return
        self._hb_t = self._last_heard
        changed = not self._connected
        self._connected = True
        armed = bool(msg.base_mode & _ARMED_FLAG)
        if armed != self._armed:
            self._armed, changed = armed, True
        mode = flight_mode_of(msg.base_mode, msg.custom_mode)
        if mode is not None and self._heard_mode(mode):
            changed = True
        if (
            self._streaming
            and self._flight_mode != "OFFBOARD"
            and self._last_heard - self._offboard_t > OFFBOARD_GRACE_S
        ):
            self._streaming = False  # MAVSDK stops streaming after a mode change or failsafe
        if changed:
            self._changed()

    def _on_position(self, msg: Any) -> None:
        self._position(
            msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt, msg.vx, msg.vy,
            msg.vz, msg.hdg,
        )  # fmt: skip

    def _position(
        self, _ms: int, lat: int, lon: int, alt: int, rel_alt: int, vx: int, vy: int, vz: int,
        hdg: int,
    ) -> None:  # fmt: skip
        """GLOBAL_POSITION_INT's fields, in its units (1e-7 deg, mm, cm/s, cdeg)."""
        self._lat, self._lon = lat * 1e-7, lon * 1e-7
        self._alt, self._rel_alt = alt * 1e-3, rel_alt * 1e-3
        self._velocity = (vx * 0.01, vy * 0.01, vz * 0.01)
        self._heading = math.nan if hdg == 65535 else hdg * 0.01
        self._position_t = self._last_heard

    def _on_extended(self, msg: Any) -> None:
        name = _LANDED.get(msg.landed_state, "UNKNOWN")
        if name != "UNKNOWN":
            self._in_air = name != "ON_GROUND"
        if name != self._landed_state:
            self._landed_state = name
            self._changed()

    def _on_sys_status(self, msg: Any) -> None:
        if not self._has_battery_status:
            self._set_battery(msg.battery_remaining)
        self._health_bits = (
            msg.onboard_control_sensors_present,
            msg.onboard_control_sensors_health,
        )
        self._armable_bit = bool(msg.onboard_control_sensors_health & _PREARM)
        self._update_health()

    def _update_health(self) -> None:
        if self._health_bits is not None:
            self._failing_checks = health_of(*self._health_bits, self._local_ned, self._home)

    def _on_battery(self, msg: Any) -> None:
        self._has_battery_status = True
        self._set_battery(msg.battery_remaining)

    def _set_battery(self, pct: int) -> None:
        self._battery = -1.0 if pct < 0 else min(1.0, pct / 100.0)

    def _on_home(self, _msg: Any) -> None:
        if not self._home:
            self._home = True
            self._update_health()

    def _on_local_ned(self, _msg: Any) -> None:
        if not self._local_ned:
            self._local_ned = True
            self._update_health()

    def _on_status_text(self, msg: Any) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
        text = text.split("\0", 1)[0]
        sev = _SEVERITIES.get(msg.severity, "INFO")  # MAVSDK's default for an unknown one
        if msg.id:  # a chunked text: joined until a chunk shorter than the field
            parts = self._texts.setdefault(msg.id, [])
            parts.append(text)
            if len(text) >= 50 and len(parts) < 32:
                return
            text = "".join(self._texts.pop(msg.id))
        cb = self.on_status_text
        if cb is not None:
            cb(sev, text)

    def _on_command_ack(self, msg: Any) -> None:
        pending = self._commands.get(msg.command)
        if pending is None or (msg.target_system not in (0, OWN_SYSID)):
            return
        if msg.result == _IN_PROGRESS:  # wait on, without resending
            if pending.timer is not None:
                pending.timer.cancel()
            assert self._loop is not None
            pending.timer = self._loop.call_later(
                ACTION_TIMEOUT_S, self._command_timeout, msg.command
            )
            return
        self._finish(msg.command, _RESULTS.get(msg.result, "UNKNOWN"))

    def _on_param_value(self, msg: Any) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        fut = self._params.get(name.split("\0", 1)[0])
        if fut is not None and not fut.done():
            fut.set_result(float(msg.param_value))

    _HANDLERS: ClassVar[dict[int, Callable[[MavlinkAutopilot, Any], None]]] = {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT: _on_heartbeat,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _on_position,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _on_extended,
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS: _on_sys_status,
        mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: _on_battery,
        mavlink2.MAVLINK_MSG_ID_HOME_POSITION: _on_home,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _on_local_ned,
        mavlink2.MAVLINK_MSG_ID_STATUSTEXT: _on_status_text,
        mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: _on_command_ack,
        mavlink2.MAVLINK_MSG_ID_PARAM_VALUE: _on_param_value,
    }

    def _changed(self) -> None:
        cb = self.on_change
        if cb is not None and self._loop is not None:
            self._loop.call_soon(cb)

    # -- sending ---------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        self._send_frame(msg.pack(self._tx))

    def _send_frame(self, frame: bytes) -> None:
        """A frame packed with `self._tx.seq`, to the autopilot (if connected)."""
        t, remote = self._transport, self._remote
        if t is None or remote is None or t.is_closing():
            return
        t.sendto(frame, remote)
        self._tx.seq = (self._tx.seq + 1) & 0xFF  # as pymavlink's own send does

    def _command_msg(self, cmd: int, params: tuple[float, ...], confirmation: int) -> Any:
        p = (*params, *(math.nan,) * (7 - len(params)))
        assert self._target is not None
        return mavlink2.MAVLink_command_long_message(
            self._target, AUTOPILOT_COMPID, cmd, confirmation, *p
        )

    def _command(self, cmd: int, *params: float) -> asyncio.Future[str]:
        """Send COMMAND_LONG now; the future gets the MAVSDK result name of its ack. A second
        command with the same id while one waits takes its place, and both get its ack (an
        ack names only the command)."""
        loop = self._loop
        if loop is None or self._target is None or self._transport is None:
            raise AutopilotError("autopilot not connected")
        fut: asyncio.Future[str] = loop.create_future()
        old = self._commands.get(cmd)
        pending = _Command(params)
        if old is not None:
            if old.timer is not None:
                old.timer.cancel()
            pending.futures.extend(old.futures)
        pending.futures.append(fut)
        self._commands[cmd] = pending
        self._try(cmd)
        return fut

    def _try(self, cmd: int) -> None:
        pending = self._commands.get(cmd)
        if pending is None:
            return
        if pending.tries > COMMAND_RETRIES:
            self._finish(cmd, "TIMEOUT")
            return
        self._send(self._command_msg(cmd, pending.frame_args, pending.tries))
        pending.tries += 1
        assert self._loop is not None
        pending.timer = self._loop.call_later(COMMAND_TRY_S, self._try, cmd)

    def _command_timeout(self, cmd: int) -> None:
        self._finish(cmd, "TIMEOUT")

    def _finish(self, cmd: int, result: str) -> None:
        pending = self._commands.pop(cmd, None)
        if pending is None:
            return
        if pending.timer is not None:
            pending.timer.cancel()
        for fut in pending.futures:
            if not fut.done():
                fut.set_result(result)

    def _resend(self) -> None:
        """The offboard stream's timer: the latest setpoint again if none left lately."""
        loop = self._loop
        if loop is None or self._transport is None:
            return
        sp = self._setpoint
        late = time.monotonic() - self._setpoint_sent >= SETPOINT_RESEND_S * 0.9
        if sp is not None and self._streaming and late:
            self._send_setpoint(sp)
        self._timer = loop.call_later(SETPOINT_RESEND_S, self._resend)

    def _send_setpoint(self, sp: tuple[float, float, float, float]) -> None:
        if self._target is None:
            return
        now = time.monotonic()
        n, e, d, yaw_deg = sp
        self._send_frame(
            frames.set_position_target_local_ned(
                self._tx.seq, OWN_SYSID, OWN_COMPID, int((now - self._t0) * 1000) & 0xFFFFFFFF,
                self._target, AUTOPILOT_COMPID, 1, _VELOCITY_MASK,
                (0.0, 0.0, 0.0, n, e, d, 0.0, 0.0, 0.0, math.radians(yaw_deg), 0.0),
            )
        )  # fmt: skip
        self._setpoint_sent = now

    # -- reading ---------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        return self._snapshot(
            self._lat,
            self._lon,
            self._alt,
            self._rel_alt,
            self._position_t,  # GLOBAL_POSITION_INT carries both
            self._failing_checks,
            self._armable_bit,
        )

    def heading_deg(self) -> float:
        """Heading of the newest GLOBAL_POSITION_INT (deg from north, NaN if unknown)."""
        return self._heading

    async def configure_rates(self, position_hz: float) -> dict[str, str]:
        """SET_MESSAGE_INTERVAL for each stream; returns {stream: result name}."""
        rates = {"GLOBAL_POSITION_INT": position_hz, **STREAM_RATES}
        ids = {"GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, **_stream_ids()}
        results: dict[str, str] = {}
        for name, hz in rates.items():  # one at a time: they share the command id
            interval = -1.0 if hz < 0 else 1e6 / hz
            try:
                results[name] = await self._command(
                    _MAV_CMD["set_message_interval"], float(ids[name]), interval
                )
            except AutopilotError:
                results[name] = "NO_SYSTEM"
        return results

    # -- commanding ------------------------------------------------------------------------
    def begin(
        self, what: str, cmd: int, params: tuple[float, ...], mode: str | None = None
    ) -> asyncio.Future[None]:
        """Send a command now; the future resolves on its ack and fails with AutopilotError on
        a refusal. `mode`: the flight mode an accepted command puts the autopilot in."""
        try:
            raw = self._command(cmd, *params)
        except AutopilotError as exc:
            raise AutopilotError(f"{what}: {exc}") from None
        return asyncio.ensure_future(self._outcome(what, raw, mode))

    async def _outcome(self, what: str, raw: asyncio.Future[str], mode: str | None) -> None:
        try:
            result = await asyncio.wait_for(raw, ACTION_TIMEOUT_S)
        except asyncio.TimeoutError:
            raise AutopilotError(f"{what}: no answer within {ACTION_TIMEOUT_S:g} s") from None
        if result != "SUCCESS":
            raise AutopilotError(f"{what}: {result}")
        self._accepted(mode)

    def _set_mode_params(self, mode: str) -> tuple[float, ...]:
        main, sub = _MODE_SETS[mode]
        base = _CUSTOM_FLAG | (_ARMED_FLAG if self._armed else 0)
        return (float(base), float(main), float(sub))

    def _mode(self, what: str, mode: str, report: str | None) -> asyncio.Future[None]:
        return self.begin(what, _MAV_CMD["set_mode"], self._set_mode_params(mode), report)

    async def set_takeoff_altitude(self, altitude_m: float) -> None:
        """PARAM_SET MIS_TAKEOFF_ALT (REAL32), confirmed by the PARAM_VALUE echo."""
        loop = self._loop
        if loop is None or self._target is None:
            raise AutopilotError("set_takeoff_altitude: autopilot not connected")
        name = "MIS_TAKEOFF_ALT"
        fut: asyncio.Future[float] = loop.create_future()
        self._params[name] = fut
        msg = mavlink2.MAVLink_param_set_message(
            self._target, AUTOPILOT_COMPID, name.encode(), float(altitude_m),
            mavlink2.MAV_PARAM_TYPE_REAL32,
        )  # fmt: skip
        try:
            for _ in range(COMMAND_RETRIES + 1):
                self._send(msg)
                done, _ = await asyncio.wait({fut}, timeout=COMMAND_TRY_S)
                if done:
                    break
            else:
                raise AutopilotError("set_takeoff_altitude: TIMEOUT")
        finally:
            self._params.pop(name, None)
        if not math.isclose(fut.result(), altitude_m, rel_tol=1e-6, abs_tol=1e-6):
            raise AutopilotError(f"set_takeoff_altitude: PARAMETER_ERROR (now {fut.result():g})")

    async def arm(self) -> None:
        await self.begin("arm", _MAV_CMD["arm"], (1.0, 0.0))

    def _request_hold(self) -> asyncio.Future[None]:
        return self._mode("hold", "HOLD", None)

    def _armable(self) -> bool:
        return self._armable_bit

    def _failing(self) -> tuple[str, ...]:
        return self._failing_checks

    async def takeoff(self) -> None:
        await self.begin("takeoff", _MAV_CMD["takeoff"], ())

    async def land(self) -> None:
        await self.land_now()

    def land_now(self) -> asyncio.Future[None]:
        """Send Land before returning (LAND_ALL must not wait for the event loop)."""
        return self.begin("land", _MAV_CMD["land"], (), mode="LAND")

    async def hold(self) -> None:
        await self._mode("hold", "HOLD", "HOLD")

    async def return_to_launch(self) -> None:
        await self._mode("return_to_launch", "RETURN_TO_LAUNCH", "RETURN_TO_LAUNCH")

    async def kill(self) -> None:
        await self.begin("kill", _MAV_CMD["kill"], (0.0, 21196.0))

    async def start_offboard(self) -> None:
        if self._setpoint is None:
            raise AutopilotError("offboard start: NO_SETPOINT_SET")
        self._offboard_t = time.monotonic()
        self._streaming = True
        await self._mode("offboard start", "OFFBOARD", None)
        self._offboard_t = time.monotonic()

    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float) -> None:
        """Send the offboard velocity setpoint now and keep it for the re-send."""
        if self._transport is None:
            raise AutopilotError("set_velocity_ned: autopilot not connected")
        if self._setpoint is None:
            self._offboard_t = time.monotonic()
            self._streaming = True
        self._setpoint = (north, east, down, yaw_deg)
        self._send_setpoint(self._setpoint)

    def hold_now(self) -> None:
        """Hold from a thread that must not depend on the event loop (the loop watchdog): the
        command leaves at once through a duplicate of the socket; its ack is read by the loop
        when it runs again."""
        sock, remote, target = self._thread_sock, self._remote, self._target
        if sock is None or remote is None or target is None:
            raise AutopilotError("hold: autopilot not connected")
        tx = mavlink2.MAVLink(None, srcSystem=OWN_SYSID, srcComponent=OWN_COMPID)
        msg = self._command_msg(_MAV_CMD["set_mode"], self._set_mode_params("HOLD"), 0)
        try:
            sock.sendto(msg.pack(tx), remote)
        except OSError as exc:
            raise AutopilotError(f"hold: {exc}") from None

    def close(self) -> None:
        """Close the socket and stop the timers; waiting commands fail. Safe to call twice."""
        for task in self._tasks:
            task.cancel()
        self._tasks.clear()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        for cmd in list(self._commands):
            self._finish(cmd, "NO_SYSTEM")
        t, self._transport = self._transport, None
        if t is not None:
            t.close()
        s, self._thread_sock = self._thread_sock, None
        if s is not None:
            with contextlib.suppress(OSError):
                s.close()
        self._connected = False
