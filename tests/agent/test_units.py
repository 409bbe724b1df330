"""Frames, the neighbour table and the watchdogs, without processes."""

from __future__ import annotations

import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from agent.autopilot import HEALTH_FIELDS, Autopilot, health_summary
from agent.frames import SwarmFrame, enu_to_ned, ned_to_enu
from agent.neighbours import NeighbourState, NeighbourTable
from agent.watchdog import GcsLossLevel, GcsLossWatchdog, LoopStallWatchdog, WatchdogThread

ORIGIN = SwarmFrame(47.397742, 8.545594, 488.0)


# -- frames ---------------------------------------------------------------------------------
def test_origin_maps_to_zero_and_axes_point_east_north_up() -> None:
    assert np.allclose(ORIGIN.geodetic_to_enu(47.397742, 8.545594, 488.0), 0.0, atol=1e-6)
    # One arc-second north is ~30.9 m; east at 47.4 deg latitude ~20.9 m.
    x, y, z = ORIGIN.geodetic_to_enu(47.397742 + 1 / 3600, 8.545594, 488.0)
    assert abs(x) < 1e-3 and 30.5 < y < 31.3 and abs(z) < 0.01
    x, y, z = ORIGIN.geodetic_to_enu(47.397742, 8.545594 + 1 / 3600, 498.0)
    assert 20.5 < x < 21.3 and abs(y) < 0.01 and abs(z - 10.0) < 0.01


def test_geodetic_round_trip() -> None:
    for p in [(0.0, 0.0, 0.0), (55.0, -32.5, 10.0), (-120.0, 400.0, 80.0)]:
        lat, lon, alt = ORIGIN.enu_to_geodetic(*p)
        assert np.allclose(ORIGIN.geodetic_to_enu(lat, lon, alt), p, atol=1e-6)


def test_geodetic_to_enu_equals_pymap3d() -> None:
    """The plain-float conversion is pymap3d's geodetic2enu (to nanometres), near and far."""
    import pymap3d

    from agent.frames import WGS84

    rng = np.random.default_rng(3)
    for lat0, lon0, alt0 in [
        (47.397742, 8.545594, 488.0),
        (-33.9, 151.2, 20.0),
        (0.0, -179.9, 0.0),
    ]:
        frame = SwarmFrame(lat0, lon0, alt0)
        for dlat, dlon, dalt in rng.uniform((-0.05, -0.05, -100.0), (0.05, 0.05, 3000.0), (200, 3)):
            lat, lon, alt = lat0 + dlat, lon0 + dlon, alt0 + dalt
            want = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0, ell=WGS84)
            assert np.allclose(frame.geodetic_to_enu(lat, lon, alt), want, atol=1e-6, rtol=0)


def test_enu_ned_vectors() -> None:
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)
    assert ned_to_enu(*enu_to_ned(-0.5, 4.0, 1.5)) == (-0.5, 4.0, 1.5)


def test_frame_rejects_bad_origin() -> None:
    with pytest.raises(ValueError):
        SwarmFrame(95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        SwarmFrame(0.0, 0.0, math.nan)


# -- neighbour table ------------------------------------------------------------------------
def rep(vid: int, t: float, x: float = 0.0, y: float = 0.0) -> NeighbourState:
    return NeighbourState(vid=vid, t=t, x=x, y=y, z=10.0, vx=0.5, vy=-0.5)


def test_newest_report_wins_and_reordered_ones_are_dropped() -> None:
    tab = NeighbourTable(own_id=1, timeout_s=1.5)
    assert tab.update(rep(2, 10.0, x=1.0))
    assert not tab.update(rep(2, 9.9, x=99.0))  # late datagram, older
    assert not tab.update(rep(2, 10.0, x=99.0))  # duplicate
    assert tab.rejected_old == 2
    assert tab.update(rep(2, 10.2, x=2.0))
    latest = tab.latest(2)
    assert latest is not None and latest.x == 2.0
    assert not tab.update(rep(1, 11.0))  # own reports are not neighbours


def test_select_drops_stale_and_out_of_range_and_reports_ages() -> None:
    tab = NeighbourTable(own_id=1, timeout_s=1.5)
    tab.update(rep(2, 100.0, x=10.0))
    tab.update(rep(3, 98.0, x=5.0))  # 2.2 s old at now=100.2: stale
    tab.update(rep(4, 100.1, x=60.0))  # beyond R = 50
    tab.update(rep(5, 100.5, y=-3.0))  # stamped in the future (skew): age 0
    ns = tab.select(now=100.2, own_xy=(0.0, 0.0), comm_range=50.0)
    assert ns.ids == (2, 5)
    assert ns.p.shape == (2, 2) and ns.v.shape == (2, 2)
    assert np.allclose(ns.age, [0.2, 0.0])
    assert ns.max_age == pytest.approx(0.2)
    assert tab.known() == (2, 4, 5)  # the stale one left the table, out-of-range stays
    empty = NeighbourTable(1, 1.0).select(0.0, (0.0, 0.0), 50.0)
    assert empty.ids == () and empty.p.shape == (0, 2) and empty.max_age == 0.0


def test_range_is_strict() -> None:
    tab = NeighbourTable(own_id=1, timeout_s=1.0)
    tab.update(rep(2, 0.0, x=50.0))
    tab.update(rep(3, 0.0, x=49.999))
    assert tab.select(0.0, (0.0, 0.0), 50.0).ids == (3,)


# -- GCS loss watchdog ----------------------------------------------------------------------
def test_gcs_loss_escalates_once_per_level_and_recovers() -> None:
    wd = GcsLossWatchdog(hold_s=3.0, land_s=15.0, now=0.0)
    wd.heartbeat(1.0)
    assert wd.escalation(3.9) is None
    assert wd.escalation(4.0) == GcsLossLevel.HOLD
    assert wd.escalation(10.0) is None
    assert wd.escalation(16.0) == GcsLossLevel.LAND
    assert wd.escalation(20.0) is None
    wd.heartbeat(20.5)
    assert wd.escalation(20.6) == GcsLossLevel.OK
    assert wd.escalation(23.6) == GcsLossLevel.HOLD  # a new loss fires again
    assert wd.silent_for(23.6) == pytest.approx(3.1)


def test_gcs_loss_jumping_straight_to_land() -> None:
    wd = GcsLossWatchdog(hold_s=1.0, land_s=2.0, now=0.0)
    assert wd.escalation(5.0) == GcsLossLevel.LAND  # never heard: counts from the start


def test_gcs_loss_bad_limits() -> None:
    with pytest.raises(ValueError):
        GcsLossWatchdog(hold_s=5.0, land_s=5.0, now=0.0)


# -- loop stall watchdog --------------------------------------------------------------------
def test_loop_stall_fires_once_per_stall() -> None:
    wd = LoopStallWatchdog(limit_s=0.5, now=0.0)
    for k in range(10):
        wd.beat(k * 0.05)
        assert not wd.check(k * 0.05 + 0.01)
    assert not wd.check(0.45 + 0.49)
    assert wd.check(0.45 + 0.51)
    assert not wd.check(2.0)  # same stall
    wd.beat(3.0)
    assert not wd.check(3.4)
    assert wd.check(3.6) and wd.stalls == 2


def test_watchdog_thread_catches_a_blocked_caller() -> None:
    """The watchdog thread fires even while the beating thread is blocked (not just slow)."""
    wd = LoopStallWatchdog(limit_s=0.1, now=time.monotonic())
    fired = threading.Event()
    late: list[float] = []

    def on_stall(late_by: float) -> None:
        late.append(late_by)
        fired.set()

    th = WatchdogThread(wd, armed=lambda: True, on_stall=on_stall, period_s=0.01)
    th.start()
    try:
        wd.beat(time.monotonic())
        time.sleep(0.3)  # this thread "stalls"; no beats
        assert fired.wait(1.0)
        assert late and late[0] >= 0.1
    finally:
        th.stop()


def test_watchdog_thread_ignores_stalls_when_not_armed() -> None:
    wd = LoopStallWatchdog(limit_s=0.05, now=time.monotonic())
    fired = threading.Event()
    th = WatchdogThread(wd, armed=lambda: False, on_stall=lambda _: fired.set(), period_s=0.01)
    th.start()
    try:
        assert not fired.wait(0.2)
    finally:
        th.stop()


# -- link impairment from the config ----------------------------------------------------------
def test_link_impairment_from_config() -> None:
    from swarmconfig import sitl_swarm
    from swarmlink import configured_impairment

    clean = sitl_swarm(2)
    assert configured_impairment(clean.link) is None
    assert configured_impairment(clean.with_link(delay="0ms", loss="0%").link) is None
    imp = configured_impairment(clean.with_link(delay="200-600ms", loss="10%", seed=3).link)
    assert imp is not None and imp.delay == pytest.approx((0.2, 0.6)) and imp.seed == 3
    assert imp.loss is not None and imp.loss.mean_loss == pytest.approx(0.1)


def test_reported_percentiles_equal_numpy() -> None:
    from collections import deque

    from agent.outbound import _p50_p99

    rng = np.random.default_rng(5)
    assert _p50_p99(deque()) == (0.0, 0.0)
    for n in (1, 2, 7, 400):
        values = deque(rng.exponential(0.05, n).tolist())
        assert np.allclose(_p50_p99(values), np.percentile(list(values), (50, 99)), rtol=1e-12)


# -- the autopilot's health report ------------------------------------------------------------
def _health(**failing: bool) -> SimpleNamespace:
    ok = dict.fromkeys((*HEALTH_FIELDS, "is_armable"), True)
    return SimpleNamespace(**{**ok, **failing})


def test_health_summary_names_the_failing_checks() -> None:
    assert health_summary(_health()) == ((), True, True)
    bad = _health(is_local_position_ok=False, is_home_position_ok=False, is_armable=False)
    assert health_summary(bad) == (("local_position", "home_position"), False, False)


def test_a_snapshot_reports_the_newest_health_summary() -> None:
    ap = Autopilot("udpin://127.0.0.1:14540")
    snap = ap.snapshot()  # no report yet
    assert (snap.health_failing, snap.health_ok, snap.armable) == (
        ("no_health_report",),
        False,
        False,
    )
    ap._health = health_summary(_health(is_gyrometer_calibration_ok=False))
    snap = ap.snapshot()
    assert (snap.health_failing, snap.health_ok, snap.armable) == (
        ("gyrometer_calibration",),
        False,
        True,
    )


class _VelocityCache:
    """MAVSDK's cached velocity of the newest GLOBAL_POSITION_INT, counting the reads."""

    def __init__(self) -> None:
        self.v = SimpleNamespace(north_m_s=1.0, east_m_s=2.0, down_m_s=-0.5)
        self.reads = 0
        self.fail = False

    def velocity_ned(self) -> SimpleNamespace:
        from mavsdk.exceptions import MavsdkError

        self.reads += 1
        if self.fail:
            raise MavsdkError("plugin gone")
        return self.v


def test_a_snapshot_reads_the_velocity_once_per_position_sample() -> None:
    """One GLOBAL_POSITION_INT is one MAVSDK callback (the position's): its velocity is read on
    the caller's thread once per new sample, stamped with that sample's time."""
    ap = Autopilot("udpin://127.0.0.1:14540")
    cache = _VelocityCache()
    ap._telemetry = cache  # type: ignore[assignment]
    assert ap.snapshot().vel_ned == (0.0, 0.0, 0.0) and cache.reads == 0  # no sample yet
    ap._position = SimpleNamespace(
        latitude_deg=47.4, longitude_deg=8.5, absolute_altitude_m=500.0, relative_altitude_m=5.0
    )
    ap._position_t = 10.0
    for _ in range(3):
        snap = ap.snapshot()
    assert (snap.vel_ned, snap.velocity_t, cache.reads) == ((1.0, 2.0, -0.5), 10.0, 1)
    cache.v = SimpleNamespace(north_m_s=3.0, east_m_s=0.0, down_m_s=0.0)
    ap._position_t = 10.05
    assert (ap.snapshot().vel_ned, ap.snapshot().velocity_t, cache.reads) == (
        (3.0, 0.0, 0.0),
        10.05,
        2,
    )
    cache.fail, ap._position_t = True, 10.1  # a failed read keeps the last velocity, and its time
    snap = ap.snapshot()
    assert (snap.vel_ned, snap.velocity_t, snap.position_t) == ((3.0, 0.0, 0.0), 10.05, 10.1)


def test_a_takeoff_waits_for_the_arming_checks_then_gives_up_naming_them() -> None:
    """PX4 is healthy (position, home) ~1.7 s before it is armable: the agent's takeoff waits
    for armable rather than have its arm denied, and past the deadline says what fails."""
    import asyncio

    from duss.errors import AutopilotError

    async def scenario() -> tuple[float, str]:
        ap = Autopilot("udpin://127.0.0.1:14540")
        ap._health = health_summary(_health(is_armable=False))
        loop = asyncio.get_running_loop()
        loop.call_later(0.3, lambda: setattr(ap, "_health", health_summary(_health())))
        waited = await ap.wait_armable(5.0)
        ap._health = health_summary(_health(is_armable=False, is_home_position_ok=False))
        try:
            await ap.wait_armable(0.2)
        except AutopilotError as exc:
            return waited, str(exc)
        return waited, ""

    waited, error = asyncio.run(scenario())
    assert 0.25 <= waited < 5.0
    assert error == "not armable within 0.2 s (failing: home_position)"
