"""Metrics against hand-computed cases (docs/metrics.md definitions)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightlog import read_flight
from report import compute, dominant_frequency, formation_error, score_run
from tests.report.synth import LINE3, formation_row, write_flight

IDS = (1, 2, 3)
CENTRE = (100.0, 50.0)


def test_constant_offset_error_is_exact(tmp_path: Path) -> None:
    # vehicle 1 is 0.3 m east of its slot, vehicle 2 0.3 m west, vehicle 3 exact:
    # centred errors (0.3, -0.3, 0) -> e_F = sqrt((0.09 + 0.09 + 0) / 3) = sqrt(0.06)
    err = {1: (0.3, 0.0), 2: (-0.3, 0.0), 3: (0.0, 0.0)}

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        return formation_row(CENTRE[0] + o[0] + err[vid][0], CENTRE[1] + o[1] + err[vid][1], o)

    write_flight(tmp_path, IDS, 20.0, row)
    m = score_run(tmp_path)
    assert len(m.phases) == 1
    p = m.phases[0]
    assert p.threshold_m == pytest.approx(0.8)  # max(0.05 * 16 m diameter, 0.5)
    assert p.settling_time_s == pytest.approx(0.0, abs=1e-9)
    assert m.steady_formation_error_m == pytest.approx(math.sqrt(0.06), abs=1e-6)
    assert m.steady_formation_error_rot_m is not None
    assert m.steady_formation_error_rot_m <= m.steady_formation_error_m + 1e-9
    assert m.velocity_consensus_error_mps == pytest.approx(0.0, abs=1e-9)
    # edges of a 3-line: 1-2 and 2-3 (8 m); 1-3 (16 m) is not an edge; deviations -0.6, +0.3
    assert m.oscillation_edge_rms_m == pytest.approx(math.sqrt((0.36 + 0.09) / 2), abs=1e-6)
    assert m.collisions == 0 and m.min_separation_m == pytest.approx(7.4, abs=1e-6)


def test_rotated_formation_kabsch_is_zero() -> None:
    th = math.radians(10.0)
    o = np.array([LINE3[i] for i in IDS])
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    p = (o @ rot.T) + np.array(CENTRE)
    x, y = np.repeat(p[:, :1], 4, 1), np.repeat(p[:, 1:], 4, 1)  # 4 identical instants
    ox, oy = np.repeat(o[:, :1], 4, 1), np.repeat(o[:, 1:], 4, 1)
    e, e_rot = formation_error(x, y, ox, oy, np.ones_like(x, dtype=bool))
    chord = 8.0 * 2 * math.sin(th / 2)  # each end vehicle is this far from its slot
    assert e == pytest.approx(np.full(4, math.sqrt(2 * chord**2 / 3)), abs=1e-9)
    assert e_rot == pytest.approx(np.zeros(4), abs=1e-9)


def test_fewer_than_two_vehicles_gives_no_error() -> None:
    x = np.array([[1.0, 2.0], [np.nan, 5.0]])
    e, _ = formation_error(x, x, x, x, np.isfinite(x))
    assert np.isnan(e[0]) and e[1] == pytest.approx(0.0)


def test_settling_time_after_exponential_decay(tmp_path: Path) -> None:
    # vehicle 1 starts 4 m off its slot (east), decaying with tau = 3 s; others exact.
    # centred error of vehicle i: d_i - mean d; e_F = a(t) * sqrt(((2/3)^2 + 2 (1/3)^2) / 3)
    tau, a0, t_cmd = 3.0, 4.0, 5.0
    k = math.sqrt(((2 / 3) ** 2 + 2 * (1 / 3) ** 2) / 3)
    thr = 0.8

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        if t < t_cmd:  # hovering, not yet in formation
            return formation_row(
                CENTRE[0] + o[0] + (a0 if vid == 1 else 0.0),
                CENTRE[1] + o[1],
                o,
                state="hovering",
                formation="",
            )
        a = a0 * math.exp(-(t - t_cmd) / tau) if vid == 1 else 0.0
        return formation_row(CENTRE[0] + o[0] + a, CENTRE[1] + o[1], o)

    write_flight(
        tmp_path, IDS, 40.0, row, events=((t_cmd, "formation", "line spacing=8 heading=0"),)
    )
    m = score_run(tmp_path)
    expected = tau * math.log(a0 * k / thr)  # e_F(t) = thr
    assert len(m.settling_times_s) == 1
    ts = m.settling_times_s[0]
    assert ts is not None and expected <= ts + 0.05 <= expected + 0.15 + 0.05  # next grid point
    assert m.phases[0].start_s == pytest.approx(t_cmd, abs=1e-6)


def test_settling_requires_five_seconds_below(tmp_path: Path) -> None:
    # error dips below the threshold for 3 s (t 10..13), goes back up, then settles at t = 20
    def err(t: float) -> float:
        if 10.0 <= t < 13.0 or t >= 20.0:
            return 0.6
        return 3.0

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        d = err(t) * (1.0 if vid == 1 else -1.0 if vid == 3 else 0.0)
        return formation_row(
            CENTRE[0] + o[0] + d, CENTRE[1] + o[1], o, state="formation" if t >= 5.0 else "hovering"
        )

    write_flight(tmp_path, IDS, 40.0, row, events=((5.0, "formation", "line"),))
    m = score_run(tmp_path)
    e_low = 0.6 * math.sqrt(2 / 3)  # centred errors (0.6, 0, -0.6)
    assert m.settling_times_s[0] == pytest.approx(15.0, abs=0.11)
    assert m.steady_formation_error_m == pytest.approx(e_low, abs=1e-3)
    assert m.phases[0].max_error_m == pytest.approx(3.0 * math.sqrt(2 / 3), abs=1e-3)


def test_never_settles(tmp_path: Path) -> None:
    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        return formation_row(CENTRE[0] + o[0] + (5.0 if vid == 1 else 0.0), CENTRE[1], o)

    write_flight(tmp_path, IDS, 20.0, row)
    m = score_run(tmp_path)
    assert m.settling_times_s == (None,) and m.steady_formation_error_m is None
    assert m.max_settling_time_s is None


def test_phases_from_formation_column_change(tmp_path: Path) -> None:
    # line until t = 20, then a triangle (new slots, new shape name): two phases, no events
    tri = {1: (-4.0, -2.309), 2: (4.0, -2.309), 3: (0.0, 4.619)}

    def row(vid: int, t: float) -> dict:
        if t < 20.0:
            o = LINE3[vid]
            return formation_row(o[0], o[1], o)
        o = tri[vid]
        return formation_row(o[0] + 0.1, o[1], o, formation="triangle")

    write_flight(tmp_path, IDS, 40.0, row)
    m = score_run(tmp_path)
    assert [p.formation for p in m.phases] == ["line", "triangle"]
    assert m.phases[1].start_s == pytest.approx(20.0, abs=0.11)
    assert m.settling_times_s == pytest.approx((0.0, 0.0), abs=0.11)


def test_collision_rising_edges_at_known_times(tmp_path: Path) -> None:
    # vehicle 2 flies east along y = 0 and passes 2 m north of vehicle 1 at t = 10 and again
    # at t = 30; distance <= 3 m while |x| <= sqrt(5): two events, min 2 m.
    def pos2(t: float) -> float:
        return (t - 10.0) if t < 20.0 else (30.0 - t)

    def row(vid: int, t: float) -> dict:
        if vid == 1:
            return formation_row(0.0, 0.0, (0.0, 0.0))
        if vid == 2:
            return formation_row(pos2(t), 2.0, (0.0, 2.0), vx=1.0 if t < 20 else -1.0)
        return formation_row(100.0, 100.0, (100.0, 100.0))

    write_flight(tmp_path, IDS, 40.0, row)
    m = score_run(tmp_path)
    assert m.collisions == 2
    first, second = m.collision_events
    assert first.vehicles == (1, 2) and second.vehicles == (1, 2)
    assert first.t_s == pytest.approx(10.0 - math.sqrt(5), abs=0.11)
    assert second.t_s == pytest.approx(30.0 - math.sqrt(5), abs=0.11)
    assert first.duration_s == pytest.approx(2 * math.sqrt(5), abs=0.21)
    assert m.min_separation_m == pytest.approx(2.0, abs=1e-6)
    assert m.min_separation_pair == (1, 2)
    assert m.min_separation_t_s == pytest.approx(10.0, abs=0.06)


def test_ground_vehicles_do_not_count_for_separation(tmp_path: Path) -> None:
    # two vehicles parked 2 m apart on the ground, both take off vertically at t = 5 and
    # climb apart in z, then one flies away: parked time not a collision; airborne time is.
    def row(vid: int, t: float) -> dict:
        air = t >= 5.0
        z = 0.0 if not air else min(10.0, (t - 5.0) * 2.0) * (1.0 if vid == 1 else 1.5)
        return formation_row(
            0.0 if vid == 1 else 2.0,
            0.0,
            (0.0, 0.0),
            z=z,
            in_air=air,
            armed=air,
            state="taking_off" if air else "idle",
            formation="",
        )

    write_flight(tmp_path, (1, 2), 15.0, row)
    m = score_run(tmp_path)
    assert m.collisions == 1 and m.collision_events[0].t_s == pytest.approx(5.0, abs=0.11)
    assert m.min_separation_m == pytest.approx(2.0, abs=0.01)  # first airborne grid sample


def test_velocity_consensus_error(tmp_path: Path) -> None:
    # all in formation and settled; vehicle 1 flies 0.3 m/s faster east than the others: its
    # position error grows slowly but stays under the threshold over 10 s
    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        v = 1.3 if vid == 1 else 1.0
        return formation_row(o[0] + t + (0.03 * t if vid == 1 else 0.0), o[1], o, vx=v)

    write_flight(tmp_path, IDS, 10.0, row)
    m = score_run(tmp_path)
    # centred velocities (0.2, -0.1, -0.1): sqrt((0.04 + 0.01 + 0.01) / 3)
    assert m.velocity_consensus_error_mps == pytest.approx(math.sqrt(0.02), abs=1e-6)


def test_oscillation_frequency_and_amplitude(tmp_path: Path) -> None:
    # e_F = k * (1.0 + 0.4 sin(2 pi 0.2 t)) exactly: error vector s(t) * w with w centred
    f0, amp = 0.2, 0.4
    w = {1: (0.5, 0.0), 2: (-0.5, 0.0), 3: (0.0, 0.0)}
    k = math.sqrt((0.25 + 0.25) / 3)

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        s = 1.0 + amp * math.sin(2 * math.pi * f0 * t)
        return formation_row(o[0] + s * w[vid][0], o[1] + s * w[vid][1], o)

    write_flight(tmp_path, IDS, 50.0, row)
    m = score_run(tmp_path)
    assert m.oscillation_freq_hz == pytest.approx(f0, abs=0.02)
    assert m.oscillation_amp_m == pytest.approx(amp * k, rel=0.1)


def test_dominant_frequency_pure_sine() -> None:
    hz = 10.0
    t = np.arange(500) / hz  # 50 s: 0.3 Hz sits on a bin
    f, a = dominant_frequency(1.0 + 0.25 * np.sin(2 * np.pi * 0.3 * t), hz) or (0.0, 0.0)
    assert f == pytest.approx(0.3, abs=1e-9) and a == pytest.approx(0.25, rel=0.01)
    assert dominant_frequency(np.ones(5), hz) is None
    assert dominant_frequency(np.ones(100), hz) is None


def test_target_error_at_end_of_goto(tmp_path: Path) -> None:
    # formation flies from centroid (0, 0) to the target (50, 0) at 2.5 m/s from t = 10,
    # stopping 1.5 m short; then a land command ends formation at t = 40
    target = (50.0, 0.0)

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        cx = 0.0 if t < 10.0 else min(48.5, 2.5 * (t - 10.0))
        if t >= 40.0:
            return formation_row(cx + o[0], o[1], o, state="landing", formation="line")
        tgt = (0.0, 0.0) if t < 10.0 else target
        return formation_row(cx + o[0], o[1], o, target=tgt)

    write_flight(tmp_path, IDS, 45.0, row)
    m = score_run(tmp_path)
    assert len(m.gotos) == 1
    g = m.gotos[0]
    assert g.target == (50.0, 0.0) and g.start_distance_m == pytest.approx(50.0, abs=0.3)
    assert m.target_error_m == pytest.approx(1.5, abs=1e-6)
    assert g.end_s == pytest.approx(40.0, abs=0.15)


def test_target_error_over_one_vehicle_set_when_landing_starts_unevenly(tmp_path: Path) -> None:
    """Issue 13: the formation sits exactly on the goto target; at the end the vehicles switch
    to landing 0.3 s apart (vehicle 3 first). The goto is scored over the vehicles that flew it,
    all three, up to the last sample where all three are in formation: error 0, not the 4 m
    that the centroid of vehicles 1 and 2 alone is off the target."""
    target = (30.0, 20.0)
    land_at = {3: 40.0, 1: 40.3, 2: 40.6}

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        cx, cy = target  # already there: the goto commanded at t = 10 has nothing to do
        if t >= land_at[vid]:
            return formation_row(cx + o[0], cy + o[1], o, state="landing")
        return formation_row(cx + o[0], cy + o[1], o, target=target if t >= 10.0 else (0, 0))

    write_flight(tmp_path, IDS, 45.0, row, events=((10.0, "goto", "x=30 y=20"),))
    m = score_run(tmp_path)
    assert len(m.gotos) == 1
    g = m.gotos[0]
    assert m.target_error_m == pytest.approx(0.0, abs=1e-9)
    assert g.end_s == pytest.approx(40.0, abs=0.15)  # the last sample with all three in formation
    # the last formation phase is scored over the same three vehicles, and its samples end there
    last = m.phases[-1]
    assert last.vehicles == (1, 2, 3) and last.end_s == pytest.approx(40.0, abs=0.15)
    assert last.max_error_m == pytest.approx(0.0, abs=1e-9)


def test_landed_and_disarmed_from_last_rows(tmp_path: Path) -> None:
    def row(vid: int, t: float) -> dict:
        down = t > 8.0 and vid != 3  # vehicle 3 still armed in the air at the end
        return formation_row(
            vid * 10.0,
            0.0,
            (0.0, 0.0),
            armed=not down,
            in_air=not down,
            z=0.0 if down else 10.0,
            state="landed" if down else "hold",
        )

    write_flight(tmp_path, IDS, 10.0, row)
    m = score_run(tmp_path)
    assert m.landed_disarmed == {1: True, 2: True, 3: False}
    assert m.all_landed_disarmed is False


def test_unaligned_logs_are_resampled(tmp_path: Path) -> None:
    # a formation moving at constant velocity; vehicles log at 20 Hz with different offsets,
    # vehicle 2 at 13 Hz: linear interpolation is exact, e_F is zero
    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        return formation_row(o[0] + 2.0 * t, o[1] - 1.0 * t, o, vx=2.0, vy=-1.0)

    write_flight(tmp_path / "a", (1, 3), 20.0, row, rate=20.0)
    write_flight(tmp_path / "a", (2,), 20.0, row, rate=13.0)
    f = read_flight(tmp_path / "a")
    an = compute(f)
    e = an.series.e_f
    assert np.nanmax(e) == pytest.approx(0.0, abs=1e-5)
    assert an.metrics.steady_formation_error_m == pytest.approx(0.0, abs=1e-5)


def test_control_and_link_figures(tmp_path: Path) -> None:
    def row(vid: int, t: float) -> dict:
        r = formation_row(vid * 10.0, 0.0, (vid * 10.0, 0.0))
        r.update(
            loop_period=0.05 if int(t * 20) % 10 else 0.08,
            missed_deadlines=int(t),
            nbr_age_max=0.1,
            neighbours="1;2;3",
        )
        return r

    write_flight(tmp_path, IDS, 10.0, row)
    m = score_run(tmp_path)
    c = m.control[1]
    assert c["period_p50_ms"] == pytest.approx(50.0) and c["period_max_ms"] == pytest.approx(80.0)
    assert c["missed_deadlines"] == 9.0
    assert m.link[2]["nbr_age_p99_s"] == pytest.approx(0.1)
    assert m.link[2]["neighbours_min"] == 3.0


def test_offset_columns_preferred_over_absolute_slots(tmp_path: Path) -> None:
    # agents log slot_x/slot_y = target + o_i and offset_x/offset_y = o_i; vehicle 3 still has
    # the old target (a goto that reached it late): the formation itself is exact
    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        tgt = (20.0, 0.0) if vid != 3 else (0.0, 0.0)
        r = formation_row(o[0] + 5.0, o[1], (tgt[0] + o[0], tgt[1] + o[1]), target=tgt)
        r.update(offset_x=o[0], offset_y=o[1])
        return r

    write_flight(tmp_path / "a", IDS, 10.0, row, extra_columns=("offset_x", "offset_y"))
    m = score_run(tmp_path / "a")
    assert m.steady_formation_error_m == pytest.approx(0.0, abs=1e-9)
    assert any("offset_x/offset_y" in n for n in m.notes)

    def row_no_offsets(vid: int, t: float) -> dict:
        r = row(vid, t)
        del r["offset_x"], r["offset_y"]
        return r

    write_flight(tmp_path / "b", IDS, 10.0, row_no_offsets)
    mb = score_run(tmp_path / "b")
    # absolute slots: vehicle 3's slot 20 m off; centred error (20/3, 20/3, -40/3) in x
    e = math.sqrt(((20 / 3) ** 2 * 2 + (40 / 3) ** 2) / 3)
    assert mb.phases[0].max_error_m == pytest.approx(e, abs=1e-6)


def test_rejected_commands_are_not_boundaries_or_gotos(tmp_path: Path) -> None:
    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        return formation_row(o[0], o[1], o, target=(0.0, 0.0) if t < 10 else (20.0, 0.0))

    write_flight(
        tmp_path,
        IDS,
        20.0,
        row,
        events=(
            (5.0, "command", "set_formation id=4 rejected: not hovering"),
            (5.0, "command", "goto id=5 rejected: not in formation"),
            (10.0, "goto", "x=20 y=0 speed=3"),
        ),
    )
    m = score_run(tmp_path)
    assert len(m.phases) == 1 and m.phases[0].start_s == pytest.approx(0.0, abs=0.15)
    assert m.oscillation_freq_hz is None  # a perfect formation has no oscillation
    assert [g.target for g in m.gotos] == [(20.0, 0.0)]
    assert m.target_error_m == pytest.approx(20.0, abs=1e-6)  # it never moved


def test_targets_and_summary(tmp_path: Path) -> None:
    import dataclasses

    err = {1: (0.3, 0.0), 2: (-0.3, 0.0), 3: (0.0, 0.0)}  # e_F = 0.245 m

    def row(vid: int, t: float) -> dict:
        o = LINE3[vid]
        landed = t > 15.0
        return formation_row(
            o[0] + err[vid][0],
            o[1],
            o,
            armed=not landed,
            in_air=not landed,
            state="landed" if landed else "formation",
        )

    write_flight(tmp_path, IDS, 16.0, row)
    m = score_run(tmp_path)
    assert m.passed() and m.failures() == [] and not m.impaired()
    assert "targets                 met" in m.summary()
    assert m.failures(max_steady_error_m=0.2) == ["steady formation error 0.245 m > 0.2 m"]
    imp = dataclasses.replace(
        m,
        conditions={"link_delay": "200-600ms", "link_loss": "none"},
        steady_formation_error_m=0.8,
        collisions=1,
    )
    assert imp.impaired() and imp.failures() == ["1 collision event(s)"]
    assert "MISSED" in imp.summary()
