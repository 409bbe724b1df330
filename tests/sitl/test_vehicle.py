"""Commander, navigator, land detector and physics, driven in simulated time (no wall clock).

World.tick() advances simulated time by one step, so these flights run much faster than real
time and are deterministic; the time ranges checked are those observed on PX4 v1.16 SITL
(docs/px4-contract.md section 9).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pymap3d
import pytest

from sitl import LandedState, NavState, World, WorldConfig, layout_positions
from sitl.vehicle import OffboardSetpoint, Result

NAN3 = (math.nan, math.nan, math.nan)


@pytest.fixture
def make_world(ports: Any) -> Iterator[Callable[..., World]]:
    worlds: list[World] = []

    def _make(count: int = 1, **kw: Any) -> World:
        w = World(WorldConfig(count=count, api_remote_base=ports.api_remote,
                              api_local_base=ports.api_local, gcs_local_base=ports.gcs_local,
                              gcs_port=ports.gcs_remote, gcs_link=False, **kw))
        worlds.append(w)
        return w

    yield _make
    for w in worlds:
        w.close()


def run(w: World, seconds: float, each: Callable[[], Any] | None = None,
        until: Callable[[], bool] | None = None) -> float:
    """Tick for `seconds` of simulated time (or until `until()`); returns the time spent."""
    t0 = w.sim_time
    for _ in range(round(seconds / w.dt)):
        if each is not None:
            each()
        w.tick()
        if until is not None and until():
            break
    return w.sim_time - t0


def vel_sp(n: float, e: float, d: float) -> OffboardSetpoint:
    return OffboardSetpoint(NAN3, (n, e, d), NAN3, math.nan, math.nan)


def airborne(w: World, alt: float = 2.5) -> Any:
    v = w.vehicles[0]
    run(w, 1.2)
    v.params["MIS_TAKEOFF_ALT"] = alt
    assert v.arm(False) == Result.ACCEPTED
    assert v.takeoff(math.nan, math.nan, math.nan) == Result.ACCEPTED
    run(w, 20, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    run(w, 3)
    return v


def test_takeoff_spoolup_climb_and_landed_states(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = w.vehicles[0]
    run(w, 1.2)
    assert v.gps_ok and v.home is not None and v.can_arm() is None
    v.params["MIS_TAKEOFF_ALT"] = 4.5
    v.arm(False)
    v.takeoff(math.nan, math.nan, math.nan)
    states: list[LandedState] = []
    max_climb = 0.0

    def watch() -> None:
        if not states or states[-1] != v.landed_state:
            states.append(v.landed_state)
        nonlocal max_climb
        max_climb = max(max_climb, -float(w.phys.vel[0, 2]))

    run(w, 0.95, each=watch)
    assert w.phys.pos[0, 2] == 0.0  # spool-up: nothing moves for COM_SPOOLUP_TIME
    t = 0.95 + run(w, 20, each=watch, until=lambda: -w.phys.pos[0, 2] >= 4.5 - 0.05)
    assert 5.5 <= t <= 10.0, t  # PX4: 4.5 m in 8.5-10 s from the command (incl. MAVSDK lag)
    assert max_climb <= 1.5 + 0.05  # MPC_TKO_SPEED
    run(w, 3, each=watch)
    assert v.nav_state == NavState.AUTO_LOITER
    assert states == [LandedState.ON_GROUND, LandedState.TAKEOFF, LandedState.IN_AIR]
    assert abs(-w.phys.pos[0, 2] - 4.5) < 0.2
    assert w.phys.vmax_up[0] == v.params["MPC_Z_V_AUTO_UP"]  # the takeoff ramp is over


def test_land_then_auto_disarm_after_com_disarm_land(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = airborne(w, 5.0)
    assert v.land() == Result.ACCEPTED
    run(w, 0.1)
    assert v.landed_state == LandedState.LANDING
    t_land = run(w, 30, until=lambda: v.landed)
    assert 6.0 <= t_land <= 18.0  # PX4: 11-18 s from 5 m including MAVSDK latency
    touchdown = w.sim_time
    run(w, 5, until=lambda: not v.armed)
    assert not v.armed
    assert 1.9 <= w.sim_time - touchdown <= 2.2  # COM_DISARM_LAND 2 s
    assert v.nav_state == NavState.AUTO_LOITER  # back to the mode before the landing


def test_disarm_after_an_offboard_flight_returns_to_offboard_where_arming_is_refused(
        make_world: Callable[..., World]) -> None:  # fmt: skip
    """PX4's UserModeIntention: a disarm goes back to the last mode the user chose that allows
    arming (not Takeoff, not Land/Return); after Offboard -> Land that is OFFBOARD, where
    arming needs setpoints. Hold is then selectable on the ground and arms."""
    w = make_world()
    v = airborne(w, 3.0)
    feed = lambda: v.offboard_setpoint(vel_sp(0.0, 0.0, 0.0))  # noqa: E731
    run(w, 0.3, each=feed)
    assert v.set_mode(NavState.OFFBOARD) == Result.ACCEPTED
    run(w, 1.0, each=feed)
    assert v.land() == Result.ACCEPTED  # straight from Offboard, as an agent does
    run(w, 30, until=lambda: not v.armed)  # the client stopped streaming when Land began
    assert not v.armed and v.nav_state == NavState.OFFBOARD
    assert v.arm(False) == Result.TEMPORARILY_REJECTED and v.system_status == 0
    assert v.set_mode(NavState.AUTO_LAND) == Result.ACCEPTED  # any mode while disarmed
    assert v.arm(False) == Result.TEMPORARILY_REJECTED  # Land prevents arming
    assert v.set_mode(NavState.AUTO_LOITER) == Result.ACCEPTED
    assert v.arm(False) == Result.ACCEPTED
    assert v.takeoff(math.nan, math.nan, math.nan) == Result.ACCEPTED
    run(w, 20, until=lambda: v.nav_state == NavState.AUTO_LOITER)
    assert v.land() == Result.ACCEPTED
    run(w, 30, until=lambda: not v.armed)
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
    run(w, 1.2)
    v.arm(False)
    t = run(w, 15, until=lambda: not v.armed)
    assert 9.9 <= t <= 10.1


@pytest.mark.parametrize(("act", "fallback"), [(0, NavState.POSCTL), (5, NavState.AUTO_LOITER),
                                               (4, NavState.AUTO_LAND), (3, NavState.AUTO_RTL)])
def test_offboard_loss_fallback(make_world: Callable[..., World], act: int,
                                fallback: NavState) -> None:
    w = make_world()
    v = airborne(w)
    v.params["COM_OBL_RC_ACT"] = act
    assert v.set_mode(NavState.OFFBOARD) == Result.TEMPORARILY_REJECTED  # no setpoints yet
    feed = lambda: v.offboard_setpoint(vel_sp(1.0, 0.0, 0.0))  # noqa: E731
    run(w, 0.5, each=feed)
    assert v.set_mode(NavState.OFFBOARD) == Result.ACCEPTED
    run(w, 2.0, each=feed)
    assert v.nav_state == NavState.OFFBOARD and w.phys.vel[0, 0] > 0.8
    last = w.sim_time
    t = run(w, 3.0, until=lambda: v.nav_state != NavState.OFFBOARD)
    assert v.nav_state == fallback
    assert 1.0 <= (w.sim_time - last) <= 1.25  # PX4: failsafe 1.03-1.23 s after the last one
    assert v.system_status == 5 if act == 0 else True
    if act == 5:  # Hold: setpoints resume and PX4 re-enters OFFBOARD by itself
        run(w, 0.5, each=feed)
        assert v.nav_state == NavState.OFFBOARD
    if act == 0:  # v1.16 Position without RC: descends, lands, disarms
        run(w, 20, until=lambda: not v.armed)
        assert not v.armed and v.landed
    del t


def test_offboard_velocity_step_response(make_world: Callable[..., World]) -> None:
    """Contract: 2 m/s north for 5 s then 0 for 2 s moved PX4 about 7.4 m (see docs)."""
    w = make_world()
    v = airborne(w, 5.0)
    n0 = float(w.phys.pos[0, 0])
    run(w, 0.3, each=lambda: v.offboard_setpoint(vel_sp(0, 0, 0)))
    v.set_mode(NavState.OFFBOARD)
    run(w, 5.0, each=lambda: v.offboard_setpoint(vel_sp(2.0, 0, 0)))
    run(w, 2.0, each=lambda: v.offboard_setpoint(vel_sp(0, 0, 0)))
    moved = float(w.phys.pos[0, 0]) - n0
    assert 7.0 <= moved <= 10.5, moved
    assert abs(float(w.phys.vel[0, 0])) < 0.2
    assert abs(float(w.phys.pos[0, 1])) < 0.05


def test_speed_and_tilt_limits(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = airborne(w, 5.0)
    v.params["MPC_XY_VEL_MAX"] = 4.0
    run(w, 0.3, each=lambda: v.offboard_setpoint(vel_sp(0, 0, 0)))
    v.set_mode(NavState.OFFBOARD)
    tilt = 0.0

    def feed() -> None:
        nonlocal tilt
        v.offboard_setpoint(vel_sp(30.0, 0, -10.0))
        tilt = max(tilt, abs(float(w.phys.pitch[0])), abs(float(w.phys.roll[0])))

    run(w, 6.0, each=feed)
    assert float(np.hypot(*w.phys.vel[0, :2])) <= 4.0 + 0.05
    assert -float(w.phys.vel[0, 2]) <= v.params["MPC_Z_VEL_MAX_UP"] + 0.05
    assert tilt <= math.radians(v.params["MPC_TILTMAX_AIR"]) + 1e-6


def test_rtl_climbs_returns_lands_disarms(make_world: Callable[..., World]) -> None:
    w = make_world()
    v = airborne(w, 3.0)
    lat, lon, _ = pymap3d.ned2geodetic(15.0, 5.0, 0, *v.origin)
    assert v.do_reposition(lat, lon, v.origin[2] + 4.0, math.nan, math.nan) == Result.ACCEPTED
    run(w, 20, until=lambda: math.hypot(w.phys.pos[0, 0] - 15, w.phys.pos[0, 1] - 5) < 0.3)
    assert abs(-w.phys.pos[0, 2] - 4.0) < 0.3
    v.params["RTL_RETURN_ALT"] = 8.0
    assert v.rtl() == Result.ACCEPTED
    max_alt = 0.0

    def watch() -> None:
        nonlocal max_alt
        max_alt = max(max_alt, -float(w.phys.pos[0, 2]))

    run(w, 60, each=watch, until=lambda: not v.armed)
    assert not v.armed
    assert 7.5 <= max_alt <= 8.5  # beyond RTL_MIN_DIST: climbs to RTL_RETURN_ALT
    assert math.hypot(*w.phys.pos[0, :2]) < 0.5


def test_battery_drain_and_low_battery_action(make_world: Callable[..., World]) -> None:
    w = make_world(params={"SIM_BAT_DRAIN": 20.0, "SIM_BAT_MIN_PCT": 5.0,
                           "COM_LOW_BAT_ACT": 2})
    v = airborne(w, 3.0)
    run(w, 25, until=lambda: v.nav_state == NavState.AUTO_LAND)
    assert v.nav_state == NavState.AUTO_LAND
    assert v.battery < v.params["BAT_CRIT_THR"]
    run(w, 20, until=lambda: not v.armed)
    assert not v.armed
    assert v.battery >= 0.05 - 1e-9


def test_data_link_loss_action(make_world: Callable[..., World]) -> None:
    w = make_world(params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 300})
    v = w.vehicles[0]
    run(w, 1.2)
    assert v.arm(False) == Result.TEMPORARILY_REJECTED  # no GCS heartbeat yet
    v.gcs_heartbeat()
    airborne(w, 2.0)
    v.params["COM_DL_LOSS_T"] = 5
    v.gcs_heartbeat()
    t = run(w, 8.0, until=lambda: v.nav_state == NavState.AUTO_RTL)
    assert v.nav_state == NavState.AUTO_RTL and v.gcs_lost
    assert 4.9 <= t <= 5.2  # COM_DL_LOSS_T


def test_wind_is_rejected_by_position_hold(make_world: Callable[..., World]) -> None:
    w = make_world(wind=(6.0, 90.0, 0.0))
    v = airborne(w, 3.0)
    hold = v.hold_pos
    run(w, 10)
    err = math.hypot(w.phys.pos[0, 0] - hold[0], w.phys.pos[0, 1] - hold[1])
    assert err < 0.5
    assert abs(float(w.phys.roll[0])) > 0.01  # leaning into the wind from the east


def test_layout_and_homes_share_the_swarm_frame(make_world: Callable[..., World]) -> None:
    w = make_world(count=6, layout="grid", spacing=7.0)
    run(w, 1.2)
    expect = layout_positions(6, "grid", 7.0)
    home = w.config.home
    for v in w.vehicles:
        e, n, u = pymap3d.geodetic2enu(v.home.lat, v.home.lon, v.home.alt, *home)
        assert (e, n) == pytest.approx(tuple(expect[v.index]), abs=1e-3)
        assert abs(u) < 1e-3
    assert layout_positions(3, "line", 5.0).tolist() == [[0, 0], [5, 0], [10, 0]]
    assert layout_positions(5, "grid", 2.0).tolist() == [[0, 0], [2, 0], [4, 0], [0, 2],
                                                         [2, 2]]
