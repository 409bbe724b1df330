"""Commander, navigator, land detector, position control and physics, in simulated time.

World.tick() advances simulated time by one step, so these flights run much faster than real
time and are deterministic (seeded). The ranges checked are those measured on real PX4 v1.16
SITL (SIH quadrotor, default parameters) with bench/fidelity.py and listed in docs/sitl.md.
Tests about the controller's shape or geometry fly with `ideal=True` (estimate = truth); the
estimator itself has its own tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pymap3d
import pytest
from scipy.signal import welch

from duss.stack import world_ports
from sitl import LandedState, NavState, World, WorldConfig, layout_positions
from sitl.estimator import PX4_SIH_ESTIMATOR
from sitl.vehicle import OffboardSetpoint, Result

NAN3 = (math.nan, math.nan, math.nan)


@pytest.fixture
def make_world(ports: Any) -> Iterator[Callable[..., World]]:
    worlds: list[World] = []

    def _make(count: int = 1, **kw: Any) -> World:
        w = World(
            WorldConfig(
                count=count,
                **world_ports(ports),
                gcs_link=False,
                **kw,
            )
        )
        worlds.append(w)
        return w

    yield _make
    for w in worlds:
        w.close()


def run(
    w: World,
    seconds: float,
    each: Callable[[], Any] | None = None,
    until: Callable[[], bool] | None = None,
) -> float:
    """Tick for `seconds` of simulated time (or until `until()`); returns the time spent."""
    t0 = w.sim_time
    for _ in range(round(seconds / w.dt)):
        if each is not None:
            each()
        w.tick()
        if until is not None and until():
            break
    return w.sim_time - t0


def vel_sp(n: float, e: float, d: float, yaw: float = math.nan) -> OffboardSetpoint:
    return OffboardSetpoint(NAN3, (n, e, d), NAN3, yaw, math.nan)


def boot(w: World) -> float:
    """Until every vehicle can arm: its estimate is valid 3.0 s from start and the arming
    checks pass 1.7 s later, as on PX4 SITL (measured)."""
    return run(
        w,
        10.0,
        until=lambda: all(v.gps_ok and v.can_arm() is None for v in w.vehicles if v.has_gps),
    )


def statustexts(v: Any) -> list[str]:
    """The vehicle's STATUSTEXTs from now on, in order (its sink is replaced)."""
    said: list[str] = []
    v.statustext_sink = lambda _sysid, _severity, text: said.append(text)
    return said


def airborne(w: World, alt: float = 2.5) -> Any:
    v = w.vehicles[0]
    boot(w)
    v.params["MIS_TAKEOFF_ALT"] = alt
    assert v.arm(False) == Result.ACCEPTED
    assert v.takeoff(math.nan, math.nan, math.nan) == Result.ACCEPTED
    run(w, 30, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    run(w, 3)
    return v


def offboard(
    w: World, v: Any, sp: OffboardSetpoint, seconds: float, each: Callable[[], Any] | None = None
) -> None:
    """Stream `sp` at MAVSDK's 20 Hz for `seconds` (entering OFFBOARD first if needed)."""
    k = 0

    def feed() -> None:
        nonlocal k
        if k % 5 == 0:
            v.offboard_setpoint(sp)
        k += 1
        if each is not None:
            each()

    if v.nav_state != NavState.OFFBOARD:
        run(w, 0.3, each=feed)
        assert v.set_mode(NavState.OFFBOARD) == Result.ACCEPTED
    run(w, seconds, each=feed)


def test_boot_takes_the_estimators_time(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = w.vehicles[0]
    run(w, 2.9)
    assert not v.gps_ok and v.can_arm() is not None
    t = 2.9 + run(w, 10.0, until=lambda: v.gps_ok)
    # PX4 v1.16 SITL: GLOBAL_POSITION_INT 3.4-3.9 s after its launcher starts (bench/fidelity.py),
    # our simulator is up ~1 s after its own: the estimate is valid 3.0 s after start
    assert 2.9 <= t <= 3.1
    assert v.home is not None
    # PX4's arming checks pass 1.7 s after its first global position (SYS_STATUS pre-arm bit)
    assert v.can_arm() == "Arming denied: Resolve system health failures first"
    assert v.arm(False) != Result.ACCEPTED
    t += run(w, 10.0, until=lambda: v.can_arm() is None)
    assert 4.6 <= t <= 4.8, t
    assert v.arm(False) == Result.ACCEPTED


def test_takeoff_spoolup_ramp_climb_and_landed_states(make_world: Callable[..., World]) -> None:
    """PX4: no motion for COM_SPOOLUP_TIME, the MPC_TKO_RAMP_T ramp lifts off ~4.5 s after
    arming, a climb at <= MPC_TKO_SPEED with 0.5 m/s^2 (MPC_TKO_SPEED / MPC_TKO_RAMP_T), 95 % of
    a 5 m takeoff 8.7-11.2 s after arming (measured), then Hold."""
    w = make_world(ideal=True)
    v = w.vehicles[0]
    boot(w)
    v.params["MIS_TAKEOFF_ALT"] = 5.0
    assert v.arm(False) == Result.ACCEPTED
    v.takeoff(math.nan, math.nan, math.nan)
    states: list[LandedState] = []
    max_climb = 0.0
    liftoff = math.inf

    def watch() -> None:
        nonlocal max_climb, liftoff
        if not states or states[-1] != v.landed_state:
            states.append(v.landed_state)
        max_climb = max(max_climb, -float(w.phys.vel[0, 2]))
        if -w.phys.pos[0, 2] > 0.05:
            liftoff = min(liftoff, w.sim_time)

    t0 = w.sim_time
    run(w, 0.95, each=watch)
    assert w.phys.pos[0, 2] == 0.0 and not w.phys.thrust_on[0]  # spool-up
    t = 0.95 + run(w, 20, each=watch, until=lambda: -w.phys.pos[0, 2] >= 0.95 * 5.0)
    assert 8.0 <= t <= 11.5, t
    assert 3.5 <= liftoff - t0 <= 5.5, liftoff - t0
    assert max_climb <= v.params["MPC_TKO_SPEED"] + 0.05
    run(w, 8, each=watch)
    assert v.nav_state == NavState.AUTO_LOITER
    assert states == [LandedState.ON_GROUND, LandedState.TAKEOFF, LandedState.IN_AIR]
    assert abs(-w.phys.pos[0, 2] - 5.0) < 0.15


def test_takeoff_altitude_counts_from_where_the_estimate_armed(
    make_world: Callable[..., World],
) -> None:
    """PX4 counts MIS_TAKEOFF_ALT from home, which arming sets from the estimate: a vehicle
    whose height estimate reads 0.4 m high on the ground climbs 5 m in the estimate (and 5 m
    truly, the error being steady), as PX4 SIH's estimate climbs 5.1-5.2 m after a 5 m
    takeoff; counted from the true ground it would stop 0.4 m short and miss 95 % of it."""
    w = make_world()
    est = w.phys.estimator
    est.model = PX4_SIH_ESTIMATOR.replace(  # no random error, a steady measurement offset
        drive_sigma=(0.0, 0.0, 0.0),
        drift_sigma=(0.0, 0.0, 0.0),
        drift_tau=(1e9, 1e9, 1e9),
        vel_noise_sigma=(0.0, 0.0, 0.0),
    )
    est.ep[:], est.ev[:], est.drive[:] = 0.0, 0.0, 0.0
    est.drift[0] = (0.0, 0.0, -0.4)  # the baro/GNSS height reads 0.4 m high, steadily
    est.ep[0] = (0.0, 0.0, -0.4)
    v = w.vehicles[0]
    boot(w)
    z_armed = float(w.phys.est_pos[0, 2])
    assert abs(z_armed + 0.4) < 0.01
    v.params["MIS_TAKEOFF_ALT"] = 5.0
    assert v.arm(False) == Result.ACCEPTED
    v.takeoff(math.nan, math.nan, math.nan)
    run(w, 30, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    run(w, 10)
    assert abs(z_armed - float(w.phys.est_pos[0, 2]) - 5.0) < 0.1
    assert abs(-float(w.phys.pos[0, 2]) - 5.0) < 0.1


def test_takeoff_parameters_take_effect(make_world: Callable[..., World]) -> None:
    w = make_world(ideal=True, params={"MPC_TKO_SPEED": 0.8, "MPC_TKO_RAMP_T": 1.0})
    v = w.vehicles[0]
    boot(w)
    v.params["MIS_TAKEOFF_ALT"] = 5.0
    v.arm(False)
    v.takeoff(math.nan, math.nan, math.nan)
    climb = 0.0

    def watch() -> None:
        nonlocal climb
        climb = max(climb, -float(w.phys.vel[0, 2]))

    run(w, 25, each=watch, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    assert 0.7 <= climb <= 0.8 + 0.05, climb


def test_land_speeds_then_auto_disarm_after_com_disarm_land(
    make_world: Callable[..., World],
) -> None:
    """AUTO_LAND: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2,
    MPC_LAND_CRWL below MPC_LAND_ALT3 (SIH's range sensor); PX4 lands from 12 m in ~20 s."""
    w = make_world(ideal=True)
    v = airborne(w, 16.0)
    assert v.land() == Result.ACCEPTED
    run(w, 0.1)
    assert v.landed_state == LandedState.LANDING
    speeds: dict[str, float] = {"high": 0.0, "low": 0.0, "crawl": 0.0}

    def watch() -> None:
        h, vz = -float(w.phys.pos[0, 2]), float(w.phys.vel[0, 2])
        band = (
            "high" if h > 10.2 else "low" if 1.3 < h < 4.5 else "crawl" if 0.05 < h < 0.4 else None
        )
        if band:
            speeds[band] = max(speeds[band], vz)

    t_land = run(w, 60, each=watch, until=lambda: v.landed)
    assert 20.0 <= t_land <= 34.0, t_land
    assert speeds["high"] == pytest.approx(1.5, abs=0.15)
    assert speeds["low"] == pytest.approx(0.7, abs=0.1)
    assert speeds["crawl"] == pytest.approx(0.33, abs=0.08)  # still slowing from 0.7 to 0.3
    landed_at = w.sim_time
    run(w, 5, until=lambda: not v.armed)
    assert not v.armed
    assert 1.9 <= w.sim_time - landed_at <= 2.2  # COM_DISARM_LAND 2 s after landed
    assert v.nav_state == NavState.AUTO_LOITER  # back to the mode before the landing


@pytest.mark.parametrize("trig", [1.0, 0.5])
def test_a_touchdown_is_seen_the_range_is_lost_and_each_detector_stage_takes_lndmc_trig_time(
    make_world: Callable[..., World], trig: float
) -> None:
    """PX4 v1.16 SIH, ULogs of seven landings (bench/landing_fidelity.py): the estimate sees
    the vehicle stop (vz within 0.2 m/s at once), EKF2 drops the range distance 0-1 s after
    touchdown, so the descent leaves MPC_LAND_CRWL for MPC_LAND_SPEED and the thrust falls to
    ground contact; without a valid range each stage holds LNDMC_TRIG_TIME, not a third. The
    levelling at ground contact restarts maybe landed (PX4: 0.2-0.3 s later in 6 of 7)."""
    w = make_world(params={"LNDMC_TRIG_TIME": trig})
    v = airborne(w, 4.0)
    ph = w.phys
    assert v.land() == Result.ACCEPTED
    seen: dict[str, float] = {}

    def watch() -> None:
        t, h = w.sim_time, -float(ph.pos[0, 2])
        if "td" not in seen and h < 0.01 and float(ph.vel[0, 2]) == 0.0:
            seen["td"] = t
            seen["sp_td"] = float(ph.sp_vel[0, 2])
        tilt = math.degrees(math.hypot(float(ph.roll[0]), float(ph.pitch[0])))
        rate = math.degrees(math.hypot(float(ph.rollspeed[0]), float(ph.pitchspeed[0])))
        if "td" in seen and "gc" not in seen:
            seen["tilt"] = max(seen.get("tilt", 0.0), tilt)
        if "gc" in seen and t - seen["gc"] < 0.5:
            seen["rate"] = max(seen.get("rate", 0.0), rate)
        if "td" in seen and t >= seen["td"] + 0.5 and "vz" not in seen:
            seen["vz"] = float(ph.est_vel[0, 2])
        for k, on in (
            ("lost", not ph.range_valid[0]),
            ("gc", ph.ground_contact[0]),
            ("ml", ph.maybe_landed[0]),
            ("ld", ph.landed[0]),
        ):
            if "td" in seen and on and k not in seen:
                seen[k] = t
        if "lost" in seen and t >= seen["lost"] + 0.6 and "sp_lost" not in seen:
            seen["sp_lost"] = float(ph.sp_vel[0, 2])

    run(w, 60, each=watch, until=lambda: not v.armed)
    assert not v.armed
    td = seen["td"]
    assert seen["sp_td"] == pytest.approx(0.3, abs=0.02)  # MPC_LAND_CRWL, range valid
    assert abs(seen["vz"]) < 0.2  # the estimate saw the stop
    assert 0.3 <= seen["lost"] - td <= 0.5
    assert seen["sp_lost"] == pytest.approx(0.7, abs=0.05)  # MPC_LAND_SPEED
    assert 0.5 <= seen["gc"] - td <= 2.5
    # on the ground the vehicle leans into the position controller's demand, and levels at
    # ground contact faster than LNDMC_ROT_MAX allows: maybe landed starts again after that
    assert seen["tilt"] > 0.5, seen
    assert seen["rate"] > 20.0, seen
    assert trig - 0.03 <= seen["ml"] - seen["gc"] <= trig + 0.5
    assert seen["ld"] - seen["ml"] == pytest.approx(trig, abs=0.03)


def test_disarm_after_an_offboard_flight_returns_to_offboard_where_arming_is_refused(
    make_world: Callable[..., World],
) -> None:
    """PX4's UserModeIntention: a disarm goes back to the last mode the user chose that allows
    arming (not Takeoff, not Land/Return); after Offboard -> Land that is OFFBOARD, where
    arming needs setpoints. Hold is then selectable on the ground and arms."""
    w = make_world()
    v = airborne(w, 3.0)
    offboard(w, v, vel_sp(0.0, 0.0, 0.0), 1.0)
    assert v.land() == Result.ACCEPTED  # straight from Offboard, as an agent does
    run(w, 60, until=lambda: not v.armed)  # the client stopped streaming when Land began
    assert not v.armed and v.nav_state == NavState.OFFBOARD
    assert v.arm(False) == Result.TEMPORARILY_REJECTED and v.system_status == 0
    assert v.set_mode(NavState.AUTO_LAND) == Result.ACCEPTED  # any mode while disarmed
    assert v.arm(False) == Result.TEMPORARILY_REJECTED  # Land prevents arming
    assert v.set_mode(NavState.AUTO_LOITER) == Result.ACCEPTED
    assert v.arm(False) == Result.ACCEPTED
    assert v.takeoff(math.nan, math.nan, math.nan) == Result.ACCEPTED
    run(w, 30, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    assert v.land() == Result.ACCEPTED
    run(w, 60, until=lambda: not v.armed)
    assert v.nav_state == NavState.AUTO_LOITER  # Hold, then Takeoff (not stored), then Land


def test_disarm_in_air_refused_kill_accepted(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = airborne(w)
    assert v.disarm(False) == Result.TEMPORARILY_REJECTED
    assert v.armed
    assert v.disarm(True) == Result.ACCEPTED
    run(w, 3)
    assert not v.armed and v.landed and w.phys.pos[0, 2] == 0.0


def test_preflight_auto_disarm(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = w.vehicles[0]
    boot(w)
    v.arm(False)
    t = run(w, 15, until=lambda: not v.armed)
    assert 9.9 <= t <= 10.1


@pytest.mark.parametrize(
    ("act", "fallback"),
    [
        (0, NavState.POSCTL),
        (5, NavState.AUTO_LOITER),
        (4, NavState.AUTO_LAND),
        (3, NavState.AUTO_RTL),
    ],
)
def test_offboard_loss_fallback(
    make_world: Callable[..., World], act: int, fallback: NavState
) -> None:
    w = make_world()
    v = airborne(w, 5.0)
    v.params["COM_OBL_RC_ACT"] = act
    assert v.set_mode(NavState.OFFBOARD) == Result.TEMPORARILY_REJECTED  # no setpoints yet
    offboard(w, v, vel_sp(1.0, 0.0, 0.0), 3.0)
    assert v.nav_state == NavState.OFFBOARD and w.phys.vel[0, 0] > 0.5
    last = w.sim_time
    run(w, 3.0, until=lambda: v.nav_state != NavState.OFFBOARD)
    assert v.nav_state == fallback
    assert 1.0 <= (w.sim_time - last) <= 1.25  # PX4: failsafe 1.03-1.36 s after the last one
    if act == 0:
        assert v.system_status == 5
    if act == 5:  # Hold: setpoints resume and PX4 re-enters OFFBOARD by itself
        run(w, 0.5, each=lambda: v.offboard_setpoint(vel_sp(0.0, 0.0, 0.0)))
        assert v.nav_state == NavState.OFFBOARD
    if act == 0:  # v1.16 Position without RC: descends at MPC_LAND_SPEED, lands, disarms
        t = run(w, 40, until=lambda: not v.armed)
        assert not v.armed and v.landed
        assert 9.0 <= t + 1.0 <= 22.0, t  # PX4: landed 11-19 s, disarmed 14-21 s after loss


def test_offboard_loss_terminate_acts_and_says_so_once(make_world: Callable[..., World]) -> None:
    """COM_OBL_RC_ACT 6: one termination and one message each, not one per tick (the vehicle
    stays armed while it falls, so the loss kept re-triggering before)."""
    w = make_world()
    v = airborne(w, 5.0)
    texts = statustexts(v)
    v.params["COM_OBL_RC_ACT"] = 6
    offboard(w, v, vel_sp(0.0, 0.0, 0.0), 1.0)
    run(w, 3.0)
    assert v.terminated and v.nav_state == NavState.TERMINATION
    assert texts.count("Failsafe activated: no offboard signal") == 1, texts[:5]
    assert texts.count("Flight termination active") == 1, texts[:5]


def test_offboard_velocity_step_response(make_world: Callable[..., World]) -> None:
    """PX4 v1.16 applies no smoothing to offboard velocity setpoints: its PI (MPC_XY_VEL_P_ACC
    1.8, MPC_XY_VEL_I_ACC 0.4) against SIH's drag (1/s) reaches ~1.5 m/s of a 2 m/s step in
    1.5 s, then creeps up on the slow integrator (1.7 after 5 s), and coasts when stopped.
    2 m/s for 5 s then 0 for 2 s moved PX4 7.4-8.5 m (4 s: 8.2-9.5 m)."""
    w = make_world(ideal=True)
    v = airborne(w, 5.0)
    offboard(w, v, vel_sp(0.0, 0.0, 0.0), 1.0)
    n0 = float(w.phys.pos[0, 0])
    t0 = w.sim_time
    samples: dict[float, float] = {}

    def watch() -> None:
        samples[round(w.sim_time - t0, 2)] = float(w.phys.vel[0, 0])

    offboard(w, v, vel_sp(2.0, 0.0, 0.0), 5.0, each=watch)
    assert 1.35 <= samples[1.5] <= 1.6, samples[1.5]
    assert 1.6 <= samples[4.99] <= 1.85, samples[4.99]
    offboard(w, v, vel_sp(0.0, 0.0, 0.0), 2.0)
    moved = float(w.phys.pos[0, 0]) - n0
    assert 7.4 <= moved <= 8.6, moved
    assert 0.1 <= float(w.phys.vel[0, 0]) <= 0.45  # still coasting on the integrator
    assert abs(float(w.phys.pos[0, 1])) < 0.05


def test_vertical_step_and_yaw_step(make_world: Callable[..., World]) -> None:
    """Vertical: MPC_Z_VEL_P_ACC 4 reaches 90 % of a 2 m/s climb in ~0.6 s (PX4 0.4-0.6 s).
    Yaw in offboard: MC_YAW_P 2.8 through the rate loop, 10-90 % in ~0.6 s with ~15 deg
    overshoot on a 90 deg step (PX4 0.59-1.06 s, 13-16 deg)."""
    w = make_world(ideal=True)
    v = airborne(w, 5.0)
    t0 = w.sim_time
    climb: list[tuple[float, float]] = []
    offboard(
        w,
        v,
        vel_sp(0.0, 0.0, -2.0, 0.0),
        3.0,
        each=lambda: climb.append((w.sim_time - t0, -float(w.phys.vel[0, 2]))),
    )
    t90 = next(t for t, vz in climb if vz >= 1.8)
    assert 0.6 <= t90 <= 1.2, t90  # from the setpoint change, incl. the 0.3 s before OFFBOARD
    offboard(w, v, vel_sp(0.0, 0.0, 0.0, 0.0), 3.0)
    t0 = w.sim_time
    yaw: list[tuple[float, float]] = []
    offboard(
        w,
        v,
        vel_sp(0.0, 0.0, 0.0, math.radians(90.0)),
        4.0,
        each=lambda: yaw.append((w.sim_time - t0, math.degrees(float(w.phys.yaw[0])))),
    )
    t10 = next(t for t, y in yaw if y >= 9.0)
    t90 = next(t for t, y in yaw if y >= 81.0)
    assert 0.45 <= t90 - t10 <= 0.8, t90 - t10
    assert 8.0 <= max(y for _, y in yaw) - 90.0 <= 20.0
    assert abs(yaw[-1][1] - 90.0) < 2.0


def test_speed_and_tilt_limits(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = airborne(w, 5.0)
    v.params["MPC_XY_VEL_MAX"] = 4.0
    tilt = 0.0

    def watch() -> None:
        nonlocal tilt
        tilt = max(tilt, abs(float(w.phys.pitch[0])), abs(float(w.phys.roll[0])))

    offboard(w, v, vel_sp(30.0, 0.0, -10.0), 8.0, each=watch)
    assert float(np.hypot(*w.phys.est_vel[0, :2])) <= 4.0 + 0.1
    assert -float(w.phys.est_vel[0, 2]) <= v.params["MPC_Z_VEL_MAX_UP"] + 0.1
    assert tilt <= math.radians(v.params["MPC_TILTMAX_AIR"]) + 1e-6


def test_goto_is_jerk_limited_at_cruise_speed(make_world: Callable[..., World]) -> None:
    """Hold/reposition flies PX4's jerk-limited trajectory: at most MPC_XY_CRUISE, MPC_ACC_HOR and
    MPC_JERK_AUTO on the trajectory, arriving without overshoot; the limits follow PARAM_SET."""
    w = make_world(ideal=True)
    v = airborne(w, 5.0)
    v.params["MPC_XY_CRUISE"] = 4.0
    v.params["MPC_ACC_HOR"] = 2.0
    lat, lon, _ = pymap3d.ned2geodetic(30.0, 0.0, 0, *v.origin)
    assert v.do_reposition(lat, lon, v.origin[2] + 5.0, math.nan, math.nan) == Result.ACCEPTED
    tr = w.phys.task.traj
    prev_a = float(tr.a[0, 0])
    peak_v = peak_a = peak_j = 0.0

    def watch() -> None:
        nonlocal prev_a, peak_v, peak_a, peak_j
        a = float(tr.a[0, 0])
        peak_v, peak_a = max(peak_v, float(tr.v[0, 0])), max(peak_a, abs(a))
        peak_j = max(peak_j, abs(a - prev_a) / w.dt)
        prev_a = a

    t = run(w, 30, each=watch, until=lambda: abs(w.phys.pos[0, 0] - 30.0) < 1.0)
    # the step in which the last jerk phase ends (a few ms of it, planned from a ~0.01 m/s^2
    # remainder) may pass the cruise speed by < 1e-4 m/s, as PX4's VelocitySmoothing's would
    assert peak_v <= 4.0 + 1e-4 and peak_v > 3.8
    assert peak_a <= 2.0 + 1e-6 and peak_j <= 4.0 + 0.5
    assert 9.0 <= t <= 14.0, t
    far = 0.0

    def overshoot() -> None:
        nonlocal far
        far = max(far, float(w.phys.pos[0, 0]) - 30.0)

    run(w, 6, each=overshoot)
    assert far < 1.0  # the integrator that held the drag off at cruise: PX4 0.3-0.5 m


def test_rtl_climbs_returns_lands_disarms(make_world: Callable[..., World]) -> None:
    w = make_world(ideal=True)
    v = airborne(w, 3.0)
    lat, lon, _ = pymap3d.ned2geodetic(15.0, 5.0, 0, *v.origin)
    assert v.do_reposition(lat, lon, v.origin[2] + 4.0, math.nan, math.nan) == Result.ACCEPTED
    run(w, 25, until=lambda: math.hypot(w.phys.pos[0, 0] - 15, w.phys.pos[0, 1] - 5) < 0.3)
    run(w, 3)
    assert abs(-w.phys.pos[0, 2] - 4.0) < 0.3
    v.params["RTL_RETURN_ALT"] = 8.0
    assert v.rtl() == Result.ACCEPTED
    max_alt = 0.0

    def watch() -> None:
        nonlocal max_alt
        max_alt = max(max_alt, -float(w.phys.pos[0, 2]))

    run(w, 90, each=watch, until=lambda: not v.armed)
    assert not v.armed
    assert 7.5 <= max_alt <= 8.5  # beyond RTL_MIN_DIST: climbs to RTL_RETURN_ALT
    assert math.hypot(*w.phys.pos[0, :2]) < 0.5


def test_battery_drain_and_low_battery_action(make_world: Callable[..., World]) -> None:
    """COM_LOW_BAT_ACT 2 lands at critical, after COM_FAIL_ACT_T in Hold, as PX4 v1.16 SIH did
    (23 Dec: "Low battery" at 0.144, Hold at critical 0.068, Land 5.0 s later)."""
    w = make_world(params={"SIM_BAT_DRAIN": 25.0, "SIM_BAT_MIN_PCT": 5.0, "COM_LOW_BAT_ACT": 2})
    v = airborne(w, 3.0)
    said = statustexts(v)
    run(w, 25, until=lambda: v.delayed_action is not None)
    assert v.nav_state == NavState.AUTO_LOITER and v.battery < v.params["BAT_CRIT_THR"]
    assert said == ["Low battery", "Failsafe activated: entering Hold for 5 seconds"]
    t = run(w, 8, until=lambda: v.nav_state == NavState.AUTO_LAND)
    assert v.nav_state == NavState.AUTO_LAND and 4.9 <= t <= 5.1
    run(w, 40, until=lambda: not v.armed)
    assert not v.armed
    assert v.battery >= 0.05 - 1e-9


@pytest.mark.parametrize("take_over", [False, True], ids=["waits-then-lands", "hold-cancels"])
def test_a_geofence_land_holds_for_com_fail_act_t_first(
    make_world: Callable[..., World], take_over: bool
) -> None:
    """PX4 v1.16 (flown: tests/agent/test_flight.py, the geofence test): a breach holds for
    COM_FAIL_ACT_T (5 s), then lands; a mode command in those seconds is an operator taking
    over, and the landing never comes."""
    w = make_world(ideal=True, params={"GF_MAX_HOR_DIST": 6.0, "GF_ACTION": 5})
    v = airborne(w, 3.0)
    said = statustexts(v)
    lat, lon, _ = pymap3d.ned2geodetic(15.0, 0.0, 0, *v.origin)
    assert v.do_reposition(lat, lon, v.origin[2] + 3.0, math.nan, math.nan) == Result.ACCEPTED
    run(w, 10, until=lambda: v.delayed_action is not None)
    assert v.nav_state == NavState.AUTO_LOITER and v.delayed_action is not None
    assert said[-2:] == [
        "Geofence: exceeding maximum distance to Home",
        "Failsafe activated: entering Hold for 5 seconds",
    ]
    breached_at = w.sim_time
    if take_over:
        run(w, 2.0)
        assert v.set_mode(NavState.AUTO_LOITER) == Result.ACCEPTED
        run(w, 6.0)
        assert v.nav_state == NavState.AUTO_LOITER and v.delayed_action is None
        return
    run(w, 8.0, until=lambda: v.nav_state == NavState.AUTO_LAND)
    assert v.nav_state == NavState.AUTO_LAND and said[-1] == "Failsafe activated"
    assert 4.9 <= w.sim_time - breached_at <= 5.1


def test_data_link_loss_action(make_world: Callable[..., World]) -> None:
    """NAV_DLL_ACT 2 after COM_DL_LOSS_T without a GCS heartbeat: Hold for COM_FAIL_ACT_T, then
    Return, as PX4 v1.16 SIH did in Hold (23 Dec: "Connection to ground station lost",
    "Failsafe activated: entering Hold for 5 seconds", "Failsafe activated", RTL)."""
    w = make_world(params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 300})
    v = w.vehicles[0]
    boot(w)
    assert v.arm(False) == Result.TEMPORARILY_REJECTED  # no GCS heartbeat yet
    v.gcs_heartbeat()
    airborne(w, 2.0)
    hold = v.nav.hold_pos
    said = statustexts(v)
    v.params["COM_DL_LOSS_T"] = 5
    v.gcs_heartbeat()
    t = run(w, 8.0, until=lambda: v.gcs_lost)
    assert 4.9 <= t <= 5.2  # COM_DL_LOSS_T
    assert said == [
        "Connection to ground station lost",
        "Failsafe activated: entering Hold for 5 seconds",
    ]
    assert v.nav_state == NavState.AUTO_LOITER and v.nav.hold_pos == hold  # holds where it held
    t = run(w, 8.0, until=lambda: v.nav_state == NavState.AUTO_RTL)
    assert v.nav_state == NavState.AUTO_RTL and 4.9 <= t <= 5.1
    assert said[2] == "Failsafe activated" and said[3].startswith("RTL: start return")


def test_wind_is_rejected_by_position_hold(make_world: Callable[..., World]) -> None:
    w = make_world(wind=(6.0, 90.0, 0.0), ideal=True)
    v = airborne(w, 3.0)
    hold = v.nav.hold_pos
    run(w, 15)
    err = math.hypot(w.phys.pos[0, 0] - hold[0], w.phys.pos[0, 1] - hold[1])
    assert err < 0.5
    assert abs(float(w.phys.roll[0])) > 0.01  # leaning into the wind from the east


def test_estimate_wanders_like_ekf2_on_sih(make_world: Callable[..., World]) -> None:
    """Hovering 60 s (4 vehicles: 240 vehicle-seconds): the reported position and velocity differ from the truth as EKF2's do on
    PX4 SIH (measured: horizontal error RMS 0.18-0.28 m, velocity 0.25-0.36 m/s, c = dp/dt - v
    0.26-0.38 m/s, altitude 0.18-0.37 m); `ideal` reports the truth."""
    w = make_world(count=4, seed=3)
    boot(w)
    for v in w.vehicles:
        v.params["MIS_TAKEOFF_ALT"] = 5.0
        v.arm(False)
        v.takeoff(math.nan, math.nan, math.nan)
    run(w, 20)
    ph = w.phys
    ep, ev, epz, vel_est = [], [], [], []
    for _ in range(round(60 / w.dt)):
        w.tick()
        if w.ticks % 5 == 0:
            ep.append(ph.est_pos[:, :2] - ph.pos[:, :2])
            ev.append(ph.est_vel[:, :2] - ph.vel[:, :2])
            epz.append(ph.est_pos[:, 2] - ph.pos[:, 2])
            vel_est.append(ph.est_vel[:, :2].copy())
    e = np.array(ep)
    pos_rms = np.sqrt(((e - e.mean(0)) ** 2).sum(2).mean())
    vel = np.array(ev)
    vel_rms = np.sqrt(((vel - vel.mean(0)) ** 2).sum(2).mean())
    z = np.array(epz)
    alt_rms = np.sqrt(((z - z.mean(0)) ** 2).mean())
    c = np.diff(e, axis=0) / (5 * w.dt) - 0.5 * (vel[1:] + vel[:-1])
    c_rms = np.sqrt(((c - c.mean(0)) ** 2).sum(2).mean())
    assert 0.15 <= pos_rms <= 0.35, pos_rms
    assert 0.2 <= vel_rms <= 0.45, vel_rms
    assert 0.2 <= c_rms <= 0.45, c_rms
    assert 0.15 <= alt_rms <= 0.45, alt_rms
    # the reported velocity's jitter at 0.5-5 Hz, least along the nose (PX4 SIH hovering at
    # heading 0: north 0.012-0.013 m/s, east 0.035-0.038; here ~0.009 and ~0.030)
    f, psd = welch(np.array(vel_est) - np.mean(vel_est, axis=0), fs=20.0, nperseg=400, axis=0)
    band = (f >= 0.5) & (f < 5.0)
    north, east = np.sqrt(psd[band].sum(axis=0) * (f[1] - f[0])).mean(axis=0)
    assert 0.006 <= north <= 0.02 and 0.022 <= east <= 0.05, (north, east)
    assert north < 0.5 * east


def test_ideal_reports_the_truth(make_world: Callable[..., World]) -> None:
    w = make_world(ideal=True)
    airborne(w)
    assert np.array_equal(w.phys.est_pos, w.phys.pos)
    assert np.array_equal(w.phys.est_vel, w.phys.vel)
    assert np.array_equal(w.phys.reported_pos(), w.phys.pos)


def test_layout_and_homes_share_the_swarm_frame(make_world: Callable[..., World]) -> None:
    w = make_world(count=6, layout="grid", spacing=7.0, ideal=True)
    boot(w)
    expect = layout_positions(6, "grid", 7.0)
    home = w.config.home
    for v in w.vehicles:
        e, n, u = pymap3d.geodetic2enu(v.home.lat, v.home.lon, v.home.alt, *home)
        assert (e, n) == pytest.approx(tuple(expect[v.index]), abs=1e-3)
        assert abs(u) < 1e-3
    assert layout_positions(3, "line", 5.0).tolist() == [[0, 0], [5, 0], [10, 0]]
    assert layout_positions(5, "grid", 2.0).tolist() == [[0, 0], [2, 0], [4, 0], [0, 2], [2, 2]]


@pytest.mark.parametrize(
    ("name", "value", "where"),
    [
        ("MPC_ACC_HOR", 1.5, lambda ph: ph.task.acc_xy[0]),
        ("MPC_ACC_UP_MAX", 2.5, lambda ph: ph.task.acc_up[0]),
        ("MPC_ACC_DOWN_MAX", 1.7, lambda ph: ph.task.acc_dn[0]),
        ("MPC_JERK_AUTO", 2.5, lambda ph: ph.task.jerk[0]),
        ("MPC_XY_VEL_MAX", 7.0, lambda ph: ph.control.vmax_xy[0]),
        ("MPC_Z_VEL_MAX_UP", 2.2, lambda ph: ph.control.z_vel_max_up[0]),
        ("MPC_XY_CRUISE", 3.5, lambda ph: ph.task.cruise[0]),
        ("MPC_TKO_SPEED", 1.1, lambda ph: ph.task.tko_speed[0]),
        ("MPC_TKO_RAMP_T", 2.0, lambda ph: ph.takeoff.ramp_t[0]),
    ],
)
def test_position_control_parameters_take_effect_in_flight(
    make_world: Callable[..., World], name: str, value: float, where: Callable[[Any], float]
) -> None:
    """A PARAM_SET (the parameter store) reaches the controller at the next tick, in the air."""
    w = make_world(ideal=True)
    v = airborne(w)
    assert where(w.phys) != pytest.approx(value)
    v.params[name] = value
    run(w, 0.05)
    assert where(w.phys) == pytest.approx(value)


def test_land_speed_parameters_take_effect(make_world: Callable[..., World]) -> None:
    """MPC_LAND_SPEED below MPC_LAND_ALT2, MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, blended between:
    the land descent follows each of them as soon as it is set."""
    w = make_world(ideal=True)
    v = airborne(w, alt=10.0)
    v.params["MPC_LAND_ALT1"] = 8.0
    v.params["MPC_LAND_ALT2"] = 4.0
    v.params["MPC_LAND_SPEED"] = 0.5
    v.params["MPC_Z_VEL_MAX_DN"] = 1.2
    assert v.land() == Result.ACCEPTED
    speeds: list[tuple[float, float]] = []
    run(
        w,
        40,
        each=lambda: speeds.append((-float(w.phys.pos[0, 2]), float(w.phys.vel[0, 2]))),
        until=lambda: v.landed,
    )
    mid = [s for h, s in speeds if 5.0 < h < 5.5]  # 5.25 m: 0.31 of the way from ALT2 to ALT1
    low = [s for h, s in speeds if 1.5 < h < 3.5]
    assert mid and low
    assert np.mean(mid) == pytest.approx(0.5 + 0.7 * (5.25 - 4.0) / 4.0, abs=0.08)
    assert np.mean(low) == pytest.approx(0.5, abs=0.05)
