"""One simulated PX4 vehicle: commander (arming, modes, failsafes), navigator, land detector.

The logic is one explicit state machine with PX4's names so that a PX4 reader recognises it:
`user_mode` is commander's user intention, `nav_state` what actually runs (the intention, or a
failsafe fallback while a failsafe condition holds), `landed_state` comes from the land detector.
Setpoints are written into the shared vectorised Physics arrays at this vehicle's index.
Behaviour follows PX4 v1.16 (docs/sitl.md lists the differences).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pymap3d

from sitl.estimator import FIX_AFTER_S
from sitl.modes import MODE_NAMES, LandedState, NavState
from sitl.params import ParamStore
from sitl.physics import Physics


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class Result(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class RtlPhase(IntEnum):
    CLIMB = 0
    RETURN = 1
    DESCEND = 2
    LOITER = 3
    LAND = 4


# COM_OBL_RC_ACT -> fallback nav state (failsafe.cpp fromOffboardLossActParam)
_OBL_FALLBACK = {
    0: NavState.POSCTL,
    1: NavState.ALTCTL,
    2: NavState.STAB,
    3: NavState.AUTO_RTL,
    4: NavState.AUTO_LAND,
    5: NavState.AUTO_LOITER,
}
# NAV_DLL_ACT / NAV_RCL_ACT style actions -> nav state
_DLL_ACTION = {1: NavState.AUTO_LOITER, 2: NavState.AUTO_RTL, 3: NavState.AUTO_LAND}
# modes that need manual control (sticks); in SITL without RC PX4 descends in them
_NEEDS_RC = frozenset(
    {NavState.MANUAL, NavState.ALTCTL, NavState.POSCTL, NavState.STAB, NavState.ACRO}
)
# modes PX4 never arms in (mode_requirements.cpp: mode_req_prevent_arming)
_PREVENTS_ARMING = frozenset(
    {NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.DESCEND, NavState.TERMINATION}
)

OF_LOSS_LATENCY_S = 0.05  # commander/failsafe update latency seen on PX4


@dataclass(frozen=True)
class Home:
    lat: float
    lon: float
    alt: float  # AMSL, m
    ned: tuple[float, float, float]  # in this vehicle's local frame


@dataclass
class OffboardSetpoint:
    """Latest SET_POSITION_TARGET_* content in local NED, NaN = not controlled."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yawrate: float


class Vehicle:
    """Commander + navigator + land detector of vehicle `index` (MAVLink system id index+1)."""

    def __init__(
        self,
        index: int,
        phys: Physics,
        origin: tuple[float, float, float],
        params: ParamStore,
        clock: Callable[[], float],
        has_gps: bool = True,
        boot_s: float = FIX_AFTER_S,
    ) -> None:
        self.index = index
        self.sysid = index + 1
        self.phys = phys
        self.origin = origin  # (lat, lon, alt AMSL) of the local NED origin = spawn point
        self.params = params
        self.params["MAV_SYS_ID"] = self.sysid
        self.clock = clock
        self.has_gps = has_gps
        self.boot_s = boot_s
        self.statustext_sink: Callable[[int, int, str], None] = lambda sysid, sev, text: None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Boot state (also used by PREFLIGHT_REBOOT_SHUTDOWN)."""
        now = self.clock()
        self.boot_time = now
        self.gps_ok = False
        self.home: Home | None = None
        self.armed = False
        self.arm_time = 0.0
        self.takeoff_seen = False
        self.terminated = False
        self.user_mode = NavState.AUTO_LOITER
        self.nav_state = NavState.AUTO_LOITER
        # UserModeIntention's _nav_state_after_disarming: the last user mode that allows arming
        # and is not Takeoff; a disarm returns to it (after Offboard -> Land: Offboard again).
        self.mode_after_disarm = NavState.AUTO_LOITER
        self.failsafe: str | None = None
        self.mode_entry_time = now
        self.landed = True
        self.maybe_landed = True
        self.ground_contact = True
        self.landed_since = now
        self.landed_state = LandedState.ON_GROUND
        self.last_offboard_sp: OffboardSetpoint | None = None
        self.last_offboard_time = -math.inf
        self.takeoff_target_z = 0.0
        self.takeoff_xy = (0.0, 0.0)
        self.takeoff_start = 0.0
        self.hold_pos = (math.nan, math.nan, math.nan)
        self.hold_yaw = math.nan
        self.reposition: tuple[float, float, float] | None = None
        self.reposition_yaw = math.nan
        self.cruise_override: float | None = None
        self.up_override: float | None = None
        self.down_override: float | None = None
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_alt_z = 0.0
        self.rtl_start_xy = (0.0, 0.0)
        self.rtl_loiter_since = 0.0
        self.land_xy = (0.0, 0.0)
        self.gcs_last_heartbeat = -math.inf
        self.gcs_seen = False
        self.gcs_lost = False
        self.battery = 1.0
        self.battery_warned = 0  # 0 none, 1 low, 2 critical, 3 emergency
        self.consumed_mah = 0.0
        self.geofence_breached = False
        self.last_reject_text = -math.inf
        self._limits_key: tuple[object, ...] = ()
        self._set_key: tuple[object, ...] = ()
        i = self.index
        ph = self.phys
        if not hasattr(self, "_booted"):
            ph.pos[i] = 0.0  # first boot at the spawn point; a reboot stays where it is
            self._booted = True
        ph.reset_vehicle(i)
        ph.armed[i] = False
        ph.land_detector.set_landed(i)
        self._task_active = False
        self._apply_setpoint()

    def text(self, severity: Severity, text: str) -> None:
        self.statustext_sink(self.sysid, int(severity), text)

    @property
    def global_position_ok(self) -> bool:
        return self.gps_ok

    @property
    def in_air(self) -> bool:
        return not self.landed

    @property
    def home_alt(self) -> float:
        """Home altitude AMSL (m); the spawn point's until a home is set."""
        return self.home.alt if self.home is not None else self.origin[2]

    def can_arm(self, mode: NavState | None = None) -> str | None:
        """None if arming is allowed in `mode` (default: the current one), else the reason."""
        mode = self.nav_state if mode is None else mode
        p = self.params
        if self.terminated:
            return "Arming denied: flight termination active, reboot required"
        if mode in _PREVENTS_ARMING:  # PX4 says why in an event; its STATUSTEXT is generic
            return "Arming denied: Resolve system health failures first"
        if mode in (
            NavState.AUTO_LOITER,
            NavState.AUTO_TAKEOFF,
            NavState.AUTO_RTL,
            NavState.AUTO_MISSION,
            NavState.AUTO_LAND,
        ):
            if not self.gps_ok:
                return "Arming denied: Resolve system health failures first"
            if self.home is None:
                return "Arming denied: Resolve system health failures first"
        if mode == NavState.OFFBOARD and not self._offboard_signal_ok():
            return "Arming denied: Resolve system health failures first"
        if mode in _NEEDS_RC:
            return "Arming denied: manual control lost"
        if p["NAV_DLL_ACT"] > 0 and not self._gcs_connected():
            return "Preflight Fail: No connection to the ground control station"
        arm_min = p["COM_ARM_BAT_MIN"]
        thr = p["BAT_CRIT_THR"] if arm_min < 0 else arm_min
        if self.battery < thr:
            return "Arming denied: battery level below the arming threshold"
        return None

    # ----------------------------------------------------------- commands
    def arm(self, forced: bool) -> Result:
        if self.armed:
            return Result.ACCEPTED
        reason = self.can_arm()
        if reason is not None:
            self.text(Severity.CRITICAL, reason)
            return Result.TEMPORARILY_REJECTED
        now = self.clock()
        self.armed = True
        self.phys.armed[self.index] = True
        self.arm_time = now
        self.takeoff_seen = False
        if self.params["COM_HOME_EN"] and self.gps_ok:
            self._set_home_here()
        self.text(Severity.INFO, "Armed by external command")
        return Result.ACCEPTED

    def disarm(self, forced: bool, reason: str = "Disarmed by external command") -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not forced and not (self.landed or self.maybe_landed):
            self.text(Severity.CRITICAL, "Disarming denied: not landed")
            return Result.TEMPORARILY_REJECTED
        self._do_disarm(reason)
        return Result.ACCEPTED

    def _do_disarm(self, reason: str) -> None:
        self.armed = False
        self.phys.armed[self.index] = False
        self.phys.thrust_on[self.index] = False
        self.text(Severity.INFO, reason)
        self.user_mode = self.mode_after_disarm  # UserModeIntention::onDisarm
        self.failsafe = None
        self.reposition = None
        self._update_nav_state()

    def set_mode(self, target: NavState) -> Result:
        """Commander's answer to a mode change request (DO_SET_MODE and friends)."""
        if self.terminated:
            self.text(
                Severity.CRITICAL, f"Switching to {MODE_NAMES[target]} is currently not available"
            )
            return Result.TEMPORARILY_REJECTED
        if self.armed:
            ok = self._mode_can_run(target)
            if not ok:
                self.text(
                    Severity.CRITICAL,
                    f"Switching to {MODE_NAMES[target]} is currently not available",
                )
                return Result.TEMPORARILY_REJECTED
        self._enter_user_mode(target)
        return Result.ACCEPTED

    def _mode_can_run(self, mode: NavState) -> bool:
        if mode == NavState.OFFBOARD:
            return self._offboard_signal_ok()
        if mode in (NavState.AUTO_LOITER, NavState.AUTO_TAKEOFF, NavState.AUTO_MISSION):
            return self.gps_ok
        if mode == NavState.AUTO_RTL:
            return self.gps_ok and self.home is not None
        # no manual control in SITL (COM_RC_IN_MODE 1, no MANUAL_CONTROL): RC modes cannot run
        return mode not in _NEEDS_RC

    def _enter_user_mode(self, mode: NavState) -> None:
        if mode not in _PREVENTS_ARMING and mode != NavState.AUTO_TAKEOFF:
            self.mode_after_disarm = mode
        self.user_mode = mode
        if mode != NavState.AUTO_LOITER:
            self.reposition = None
        self._update_nav_state(force_entry=True)

    def takeoff(self, alt_amsl: float, lat: float, lon: float) -> Result:
        if self.terminated or (self.armed and not self.gps_ok):
            self.text(Severity.CRITICAL, "Switching to Takeoff is currently not available")
            return Result.TEMPORARILY_REJECTED
        i = self.index
        z = float(self.phys.est_pos[i, 2])
        ground_alt = self._ground_alt_amsl()
        if math.isfinite(alt_amsl):
            target_z = -(alt_amsl - self.origin[2])
        else:
            alt_rel = self.params["MIS_TAKEOFF_ALT"]
            self.text(Severity.INFO, f"Using default takeoff altitude: {alt_rel:.1f} m")
            target_z = -(ground_alt - self.origin[2]) - alt_rel
        if self.in_air and target_z >= z:
            self.text(Severity.INFO, "Already higher than takeoff altitude")
            self._enter_user_mode(NavState.AUTO_LOITER)
            return Result.ACCEPTED
        xy = (float(self.phys.est_pos[i, 0]), float(self.phys.est_pos[i, 1]))
        if math.isfinite(lat) and math.isfinite(lon):
            n, e, _ = pymap3d.geodetic2ned(lat, lon, self.origin[2], *self.origin)
            xy = (float(n), float(e))
        self.takeoff_target_z = target_z
        self.takeoff_xy = xy
        self.takeoff_start = math.inf  # set when the climb actually starts
        self._enter_user_mode(NavState.AUTO_TAKEOFF)
        return Result.ACCEPTED

    def land(self) -> Result:
        r = self.set_mode(NavState.AUTO_LAND)
        if r == Result.ACCEPTED:
            self.text(Severity.INFO, "Landing at current position")
        return r

    def rtl(self) -> Result:
        r = self.set_mode(NavState.AUTO_RTL)
        if r == Result.ACCEPTED:
            self.text(Severity.INFO, "Returning to launch")
        return r

    def do_reposition(
        self, lat: float, lon: float, alt_amsl: float, yaw: float, speed: float
    ) -> Result:
        if self.terminated or not self.gps_ok:
            self.text(Severity.CRITICAL, "Switching to Hold is currently not available")
            return Result.TEMPORARILY_REJECTED
        i = self.index
        cur = self.phys.est_pos[i]
        n, e = float(cur[0]), float(cur[1])
        if math.isfinite(lat) and math.isfinite(lon):
            nn, ee, _ = pymap3d.geodetic2ned(lat, lon, self.origin[2], *self.origin)
            n, e = float(nn), float(ee)
        z = -(alt_amsl - self.origin[2]) if math.isfinite(alt_amsl) else float(cur[2])
        if math.isfinite(speed) and speed > 0:
            self.cruise_override = speed
        r = self.set_mode(NavState.AUTO_LOITER)
        if r == Result.ACCEPTED and self.in_air:
            self.reposition = (n, e, min(z, 0.0))
            self.reposition_yaw = math.radians(yaw) if math.isfinite(yaw) else math.nan
        return r

    def change_speed(self, speed_type: int, speed: float) -> Result:
        if not math.isfinite(speed):
            return Result.DENIED
        if speed_type in (0, 1):
            if speed == -1:
                self.cruise_override = None
            elif speed > 0:
                self.cruise_override = speed
        elif speed_type == 2:
            self.up_override = None if speed == -1 else (speed if speed > 0 else self.up_override)
        elif speed_type == 3:
            self.down_override = (
                None if speed == -1 else (speed if speed > 0 else self.down_override)
            )
        else:
            return Result.DENIED
        return Result.ACCEPTED

    def terminate(self) -> Result:
        if not self.armed:
            return Result.DENIED
        self.terminated = True
        self.text(Severity.CRITICAL, "Flight termination active")
        self.phys.thrust_on[self.index] = False
        self._update_nav_state()
        return Result.ACCEPTED

    def set_home(self, use_current: bool, lat: float, lon: float, alt: float) -> Result:
        if use_current:
            if not self.gps_ok:
                return Result.DENIED
            self._set_home_here()
            return Result.ACCEPTED
        if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
            return Result.DENIED
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *self.origin)
        self.home = Home(lat, lon, alt, (float(n), float(e), float(d)))
        return Result.ACCEPTED

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        """A valid setpoint: refreshes the offboard signal in any mode (PX4 behaviour)."""
        self.last_offboard_sp = sp
        self.last_offboard_time = self.clock()

    def gcs_heartbeat(self) -> None:
        self.gcs_last_heartbeat = self.clock()
        if self.gcs_lost:
            self.gcs_lost = False
            self.text(Severity.INFO, "Data link regained")
        self.gcs_seen = True

    # ------------------------------------------------------------ helpers
    def _offboard_signal_ok(self) -> bool:
        return (self.clock() - self.last_offboard_time) <= self.params["COM_OF_LOSS_T"]

    def _gcs_connected(self) -> bool:
        return (self.clock() - self.gcs_last_heartbeat) <= self.params["COM_DL_LOSS_T"]

    def _ground_alt_amsl(self) -> float:
        return self.origin[2]

    def _set_home_here(self) -> None:
        i = self.index
        n, e, d = (float(v) for v in self.phys.est_pos[i])
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, *self.origin)
        self.home = Home(float(lat), float(lon), float(alt), (n, e, d))

    def _stopping_point(self) -> tuple[float, float, float]:
        """Navigator::calculate_breaking_stop: ahead along the course by the braking distance."""
        i = self.index
        p = self.phys.est_pos[i]
        v = self.phys.est_vel[i]
        a = max(self.params["MPC_ACC_HOR"], 0.5)
        j = max(self.params["MPC_JERK_AUTO"], 0.5)
        sp = float(np.hypot(v[0], v[1]))
        dist = sp * (sp / (2.0 * a) + 0.6 * j / j)  # computeBrakingDistanceFromVelocity
        k = dist / sp if sp > 1e-3 else 0.0
        return (float(p[0] + v[0] * k), float(p[1] + v[1] * k), min(float(p[2]), 0.0))

    def _update_nav_state(self, force_entry: bool = False) -> None:
        """nav_state = user intention, unless a failsafe overrides it."""
        new = self.user_mode
        if self.terminated:
            new = NavState.TERMINATION
        elif self.failsafe == "offboard_lost":
            new = _OBL_FALLBACK.get(int(self.params["COM_OBL_RC_ACT"]), NavState.POSCTL)
        if new != self.nav_state or force_entry:
            old = self.nav_state
            self.nav_state = new
            self._on_nav_entry(old)

    def _on_nav_entry(self, old: NavState) -> None:
        now = self.clock()
        self.mode_entry_time = now
        st = self.nav_state
        self.hold_yaw = float(self.phys.yaw[self.index])
        if st == NavState.AUTO_LOITER:
            if self.reposition is None:
                self.hold_pos = self._stopping_point()
        elif st == NavState.AUTO_LAND:
            sp = self._stopping_point()
            self.land_xy = (sp[0], sp[1])
        elif st == NavState.AUTO_RTL:
            self._rtl_start()
        elif st in _NEEDS_RC or st == NavState.DESCEND:
            sp = self._stopping_point()
            self.land_xy = (sp[0], sp[1])

    def _rtl_start(self) -> None:
        i = self.index
        p = self.phys.est_pos[i]
        home = self.home.ned if self.home is not None else (0.0, 0.0, 0.0)
        self.land_xy = (home[0], home[1])
        if self.landed:
            self.rtl_phase = RtlPhase.LAND
            return
        prm = self.params
        dist = math.hypot(float(p[0]) - home[0], float(p[1]) - home[1])
        cur_alt = home[2] - float(p[2])  # height above home
        acc_rad = prm["NAV_ACC_RAD"]
        max_ret = prm["RTL_RETURN_ALT"]
        cone = prm["RTL_CONE_ANG"]
        if cone > 0:  # navigator/rtl.cpp computeReturnAltitude (rotary wing)
            ret = max_ret
            if dist <= acc_rad:
                ret = 2.0 * dist
            else:
                if dist <= prm["RTL_MIN_DIST"]:
                    half = math.radians(min(max(cone, 1.0), 89.0))
                    ret = min(dist / math.tan(half), ret)
                ret = max(ret, 2.0 * acc_rad)
            ret = min(max(ret, cur_alt), max_ret) if cur_alt <= max_ret else cur_alt
        else:
            ret = max(cur_alt, max_ret)
        self.rtl_alt_z = home[2] - ret
        self.rtl_start_xy = (float(p[0]), float(p[1]))
        self.rtl_phase = RtlPhase.CLIMB
        self.text(
            Severity.INFO,
            f"RTL: start return at {round(self.origin[2] - self.rtl_alt_z)} m "
            f"({round(ret)} m above destination)",
        )

    # ---------------------------------------------------------------- tick
    def update(self, dt: float) -> None:
        """Commander + navigator + land detector, once per physics tick."""
        i = self.index
        ph = self.phys
        if (
            not self.armed
            and self.landed
            and self.failsafe is None
            and ph.on_ground[i]
            and self.gps_ok == self.has_gps
            and not ph.thrust_on[i]
        ):
            return  # idle on the ground: nothing can change until a command arrives
        now = self.clock()
        p = self.params
        if not self.gps_ok and self.has_gps and now - self.boot_time >= self.boot_s:
            self.gps_ok = True
            if self.home is None:
                self._set_home_here()
        # motors
        spooled = (
            self.armed and not self.terminated and (now - self.arm_time >= p["COM_SPOOLUP_TIME"])
        )
        ph.thrust_on[i] = spooled
        self._land_detector(now)
        if self.armed:
            self._battery(dt)
            self._failsafes(now)
            self._auto_disarm(now)
        else:
            if self.failsafe is not None:
                self.failsafe = None
                self._update_nav_state()
        self._navigate(now, spooled)

    def _land_detector(self, now: float) -> None:
        """The physics' land detector verdict (Physics._land_detector) and its events."""
        i, ph = self.index, self.phys
        was_landed = self.landed
        self.ground_contact = bool(ph.ground_contact[i])
        self.maybe_landed = bool(ph.maybe_landed[i])
        self.landed = bool(ph.landed[i]) or not self.armed
        if self.landed and not was_landed:
            self.landed_since = now
            if self.armed:
                self.text(Severity.INFO, "Landing detected")
        if was_landed and not self.landed and self.armed:
            self.takeoff_seen = True
            self.text(Severity.INFO, "Takeoff detected")
        st = self.nav_state
        if self.landed:
            self.landed_state = LandedState.ON_GROUND
        elif st == NavState.AUTO_TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        elif (
            st == NavState.AUTO_LAND
            or st == NavState.DESCEND
            or (st == NavState.AUTO_RTL and self.rtl_phase == RtlPhase.LAND)
        ):
            self.landed_state = LandedState.LANDING
        else:
            self.landed_state = LandedState.IN_AIR

    def _auto_disarm(self, now: float) -> None:
        p = self.params
        if not self.landed:
            return
        if self.takeoff_seen:
            t = p["COM_DISARM_LAND"]
            if t > 0 and now - self.landed_since >= t:
                self._do_disarm("Disarmed by landing")
        else:
            t = p["COM_DISARM_PRFLT"]
            if t > 0 and now - self.arm_time >= t:
                self._do_disarm("Disarmed by auto preflight disarming")

    def _failsafes(self, now: float) -> None:
        p = self.params
        # offboard signal loss (mode fallback: immediate, clears when the signal returns)
        lost = (
            self.user_mode == NavState.OFFBOARD
            and now - self.last_offboard_time > p["COM_OF_LOSS_T"] + OF_LOSS_LATENCY_S
        )
        if lost and self.failsafe is None:
            act = int(p["COM_OBL_RC_ACT"])
            self.text(Severity.CRITICAL, "Failsafe activated: no offboard signal")
            if act == 6:
                self.terminate()
            elif act == 7:
                self._do_disarm("Disarmed by failsafe")
                return
            else:
                self.failsafe = "offboard_lost"
                self._update_nav_state()
        elif self.failsafe == "offboard_lost" and not lost:
            if self.user_mode == NavState.OFFBOARD and self._offboard_signal_ok():
                self.text(Severity.INFO, "Failsafe deactivated")
            self.failsafe = None
            self._update_nav_state()
        # data link (GCS) loss
        if self.gcs_seen and not self.gcs_lost and not self._gcs_connected():
            self.gcs_lost = True
            self.text(Severity.WARNING, "Connection to ground station lost")
            act = int(p["NAV_DLL_ACT"])
            if act in _DLL_ACTION and self.nav_state not in (NavState.AUTO_LAND,):
                self._enter_user_mode(_DLL_ACTION[act])
            elif act == 5:
                self.terminate()
            elif act == 6:
                self._do_disarm("Disarmed by failsafe")
                return
        # geofence
        gh, gv = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        if (gh > 0 or gv > 0) and self.home is not None:
            pos = self.phys.est_pos[self.index]
            h = self.home.ned
            breach = (gh > 0 and math.hypot(pos[0] - h[0], pos[1] - h[1]) > gh) or (
                gv > 0 and h[2] - pos[2] > gv
            )
            if breach and not self.geofence_breached:
                self.geofence_breached = True
                self.text(Severity.CRITICAL, "Geofence breached")
                act = int(p["GF_ACTION"])
                mode = {2: NavState.AUTO_LOITER, 3: NavState.AUTO_RTL, 5: NavState.AUTO_LAND}.get(
                    act
                )
                if mode is not None:
                    self._enter_user_mode(mode)
                elif act == 4:
                    self.terminate()
            elif not breach:
                self.geofence_breached = False

    def _battery(self, dt: float) -> None:
        p = self.params
        floor = p["SIM_BAT_MIN_PCT"] / 100.0
        self.battery = max(floor, self.battery - dt / max(p["SIM_BAT_DRAIN"], 1e-3))
        self.consumed_mah += 10.0 * dt / 3.6  # 10 A hover current
        lvl = 0
        if self.battery < p["BAT_EMERGEN_THR"]:
            lvl = 3
        elif self.battery < p["BAT_CRIT_THR"]:
            lvl = 2
        elif self.battery < p["BAT_LOW_THR"]:
            lvl = 1
        if lvl > self.battery_warned:
            self.battery_warned = lvl
            texts = {
                1: "Low battery level! Return advised",
                2: "Critical battery level!",
                3: "Emergency battery level! Land now!",
            }
            self.text(Severity.WARNING if lvl == 1 else Severity.CRITICAL, texts[lvl])
            act = int(p["COM_LOW_BAT_ACT"])
            if act == 2 and lvl >= 2 and self.in_air:
                self._enter_user_mode(NavState.AUTO_LAND)
            elif act == 3 and lvl == 2 and self.in_air:
                self._enter_user_mode(NavState.AUTO_RTL)
            elif act == 3 and lvl == 3 and self.in_air:
                self._enter_user_mode(NavState.AUTO_LAND)

    @property
    def system_status(self) -> int:
        """MAV_STATE as PX4's HEARTBEAT reports it."""
        if self.terminated:
            return 7
        if self.armed:
            return 5 if self.failsafe is not None or self.nav_state in _NEEDS_RC else 4
        return 3 if self.can_arm() is None else 0

    # ----------------------------------------------------------- navigator
    def _limits(self, auto: bool) -> None:
        """Controller gains and limits from the parameters (mc_pos_control, FlightTaskAuto)."""
        i, p, ph = self.index, self.params, self.phys
        key = (auto, p.version, self.cruise_override, self.up_override, self.down_override)
        if key == self._limits_key:
            return  # unchanged since the last tick
        self._limits_key = key
        ph.control.configure(i, p, auto)
        ph.task.configure(i, p, self.cruise_override, self.up_override, self.down_override)
        ph.takeoff.ramp_t[i] = p["MPC_TKO_RAMP_T"]
        ph.land_detector.configure(i, p)
        ph.yawrate_auto[i] = math.radians(p["MPC_YAWRAUTO_MAX"])
        ph.yaw_p[i] = p["MC_YAW_P"]
        ph.yawrate_max[i] = math.radians(p["MC_YAWRATE_MAX"])

    def _set(
        self,
        pos: tuple[float, float, float] = (math.nan,) * 3,
        vel: tuple[float, float, float] = (math.nan,) * 3,
        acc: tuple[float, float, float] = (math.nan,) * 3,
        yaw: float = math.nan,
        yawrate: float = math.nan,
        idle: bool = False,
    ) -> None:
        """A trajectory setpoint straight to the position controller (offboard, descend)."""
        key = (pos, vel, acc, yaw, yawrate, idle)
        i, ph = self.index, self.phys
        ph.auto[i] = False
        self._task_active = False
        if key == self._set_key:  # identical objects compare equal, NaN included
            return
        self._set_key = key
        ph.sp_pos[i] = pos
        ph.sp_vel[i] = vel
        ph.sp_acc[i] = acc
        ph.sp_yaw[i] = yaw
        ph.sp_yawrate[i] = yawrate
        ph.idle[i] = idle

    def _goto(
        self,
        target: tuple[float, float, float],
        yaw: float = math.nan,
        ff_vz: float = 0.0,
        takeoff: bool = False,
    ) -> None:
        """FlightTaskAuto toward `target` (NaN z: descend at ff_vz), smoothed in physics."""
        i, ph = self.index, self.phys
        if not self._task_active:
            ph.start_task(i, on_ground=self.landed)
            self._task_active = True
            self._set_key = ()
        ph.auto[i] = True
        ph.idle[i] = False
        ph.target[i] = target
        ph.ff_vz[i] = ff_vz
        ph.takeoff_task[i] = takeoff
        ph.sp_yaw[i] = yaw
        ph.sp_yawrate[i] = math.nan

    def _apply_setpoint(self) -> None:
        self._set(idle=True)  # on the ground or motors off: no thrust

    def _height(self) -> float:
        """Height above the ground under the vehicle (SIH's range sensor: the truth)."""
        return -float(self.phys.pos[self.index, 2])

    def _land_speed(self) -> float:
        """FlightTaskAuto::_prepareLandSetpoints: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, down to
        MPC_LAND_SPEED at MPC_LAND_ALT2, MPC_LAND_CRWL below MPC_LAND_ALT3 (range sensor)."""
        p = self.params
        h = self._height()
        a1, a2 = max(p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]), p["MPC_LAND_ALT2"]
        v_slow = min(p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"])
        v_fast = self.down_override or p["MPC_Z_VEL_MAX_DN"]
        if h <= p["MPC_LAND_ALT3"]:
            return p["MPC_LAND_CRWL"]
        if h >= a1:
            return v_fast
        if h <= a2 or a1 <= a2:
            return v_slow
        return v_slow + (v_fast - v_slow) * (h - a2) / (a1 - a2)

    def _heading_to(self, target: tuple[float, float] | tuple[float, float, float]) -> float:
        """MPC_YAW_MODE 0: face the target while farther than NAV_ACC_RAD, else keep yaw."""
        i, ph = self.index, self.phys
        dn = target[0] - float(ph.est_pos[i, 0])
        de = target[1] - float(ph.est_pos[i, 1])
        if math.hypot(dn, de) > max(self.params["NAV_ACC_RAD"], 2.0):
            self.hold_yaw = math.atan2(de, dn)
        return self.hold_yaw

    def _navigate(self, now: float, spooled: bool) -> None:
        st = self.nav_state
        i, ph = self.index, self.phys
        if not self.armed or st == NavState.TERMINATION:
            self._apply_setpoint()
            return
        if st == NavState.OFFBOARD:
            self._limits(auto=False)
            sp = self.last_offboard_sp
            if sp is None:
                self._set(vel=(0.0, 0.0, 0.0))
            else:
                self._set(sp.pos, sp.vel, sp.acc, sp.yaw, sp.yawrate)
            return
        if st == NavState.DESCEND or st in _NEEDS_RC:
            # FlightTaskDescend (no RC in SITL): descend at MPC_LAND_SPEED, no position hold
            self._limits(auto=False)
            if self.landed:
                self._apply_setpoint()
            else:
                self._set(vel=(0.0, 0.0, self.params["MPC_LAND_SPEED"]), yaw=self.hold_yaw)
            return
        self._limits(auto=True)
        if st == NavState.AUTO_TAKEOFF:
            target = (self.takeoff_xy[0], self.takeoff_xy[1], self.takeoff_target_z)
            self._goto(
                target, yaw=self.hold_yaw, takeoff=self._height() < self.params["MPC_LAND_ALT1"]
            )
            if float(ph.est_pos[i, 2]) <= self.takeoff_target_z + self.params["NAV_MC_ALT_RAD"]:
                self.hold_pos = target
                self.user_mode = NavState.AUTO_LOITER
                self.nav_state = NavState.AUTO_LOITER
                self.mode_entry_time = now
            return
        if st == NavState.AUTO_LOITER:
            if self.landed:
                self._apply_setpoint()
            elif self.reposition is not None:
                yaw = self.reposition_yaw
                if math.isnan(yaw):
                    yaw = self._heading_to(self.reposition)
                self._goto(self.reposition, yaw=yaw)
            else:
                self._goto(self.hold_pos, yaw=self.hold_yaw)
            return
        if st == NavState.AUTO_LAND:
            if self.landed:
                self._apply_setpoint()
                return
            self._goto(
                (self.land_xy[0], self.land_xy[1], math.nan),
                yaw=self.hold_yaw,
                ff_vz=self._land_speed(),
            )
            return
        if st == NavState.AUTO_RTL:
            self._rtl(now)
            return
        self._goto(self._stopping_point(), yaw=self.hold_yaw)

    def _rtl(self, now: float) -> None:
        """RTL (rotary wing): climb, return at cruise speed facing home, descend, land."""
        i, ph, p = self.index, self.phys, self.params
        home = self.home.ned if self.home is not None else (0.0, 0.0, 0.0)
        pos = ph.est_pos[i]
        if self.rtl_phase == RtlPhase.CLIMB:
            self._goto(
                (self.rtl_start_xy[0], self.rtl_start_xy[1], self.rtl_alt_z), yaw=self.hold_yaw
            )
            if float(pos[2]) <= self.rtl_alt_z + p["NAV_MC_ALT_RAD"]:
                self.rtl_phase = RtlPhase.RETURN
        if self.rtl_phase == RtlPhase.RETURN:
            target = (home[0], home[1], self.rtl_alt_z)
            self._goto(target, yaw=self._heading_to(target))
            if math.hypot(home[0] - float(pos[0]), home[1] - float(pos[1])) < p["NAV_ACC_RAD"]:
                delay = p["RTL_LAND_DELAY"]
                self.rtl_phase = RtlPhase.LAND if delay == 0 else RtlPhase.DESCEND
                self.text(Severity.INFO, "RTL: land at destination")
        if self.rtl_phase == RtlPhase.DESCEND:
            z = max(self.rtl_alt_z, home[2] - p["RTL_DESCEND_ALT"])
            self._goto((home[0], home[1], z), yaw=self.hold_yaw)
            if float(pos[2]) >= z - p["NAV_MC_ALT_RAD"]:
                self.rtl_phase = RtlPhase.LOITER
                self.rtl_loiter_since = now
        if self.rtl_phase == RtlPhase.LOITER:
            z = max(self.rtl_alt_z, home[2] - p["RTL_DESCEND_ALT"])
            self._goto((home[0], home[1], z), yaw=self.hold_yaw)
            delay = p["RTL_LAND_DELAY"]
            if delay >= 0 and now - self.rtl_loiter_since >= delay:
                self.rtl_phase = RtlPhase.LAND
        if self.rtl_phase == RtlPhase.LAND:
            if self.landed:
                self._apply_setpoint()
            else:
                self._goto(
                    (home[0], home[1], math.nan), yaw=self.hold_yaw, ff_vz=self._land_speed()
                )
