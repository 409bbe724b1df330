"""Where one vehicle flies in each nav state: PX4's navigator and FlightTaskAuto's targets.

The commander (sitl/vehicle.py) decides the nav state; the navigator turns it into a target for
the vectorised physics at the vehicle's index: a FlightTaskAuto goal (takeoff, Hold and
reposition, land, RTL's phases), smoothed there by sitl/trajectory.py, or a trajectory setpoint
straight to the position controller (offboard, descend). DO_CHANGE_SPEED overrides live here
too, as in PX4's navigator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from sitl.modes import MANUAL_INPUT_STATES, NavState
from sitl.params import ParamLookup, ParamStore
from sitl.physics import Physics

NAN3 = (math.nan, math.nan, math.nan)


@dataclass
class OffboardSetpoint:
    """Latest SET_POSITION_TARGET_* content in local NED, NaN = not controlled."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yawrate: float


class RtlPhase(IntEnum):
    CLIMB = 0
    RETURN = 1
    DESCEND = 2
    LOITER = 3
    LAND = 4


def stopping_point(
    pos: Sequence[float], vel: Sequence[float], params: ParamLookup
) -> tuple[float, float, float]:
    """Navigator::calculate_breaking_stop: ahead along the course by the braking distance."""
    a = max(params["MPC_ACC_HOR"], 0.5)
    j = max(params["MPC_JERK_AUTO"], 0.5)
    sp = float(np.hypot(vel[0], vel[1]))
    dist = sp * (sp / (2.0 * a) + 0.6 * j / j)  # computeBrakingDistanceFromVelocity
    k = dist / sp if sp > 1e-3 else 0.0
    return (float(pos[0] + vel[0] * k), float(pos[1] + vel[1] * k), min(float(pos[2]), 0.0))


def land_speed(
    height: float, range_m: float | None, params: ParamLookup, down_override: float | None
) -> float:
    """FlightTaskAuto::_prepareLandSetpoints: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, down to
    MPC_LAND_SPEED at MPC_LAND_ALT2 (height: the range sensor's distance where it is valid,
    else the height estimate above home), MPC_LAND_CRWL where a valid range (range_m, None
    while invalid) is within MPC_LAND_ALT3."""
    p = params
    h = height
    a1, a2 = max(p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]), p["MPC_LAND_ALT2"]
    v_slow = min(p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"])
    v_fast = down_override or p["MPC_Z_VEL_MAX_DN"]
    if range_m is not None and range_m <= p["MPC_LAND_ALT3"]:
        return p["MPC_LAND_CRWL"]
    if h >= a1:
        return v_fast
    if h <= a2 or a1 <= a2:
        return v_slow
    return v_slow + (v_fast - v_slow) * (h - a2) / (a1 - a2)


def rtl_return_altitude(dist: float, cur_alt: float, params: ParamLookup) -> float:
    """navigator/rtl.cpp computeReturnAltitude (rotary wing): height above home to return at.

    dist: horizontal distance to home (m); cur_alt: the current height above home (m).
    """
    acc_rad = params["NAV_ACC_RAD"]
    max_ret = params["RTL_RETURN_ALT"]
    cone = params["RTL_CONE_ANG"]
    if not cone > 0:
        return max(cur_alt, max_ret)
    ret = max_ret
    if dist <= acc_rad:
        ret = 2.0 * dist
    else:
        if dist <= params["RTL_MIN_DIST"]:
            half = math.radians(min(max(cone, 1.0), 89.0))
            ret = min(dist / math.tan(half), ret)
        ret = max(ret, 2.0 * acc_rad)
    return min(max(ret, cur_alt), max_ret) if cur_alt <= max_ret else cur_alt


class Navigator:
    """The targets of vehicle `index` (writes its row of the Physics setpoint arrays)."""

    def __init__(
        self,
        index: int,
        phys: Physics,
        params: ParamStore,
        origin: tuple[float, float, float],
        info: Callable[[str], None],
    ) -> None:
        self.index = index
        self.phys = phys
        self.params = params
        self.origin = origin  # (lat, lon, alt AMSL) of the local NED origin
        self.info = info  # an INFO STATUSTEXT of this vehicle
        self.reset()

    def reset(self) -> None:
        """Boot state: no targets, motors idle."""
        self.takeoff_target_z = 0.0
        self.takeoff_xy = (0.0, 0.0)
        self.takeoff_start = 0.0
        self.hold_pos = NAN3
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
        self._limits_key: tuple[object, ...] = ()
        self._set_key: tuple[object, ...] = ()
        self._task_active = False
        self.idle()

    # ------------------------------------------------------------- commands
    def change_speed(self, speed_type: int, speed: float) -> bool:
        """DO_CHANGE_SPEED (-1 = back to the parameter); False if the command is refused."""
        if not math.isfinite(speed):
            return False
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
            return False
        return True

    # ----------------------------------------------------------- mode entry
    def enter(
        self, st: NavState, landed: bool, home_ned: tuple[float, float, float] | None
    ) -> None:
        """A nav state starts: where Hold holds, where Land lands, RTL's return altitude."""
        self.hold_yaw = float(self.phys.yaw[self.index])
        if st == NavState.AUTO_LOITER:
            if self.reposition is None:
                self.hold_pos = self._stopping_point()
        elif st == NavState.AUTO_RTL:
            self._rtl_start(landed, home_ned)
        elif st == NavState.AUTO_LAND or st in MANUAL_INPUT_STATES or st == NavState.DESCEND:
            sp = self._stopping_point()
            self.land_xy = (sp[0], sp[1])

    def _stopping_point(self) -> tuple[float, float, float]:
        i = self.index
        return stopping_point(self.phys.est_pos[i], self.phys.est_vel[i], self.params)

    def _rtl_start(self, landed: bool, home_ned: tuple[float, float, float] | None) -> None:
        p = self.phys.est_pos[self.index]
        home = home_ned if home_ned is not None else (0.0, 0.0, 0.0)
        self.land_xy = (home[0], home[1])
        if landed:
            self.rtl_phase = RtlPhase.LAND
            return
        dist = math.hypot(float(p[0]) - home[0], float(p[1]) - home[1])
        cur_alt = home[2] - float(p[2])  # height above home
        ret = rtl_return_altitude(dist, cur_alt, self.params)
        self.rtl_alt_z = home[2] - ret
        self.rtl_start_xy = (float(p[0]), float(p[1]))
        self.rtl_phase = RtlPhase.CLIMB
        self.info(
            f"RTL: start return at {round(self.origin[2] - self.rtl_alt_z)} m "
            f"({round(ret)} m above destination)"
        )

    # ------------------------------------------------------------------ tick
    def step(
        self,
        st: NavState,
        now: float,
        armed: bool,
        landed: bool,
        home_ned: tuple[float, float, float] | None,
        offboard: OffboardSetpoint | None,
    ) -> bool:
        """This tick's target in nav state `st`; True when a takeoff reached its altitude."""
        i, ph = self.index, self.phys
        if not armed or st == NavState.TERMINATION:
            self.idle()
            return False
        if st == NavState.OFFBOARD:
            self._limits(auto=False)
            if offboard is None:
                self.direct(vel=(0.0, 0.0, 0.0))
            else:
                self.direct(
                    offboard.pos, offboard.vel, offboard.acc, offboard.yaw, offboard.yawrate
                )
            return False
        if st == NavState.DESCEND or st in MANUAL_INPUT_STATES:
            # FlightTaskDescend (no RC in SITL): descend at MPC_LAND_SPEED, no position hold
            self._limits(auto=False)
            if landed:
                self.idle()
            else:
                self.direct(vel=(0.0, 0.0, self.params["MPC_LAND_SPEED"]), yaw=self.hold_yaw)
            return False
        self._limits(auto=True)
        if st == NavState.AUTO_TAKEOFF:
            target = (self.takeoff_xy[0], self.takeoff_xy[1], self.takeoff_target_z)
            self._goto(
                target,
                yaw=self.hold_yaw,
                on_ground=landed,
                takeoff=self._height() < self.params["MPC_LAND_ALT1"],
            )
            if float(ph.est_pos[i, 2]) <= self.takeoff_target_z + self.params["NAV_MC_ALT_RAD"]:
                self.hold_pos = target
                return True
            return False
        if st == NavState.AUTO_LOITER:
            if landed:
                self.idle()
            elif self.reposition is not None:
                yaw = self.reposition_yaw
                if math.isnan(yaw):
                    yaw = self._heading_to(self.reposition)
                self._goto(self.reposition, yaw=yaw, on_ground=landed)
            else:
                self._goto(self.hold_pos, yaw=self.hold_yaw, on_ground=landed)
        elif st == NavState.AUTO_LAND:
            self._land((self.land_xy[0], self.land_xy[1]), landed, home_ned)
        elif st == NavState.AUTO_RTL:
            self._rtl(now, landed, home_ned)
        else:
            self._goto(self._stopping_point(), yaw=self.hold_yaw, on_ground=landed)
        return False

    def _land(
        self, xy: tuple[float, float], landed: bool, home_ned: tuple[float, float, float] | None
    ) -> None:
        """Descend at the land speed over xy (on the ground: motors idle)."""
        if landed:
            self.idle()
        else:
            home_z = home_ned[2] if home_ned is not None else None
            rng = self._range()
            self._goto(
                (xy[0], xy[1], math.nan),
                yaw=self.hold_yaw,
                on_ground=landed,
                ff_vz=land_speed(
                    self._dist_to_ground(rng, home_z), rng, self.params, self.down_override
                ),
            )

    def _rtl(self, now: float, landed: bool, home_ned: tuple[float, float, float] | None) -> None:
        """RTL (rotary wing): climb, return at cruise speed facing home, descend, land."""
        i, ph, p = self.index, self.phys, self.params
        home = home_ned if home_ned is not None else (0.0, 0.0, 0.0)
        pos = ph.est_pos[i]
        if self.rtl_phase == RtlPhase.CLIMB:
            self._goto(
                (self.rtl_start_xy[0], self.rtl_start_xy[1], self.rtl_alt_z),
                yaw=self.hold_yaw,
                on_ground=landed,
            )
            if float(pos[2]) <= self.rtl_alt_z + p["NAV_MC_ALT_RAD"]:
                self.rtl_phase = RtlPhase.RETURN
        if self.rtl_phase == RtlPhase.RETURN:
            target = (home[0], home[1], self.rtl_alt_z)
            self._goto(target, yaw=self._heading_to(target), on_ground=landed)
            if math.hypot(home[0] - float(pos[0]), home[1] - float(pos[1])) < p["NAV_ACC_RAD"]:
                delay = p["RTL_LAND_DELAY"]
                self.rtl_phase = RtlPhase.LAND if delay == 0 else RtlPhase.DESCEND
                self.info("RTL: land at destination")
        if self.rtl_phase in (RtlPhase.DESCEND, RtlPhase.LOITER):
            z = max(self.rtl_alt_z, home[2] - p["RTL_DESCEND_ALT"])
            self._goto((home[0], home[1], z), yaw=self.hold_yaw, on_ground=landed)
            if self.rtl_phase == RtlPhase.DESCEND and float(pos[2]) >= z - p["NAV_MC_ALT_RAD"]:
                self.rtl_phase = RtlPhase.LOITER
                self.rtl_loiter_since = now
        if self.rtl_phase == RtlPhase.LOITER:
            delay = p["RTL_LAND_DELAY"]
            if delay >= 0 and now - self.rtl_loiter_since >= delay:
                self.rtl_phase = RtlPhase.LAND
        if self.rtl_phase == RtlPhase.LAND:
            self._land((home[0], home[1]), landed, home_ned)

    def _height(self) -> float:
        """Height above the ground under the vehicle (SIH's range sensor: the truth)."""
        return -float(self.phys.pos[self.index, 2])

    def _range(self) -> float | None:
        """The range sensor's distance as EKF2 has it (dist_bottom), None while invalid."""
        return self._height() if self.phys.range_valid.item(self.index) else None

    def _dist_to_ground(self, rng: float | None, home_z: float | None) -> float:
        """FlightTask::_evaluateDistanceToGround: the valid range `rng`, else the height
        estimate above home (else above the local origin)."""
        if rng is not None:
            return rng
        z = float(self.phys.est_pos[self.index, 2])
        return -(z - home_z) if home_z is not None else -z

    def _heading_to(self, target: tuple[float, float] | tuple[float, float, float]) -> float:
        """MPC_YAW_MODE 0: face the target while farther than NAV_ACC_RAD, else keep yaw."""
        i, ph = self.index, self.phys
        dn = target[0] - float(ph.est_pos[i, 0])
        de = target[1] - float(ph.est_pos[i, 1])
        if math.hypot(dn, de) > max(self.params["NAV_ACC_RAD"], 2.0):
            self.hold_yaw = math.atan2(de, dn)
        return self.hold_yaw

    # ------------------------------------------------------ physics setpoints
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

    def idle(self) -> None:
        """On the ground or motors off: no thrust."""
        self.direct(idle=True)

    def direct(
        self,
        pos: tuple[float, float, float] = NAN3,
        vel: tuple[float, float, float] = NAN3,
        acc: tuple[float, float, float] = NAN3,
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
        yaw: float,
        on_ground: bool,
        ff_vz: float = 0.0,
        takeoff: bool = False,
    ) -> None:
        """FlightTaskAuto toward `target` (NaN z: descend at ff_vz), smoothed in physics."""
        i, ph = self.index, self.phys
        if not self._task_active:
            ph.start_task(i, on_ground=on_ground)
            self._task_active = True
            self._set_key = ()
        ph.auto[i] = True
        ph.idle[i] = False
        ph.target[i] = target
        ph.ff_vz[i] = ff_vz
        ph.takeoff_task[i] = takeoff
        ph.sp_yaw[i] = yaw
        ph.sp_yawrate[i] = math.nan
