"""One simulated PX4 vehicle's commander: arming, modes, failsafe handling, land detector events.

The logic is one explicit state machine with PX4's names so that a PX4 reader recognises it:
`user_mode` is commander's user intention, `nav_state` what actually runs (the intention, or a
failsafe fallback while a failsafe condition holds), `landed_state` comes from the land detector.
Which failsafe does what is sitl/failsafe.py, the battery sitl/battery.py; where the vehicle flies
in each nav state is the navigator's (sitl/navigator.py), which writes the shared vectorised
Physics arrays at this vehicle's index. Behaviour follows PX4 v1.16 (docs/sitl.md lists the
differences).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import pymap3d

from sitl import battery, failsafe
from sitl.estimator import FIX_AFTER_S, PREFLIGHT_SETTLE_S
from sitl.failsafe import Action, Kill
from sitl.modes import MANUAL_INPUT_STATES, MODE_NAMES, LandedState, NavState
from sitl.navigator import Navigator, OffboardSetpoint, RtlPhase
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


# modes that need manual control (sticks); in SITL without RC PX4 descends in them
_NEEDS_RC = MANUAL_INPUT_STATES
# modes PX4 never arms in (mode_requirements.cpp: mode_req_prevent_arming)
_PREVENTS_ARMING = frozenset(
    {NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.DESCEND, NavState.TERMINATION}
)

OF_LOSS_LATENCY_S = 0.05  # commander/failsafe update latency seen on PX4


class _TickParams(NamedTuple):
    """What the commander reads every armed tick, taken from the parameters when one changes."""

    version: int  # ParamStore.version it was taken at
    spoolup_s: float  # COM_SPOOLUP_TIME
    of_loss_s: float  # COM_OF_LOSS_T + the commander's latency
    dl_loss_s: float  # COM_DL_LOSS_T
    geofence: bool
    battery: battery.Drain

    @classmethod
    def of(cls, p: ParamStore) -> _TickParams:
        return cls(
            p.version,
            p["COM_SPOOLUP_TIME"],
            p["COM_OF_LOSS_T"] + OF_LOSS_LATENCY_S,
            p["COM_DL_LOSS_T"],
            failsafe.geofence_enabled(p),
            battery.Drain.of(p),
        )


@dataclass(frozen=True)
class Home:
    lat: float
    lon: float
    alt: float  # AMSL, m
    ned: tuple[float, float, float]  # in this vehicle's local frame


class Vehicle:
    """The commander of vehicle `index` (MAVLink system id index+1) and its navigator."""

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
        self.nav = Navigator(index, phys, params, origin, lambda t: self.text(Severity.INFO, t))
        self._tp = _TickParams.of(params)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Boot state (also used by PREFLIGHT_REBOOT_SHUTDOWN)."""
        now = self.clock()
        self.boot_time = now
        self.gps_ok = False
        self.gps_ok_since = math.inf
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
        self.gcs_last_heartbeat = -math.inf
        self.gcs_seen = False
        self.gcs_lost = False
        self.battery = 1.0
        self.battery_warned = 0  # 0 none, 1 low, 2 critical, 3 emergency
        self.consumed_mah = 0.0
        self.geofence_breached = False
        # A failsafe action waiting out COM_FAIL_ACT_T in Hold: (action, due at), or None.
        self.delayed_action: tuple[NavState, float] | None = None
        self.last_reject_text = -math.inf
        i = self.index
        ph = self.phys
        if not hasattr(self, "_booted"):
            ph.pos[i] = 0.0  # first boot at the spawn point; a reboot stays where it is
            self._booted = True
        ph.reset_vehicle(i)
        ph.armed[i] = False
        ph.land_detector.set_landed(i)
        self.nav.reset()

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
        if self.has_gps and self.clock() - self.gps_ok_since < PREFLIGHT_SETTLE_S:
            return "Arming denied: Resolve system health failures first"  # checks settling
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
        self.nav.reposition = None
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
        """The operator's (or a failsafe's) mode: a delayed failsafe action is dropped, as PX4
        takes a mode change during its COM_FAIL_ACT_T hold for an operator taking over."""
        self.delayed_action = None
        if mode not in _PREVENTS_ARMING and mode != NavState.AUTO_TAKEOFF:
            self.mode_after_disarm = mode
        self.user_mode = mode
        if mode != NavState.AUTO_LOITER:
            self.nav.reposition = None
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
        self.nav.takeoff_target_z = target_z
        self.nav.takeoff_xy = xy
        self.nav.takeoff_start = math.inf  # set when the climb actually starts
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
            self.nav.cruise_override = speed
        r = self.set_mode(NavState.AUTO_LOITER)
        if r == Result.ACCEPTED and self.in_air:
            self.nav.reposition = (n, e, min(z, 0.0))
            self.nav.reposition_yaw = math.radians(yaw) if math.isfinite(yaw) else math.nan
        return r

    def change_speed(self, speed_type: int, speed: float) -> Result:
        """DO_CHANGE_SPEED: the navigator's cruise, climb or descent speed."""
        return Result.ACCEPTED if self.nav.change_speed(speed_type, speed) else Result.DENIED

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
        return (self.clock() - self.gcs_last_heartbeat) <= self._tick_params().dl_loss_s

    def _tick_params(self) -> _TickParams:
        """The per-tick parameters, taken again after a parameter changed."""
        tp = self._tp
        if tp.version != self.params.version:
            tp = self._tp = _TickParams.of(self.params)
        return tp

    def _ground_alt_amsl(self) -> float:
        """What MIS_TAKEOFF_ALT is counted from: PX4's home altitude, i.e. the estimate where
        the vehicle armed (not the true ground: the estimate may read a few dm off)."""
        return self.home.alt if self.home is not None else self.origin[2]

    def _set_home_here(self) -> None:
        i = self.index
        n, e, d = (float(v) for v in self.phys.est_pos[i])
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, *self.origin)
        self.home = Home(float(lat), float(lon), float(alt), (n, e, d))

    def _update_nav_state(self, force_entry: bool = False) -> None:
        """nav_state = user intention, unless a failsafe overrides it."""
        new = self.user_mode
        if self.terminated:
            new = NavState.TERMINATION
        elif self.failsafe == "offboard_lost":
            new = failsafe.offboard_fallback(self.params)
        if new != self.nav_state or force_entry:
            old = self.nav_state
            self.nav_state = new
            self._on_nav_entry(old)

    def _on_nav_entry(self, old: NavState) -> None:
        self.mode_entry_time = self.clock()
        self.nav.enter(self.nav_state, self.landed, self._home_ned())

    def _home_ned(self) -> tuple[float, float, float] | None:
        return self.home.ned if self.home is not None else None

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
        tp = self._tick_params()
        if not self.gps_ok and self.has_gps and now - self.boot_time >= self.boot_s:
            self.gps_ok = True
            self.gps_ok_since = now
            if self.home is None:
                self._set_home_here()
        # motors
        spooled = self.armed and not self.terminated and (now - self.arm_time >= tp.spoolup_s)
        ph.thrust_on[i] = spooled
        self._land_detector(now)
        if self.armed:
            self._battery(dt, tp.battery)
            self._failsafes(now, tp)
            self._auto_disarm(now)
        else:
            self.delayed_action = None
            if self.failsafe is not None:
                self.failsafe = None
                self._update_nav_state()
        st = self.nav_state
        sp = self.last_offboard_sp
        if self.nav.step(st, now, self.armed, self.landed, self._home_ned(), sp):
            self.user_mode = NavState.AUTO_LOITER  # takeoff done: Hold
            self.nav_state = NavState.AUTO_LOITER
            self.mode_entry_time = now

    def _land_detector(self, now: float) -> None:
        """The physics' land detector verdict (Physics._land_detector) and its events."""
        i, ph = self.index, self.phys
        was_landed = self.landed
        self.ground_contact = ph.ground_contact.item(i)  # .item: a bool, not a numpy scalar
        self.maybe_landed = ph.maybe_landed.item(i)
        self.landed = ph.landed.item(i) or not self.armed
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
            or (st == NavState.AUTO_RTL and self.nav.rtl_phase == RtlPhase.LAND)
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

    def _failsafes(self, now: float, tp: _TickParams) -> None:
        p = self.params
        # offboard signal loss (mode fallback: immediate, clears when the signal returns)
        lost = self.user_mode == NavState.OFFBOARD and now - self.last_offboard_time > tp.of_loss_s
        if lost and self.failsafe is None:
            self.text(Severity.CRITICAL, "Failsafe activated: no offboard signal")
            self.failsafe = "offboard_lost"  # once: a terminated vehicle stays armed
            kill = failsafe.offboard_loss_kill(p)
            if kill is not None:
                if self._react(kill, now):
                    return
            else:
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
            act = failsafe.data_link_loss_action(p)
            landing = isinstance(act, NavState) and self.nav_state == NavState.AUTO_LAND
            if not landing and self._react(act, now, delayed=True):
                return
        # geofence
        if tp.geofence and self.home is not None:
            breach = failsafe.geofence_breached(self.phys.est_pos[self.index], self.home.ned, p)
            if breach and not self.geofence_breached:
                self.geofence_breached = True
                self.text(Severity.CRITICAL, "Geofence: exceeding maximum distance to Home")
                self._react(failsafe.geofence_action(p), now, delayed=True)
            elif not breach:
                self.geofence_breached = False
        # a delayed action whose hold is over
        if self.delayed_action is not None and now >= self.delayed_action[1]:
            self.text(Severity.CRITICAL, "Failsafe activated")
            self._enter_user_mode(self.delayed_action[0])

    def _react(self, action: Action, now: float, delayed: bool = False) -> bool:
        """Carry a failsafe action out; True if it disarmed the vehicle.

        `delayed`: a mode action in the air first holds for COM_FAIL_ACT_T, as PX4 v1.16 did
        for a geofence Land, a critical battery's Land and a data link loss's Return ("entering
        Hold for 5 seconds", the action 5.0 s later; a mode command in between cancelled the
        geofence's). A vehicle already in Hold stays where it holds."""
        if action is Kill.TERMINATE:
            self.terminate()
        elif action is Kill.DISARM:
            self._do_disarm("Disarmed by failsafe")
            return True
        elif action is not None:
            delay = self.params["COM_FAIL_ACT_T"]
            if delayed and delay > 0 and self.in_air and action != NavState.AUTO_LOITER:
                self.text(
                    Severity.CRITICAL, f"Failsafe activated: entering Hold for {delay:g} seconds"
                )
                if not (self.user_mode == self.nav_state == NavState.AUTO_LOITER):
                    self._enter_user_mode(NavState.AUTO_LOITER)  # (in Hold: keeps its point)
                self.delayed_action = (action, now + delay)
            else:
                self._enter_user_mode(action)
        return False

    def _battery(self, dt: float, drain: battery.Drain) -> None:
        p = self.params
        self.battery = battery.drained(self.battery, dt, drain)
        self.consumed_mah += battery.consumed_mah(dt)
        lvl = battery.warning_level(self.battery, drain)
        if lvl > self.battery_warned:
            self.battery_warned = lvl
            said = battery.WARNING_TEXTS.get(lvl)
            if said is not None:
                self.text(Severity.EMERGENCY, said)
            mode = failsafe.battery_action(lvl, p)
            if mode is not None and self.in_air:
                pending = self.delayed_action
                if pending is not None:  # a stronger action in the same hold keeps its end
                    self.delayed_action = (mode, pending[1])
                else:
                    self._react(mode, self.clock(), delayed=True)

    @property
    def system_status(self) -> int:
        """MAV_STATE as PX4's HEARTBEAT reports it."""
        if self.terminated:
            return 7
        if self.armed:
            return 5 if self.failsafe is not None or self.nav_state in _NEEDS_RC else 4
        return 3 if self.can_arm() is None else 0
