"""Incoming MAVLink -> vehicle calls and their answers (PX4's mavlink_receiver).

Commands (COMMAND_LONG/INT) are acked as PX4 acks them, offboard setpoints are checked and
handed to the commander, parameters are read and set, mission transfers are refused (the
simulator flies no missions), TIMESYNC requests are answered.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import pymap3d

from sitl.link import Link
from sitl.mavlink_streams import (
    COMPID,
    MSG_IDS,
    MavlinkStreams,
    send,
    send_param,
    send_payload,
)
from sitl.modes import NavState, nav_state_from_set_mode
from sitl.params import PARAM_DEFS, ParamStore
from sitl.vehicle import OffboardSetpoint, Result, Severity, Vehicle

MAV_TYPE_GCS = 6

# MAV_CMD numbers
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_HOME = 179
CMD_DO_FLIGHTTERMINATION = 185
CMD_DO_REPOSITION = 192
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_PROTOCOL_VERSION = 519
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
_SP_BITS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048)  # x y z vx vy vz ax ay az yaw yawrate
_TARGET_ZERO_OK = {CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_REQUEST_PROTOCOL_VERSION}
_GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)  # COMMAND_INT frames whose x, y are lat, lon * 1e7
_INT32_MAX = 0x7FFFFFFF  # COMMAND_INT's "no value" for x, y
_PARAM_AND_MISSION = frozenset(
    {
        "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ",
        "PARAM_SET",
        "MISSION_REQUEST_LIST",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_CLEAR_ALL",
    }
)
MISSION_ACCEPTED = 0
MISSION_UNSUPPORTED = 3


def param_name(raw: Any) -> str:
    """A param_id as text: PX4 pads it with NULs to 16 bytes."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def for_me(v: Vehicle, tsys: int, tcomp: int) -> bool:
    """A message addressed to this vehicle's autopilot, or broadcast."""
    return tsys in (0, v.sysid) and tcomp in (0, COMPID)


class MavlinkReceiver:
    """Handles the messages every link of every vehicle receives."""

    def __init__(
        self,
        vehicles: Sequence[Vehicle],
        links_of: Sequence[Sequence[Link]],
        streams: MavlinkStreams,
        clock: Callable[[], float],
    ) -> None:
        self.vehicles = vehicles
        self.links_of = links_of  # vehicle i's links: a parameter set is echoed on all of them
        self.streams = streams
        self.clock = clock

    def handle(self, i: int, lk: Link, m: Any) -> None:
        """One message that vehicle i's link `lk` received."""
        v = self.vehicles[i]
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        if src_sys == v.sysid and src_comp == COMPID:
            return  # our own message looped back
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.type == MAV_TYPE_GCS:
                v.gcs_heartbeat()
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            frame: int | None = None
            p = [m.param1, m.param2, m.param3, m.param4]
            if t == "COMMAND_LONG":
                p += [m.param5, m.param6, m.param7]
            else:
                frame = m.frame
                p += [_command_int_xy(m.x, frame), _command_int_xy(m.y, frame), m.z]
            self._command(
                v, lk, src_sys, src_comp, m.command, m.target_system, m.target_component, p, frame
            )
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_local(v, m)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self._setpoint_global(v, m)
        elif t == "TIMESYNC":
            if m.tc1 == 0:  # answer time sync requests as PX4 does
                send(lk, v.sysid, "TIMESYNC", int(time.monotonic() * 1e9), m.ts1)
        elif t in _PARAM_AND_MISSION and for_me(v, m.target_system, m.target_component):
            self._param_or_mission(i, v, lk, m, t, src_sys, src_comp)

    def _param_or_mission(
        self, i: int, v: Vehicle, lk: Link, m: Any, t: str, src_sys: int, src_comp: int
    ) -> None:
        """The parameter and mission protocols (messages addressed to this vehicle)."""
        if t == "PARAM_REQUEST_LIST":
            lk.param_queue = list(range(len(PARAM_DEFS)))
        elif t == "PARAM_REQUEST_READ":
            idx = m.param_index
            if idx < 0:
                idx = ParamStore.index(param_name(m.param_id))
            if 0 <= idx < len(PARAM_DEFS):
                send_param(v, lk, idx)
            else:
                v.text(Severity.WARNING, f"[pm] unknown param: {param_name(m.param_id)}")
        elif t == "PARAM_SET":
            name = param_name(m.param_id)
            err = v.params.set_wire(name, m.param_value, m.param_type)
            if err is not None:
                v.text(Severity.ERROR, f"[pm] {err}")
            idx = ParamStore.index(name)
            if idx >= 0:
                for other in self.links_of[i]:
                    send_param(v, other, idx)
        elif t in ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"):
            mission_type = getattr(m, "mission_type", 0) or 0
            if t == "MISSION_REQUEST_LIST":  # an empty mission
                send(lk, v.sysid, "MISSION_COUNT", 0, src_sys, src_comp, mission_type)
                return
            v.text(Severity.ERROR, "Mission upload is not supported by the simulator")
            send(lk, v.sysid, "MISSION_ACK", src_sys, src_comp, MISSION_UNSUPPORTED, mission_type)
        elif t == "MISSION_CLEAR_ALL":
            mission_type = getattr(m, "mission_type", 0) or 0
            send(lk, v.sysid, "MISSION_ACK", src_sys, src_comp, MISSION_ACCEPTED, mission_type)

    # ------------------------------------------------------------- commands
    @staticmethod
    def _ack(v: Vehicle, lk: Link, command: int, result: int, src_sys: int, src_comp: int) -> None:
        send(lk, v.sysid, "COMMAND_ACK", command, int(result), 0, 0, src_sys, src_comp)

    def _command(
        self,
        v: Vehicle,
        lk: Link,
        src_sys: int,
        src_comp: int,
        cmd: int,
        tsys: int,
        tcomp: int,
        p: list[float],
        frame: int | None,
    ) -> None:
        target_ok = tsys == v.sysid and tcomp in (0, COMPID)
        if cmd in _TARGET_ZERO_OK and tsys == 0:
            target_ok = True
        if not target_ok:
            self._ack(v, lk, cmd, Result.FAILED, src_sys, src_comp)
            return
        res = self._dispatch(v, lk, cmd, p, frame, src_sys, src_comp)
        if res is not None:
            self._ack(v, lk, cmd, res, src_sys, src_comp)

    def _dispatch(
        self,
        v: Vehicle,
        lk: Link,
        cmd: int,
        p: list[float],
        frame: int | None,
        src_sys: int,
        src_comp: int,
    ) -> Result | None:
        """The command's result (None: acked already, nothing more to say)."""
        fin = math.isfinite
        if cmd == CMD_COMPONENT_ARM_DISARM:
            if not fin(p[0]):
                return Result.DENIED
            arm = round(p[0])
            forced = fin(p[1]) and round(p[1]) == 21196
            if arm == 1:
                return v.arm(forced)
            if arm == 0:
                return v.disarm(forced)
            v.text(Severity.ERROR, "Unsupported ARM_DISARM param")
            return Result.DENIED
        if cmd == CMD_NAV_TAKEOFF:
            return v.takeoff(p[6], p[4], p[5])
        if cmd == CMD_NAV_LAND:
            return v.land()
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return v.rtl()
        if cmd == CMD_DO_SET_MODE:
            if not (fin(p[0]) and fin(p[1])):
                return Result.DENIED
            target = nav_state_from_set_mode(int(p[0]), int(p[1]), int(p[2]) if fin(p[2]) else 0)
            # PX4's MAVLink receiver acks at once; the commander's verdict follows.
            self._ack(v, lk, cmd, Result.ACCEPTED, src_sys, src_comp)
            if target is None or target == NavState.AUTO_MISSION:
                v.text(Severity.CRITICAL, "Switching to this mode is currently not available")
                return Result.TEMPORARILY_REJECTED
            if target == NavState.AUTO_TAKEOFF:
                return v.takeoff(math.nan, math.nan, math.nan)
            if target == NavState.AUTO_LAND:
                return v.land()
            if target == NavState.AUTO_RTL:
                return v.rtl()
            return v.set_mode(target)
        if cmd == CMD_DO_REPOSITION:
            if not fin(p[1]) or int(p[1]) != 1 or p[1] != 1.0:
                return Result.UNSUPPORTED
            alt = p[6]
            if frame in (6, 11) and fin(alt):  # relative altitude frames
                alt = alt + v.home_alt
            return v.do_reposition(p[4], p[5], alt, p[3], p[0])
        if cmd == CMD_DO_CHANGE_SPEED:
            if not fin(p[0]):
                return Result.DENIED
            return v.change_speed(int(p[0]), p[1])
        if cmd == CMD_DO_FLIGHTTERMINATION:
            if not fin(p[0]):
                return Result.DENIED
            return v.terminate() if p[0] > 0.5 else Result.ACCEPTED
        if cmd == CMD_DO_SET_HOME:
            return v.set_home(fin(p[0]) and round(p[0]) == 1, p[4], p[5], p[6])
        if cmd == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if not fin(p[0]) or round(p[0]) == 0:
                return Result.ACCEPTED
            if v.armed:
                return Result.DENIED
            if round(p[0]) in (1, 2):
                self._ack(v, lk, cmd, Result.ACCEPTED, src_sys, src_comp)
                v.reset()
                return None
            return Result.DENIED
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            if not (fin(p[0]) and fin(p[1])):
                return Result.FAILED
            name = MSG_IDS.get(int(p[0]))
            if name is None or name == "HEARTBEAT":
                return Result.FAILED
            lk.set_interval(name, p[1], self.clock())
            return Result.ACCEPTED
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            name = MSG_IDS.get(int(p[0])) if fin(p[0]) else None
            if name is None:
                return Result.FAILED
            iv = lk.interval(name)
            us = -1 if math.isinf(iv) else round(iv * 1e6)
            send(lk, v.sysid, "MESSAGE_INTERVAL", us, int(p[0]))
            return Result.ACCEPTED
        if cmd in (CMD_REQUEST_MESSAGE, CMD_GET_HOME_POSITION, CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == CMD_GET_HOME_POSITION:
                msgid = 242
            elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msgid = 148
            else:
                if not fin(p[0]):
                    return Result.FAILED
                msgid = int(p[0])
            return Result.ACCEPTED if self._send_requested(v, lk, msgid) else Result.FAILED
        return Result.UNSUPPORTED

    def _send_requested(self, v: Vehicle, lk: Link, msgid: int) -> bool:
        if msgid == 148:
            send_payload(lk, v.sysid, "AUTOPILOT_VERSION", self.streams.autopilot_version(v.sysid))
            return True
        name = MSG_IDS.get(msgid)
        if name is None:
            return False
        payload = self.streams.payload(name, v.index)
        if payload is None:
            return False
        send_payload(lk, v.sysid, name, payload)
        return True

    # ------------------------------------------------------------ setpoints
    def _setpoint_local(self, v: Vehicle, m: Any) -> None:
        if not for_me(v, m.target_system, m.target_component):
            return
        if not v.params["MAV_FWDEXTSP"]:
            return
        frame = m.coordinate_frame
        if frame not in (1, 8):
            self._reject_setpoint(v, f"coordinate frame {frame} unsupported")
            return
        tm = m.type_mask
        pos = (m.x, m.y, m.z)
        vel = (m.vx, m.vy, m.vz)
        acc = (m.afx, m.afy, m.afz)
        if frame == 8:  # BODY_NED: rotate velocity/acceleration by the current yaw
            yaw = float(v.phys.yaw[v.index])
            c, s = math.cos(yaw), math.sin(yaw)
            vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
            acc = (c * acc[0] - s * acc[1], s * acc[0] + c * acc[1], acc[2])
            tm |= 7  # position is ignored in body frame
        self._apply_setpoint(v, tm, pos, vel, acc, m.yaw, m.yaw_rate)

    def _setpoint_global(self, v: Vehicle, m: Any) -> None:
        if not for_me(v, m.target_system, m.target_component):
            return
        frame = m.coordinate_frame
        if frame not in (5, 6, 11):
            self._reject_setpoint(v, f"coordinate frame {frame} unsupported")
            return
        tm = m.type_mask
        if tm & 7 != 7:
            alt = m.alt
            if frame in (6, 11):
                alt = alt + v.home_alt
            if not math.isfinite(alt):
                self._reject_setpoint(v, "non-finite setpoint")
                return
            n, e, d = pymap3d.geodetic2ned(m.lat_int / 1e7, m.lon_int / 1e7, alt, *v.origin)
            pos = (float(n), float(e), float(d))
        else:
            pos = (0.0, 0.0, 0.0)
        self._apply_setpoint(
            v, tm, pos, (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate
        )

    def _apply_setpoint(
        self,
        v: Vehicle,
        tm: int,
        pos: Sequence[float],
        vel: Sequence[float],
        acc: Sequence[float],
        yaw: float,
        yaw_rate: float,
    ) -> None:
        nan = math.nan
        if tm & 512 and (tm & 448) != 448:
            self._reject_setpoint(v, "force setpoints are not supported")
            return
        if (tm & 0xDFF) == 0xDFF:
            return  # nothing controlled: PX4 publishes no offboard_control_mode
        vals = (*pos, *vel, *acc, yaw, yaw_rate)
        out = [nan] * 11
        finite = math.isfinite
        for k, bit in enumerate(_SP_BITS):
            if not tm & bit:
                x = float(vals[k])
                if not finite(x):
                    self._reject_setpoint(v, "setpoint with NaN/inf values rejected")
                    return
                if k < 9 and abs(x) > 1e6:
                    self._reject_setpoint(v, "setpoint out of range rejected")
                    return
                out[k] = x
        v.offboard_setpoint(
            OffboardSetpoint(
                (out[0], out[1], out[2]),
                (out[3], out[4], out[5]),
                (out[6], out[7], out[8]),
                out[9],
                out[10],
            )
        )

    def _reject_setpoint(self, v: Vehicle, why: str) -> None:
        """A refused setpoint, said at most every 5 s."""
        now = self.clock()
        if now - v.last_reject_text >= 5.0:
            v.last_reject_text = now
            v.text(Severity.WARNING, f"Offboard: {why}")


def _command_int_xy(value: int, frame: int) -> float:
    """COMMAND_INT's x or y as COMMAND_LONG's param5/6: degrees in global frames, NaN = none."""
    if value == _INT32_MAX:
        return math.nan
    return value / 1e7 if frame in _GLOBAL_FRAMES else float(value)
