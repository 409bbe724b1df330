"""PX4 ULog import: files built by ulog_writer, parsed by pyulog, scored like CSV logs."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pyulog import ULog

from duss.errors import ConfigError
from flightlog import FlightLogWriter, read_flight
from report import load_ulog, score_run, write_report
from report.cli import main
from report.ulog import find_run_ulogs, read_clock, ulog_with_agent_logs
from tests.report.ulog_writer import ULogBuilder

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
LPOS = [
    ("uint64_t", "timestamp"),
    ("float", "x"),
    ("float", "y"),
    ("float", "z"),
    ("float", "vx"),
    ("float", "vy"),
    ("float", "vz"),
    ("double", "ref_lat"),
    ("double", "ref_lon"),
    ("float", "ref_alt"),
    ("bool", "xy_global"),
]


def make_vehicle(
    path: Path,
    *,
    boot_utc_s: float,
    east_of_origin: float,
    north_local: float,
    sys_id: int,
    with_gps: bool = True,
    with_ref: bool = True,
) -> Path:
    """A 30 s flight: disarmed 0-2 s, takeoff to 10 m, hover in offboard, land at 20-28 s."""
    lat, lon, _ = pymap3d.enu2geodetic(east_of_origin, 0.0, 0.0, LAT0, LON0, ALT0)
    b = ULogBuilder(start_us=0)
    b.params["MAV_SYS_ID"] = sys_id
    b.topic("vehicle_local_position", LPOS)
    b.topic(
        "vehicle_status",
        [("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("uint8_t", "arming_state")],
    )
    b.topic("vehicle_land_detected", [("uint64_t", "timestamp"), ("bool", "landed")])
    b.topic(
        "trajectory_setpoint",
        [("uint64_t", "timestamp"), ("float", "vx"), ("float", "vy"), ("float", "vz")],
    )
    if with_gps:
        b.topic("sensor_gps", [("uint64_t", "timestamp"), ("uint64_t", "time_utc_usec")])
    if not with_ref:
        b.topic(
            "vehicle_global_position",
            [("uint64_t", "timestamp"), ("double", "lat"), ("double", "lon"), ("float", "alt")],
        )
    boot0 = 5_000_000  # the log starts 5 s after boot
    for k in range(300):  # 10 Hz
        t = k * 0.1
        ts = boot0 + k * 100_000
        alt = 0.0 if t < 2 else min(10.0, (t - 2) * 2.0) if t < 20 else max(0.0, 10 - (t - 20) * 2)
        vz_up = 2.0 if 2 <= t < 7 else -2.0 if 20 <= t < 25 else 0.0
        b.add(
            "vehicle_local_position",
            ts,
            north_local,
            0.0,
            -alt,
            0.0,
            0.5,
            -vz_up,
            float(lat) if with_ref else 0.0,
            float(lon) if with_ref else 0.0,
            ALT0,
            with_ref,
        )
        if not with_ref:
            glat, glon, galt = pymap3d.enu2geodetic(
                east_of_origin, north_local, alt, LAT0, LON0, ALT0
            )
            b.add("vehicle_global_position", ts, float(glat), float(glon), float(galt))
        if k % 5 == 0:
            armed = 2 <= t < 28
            nav = 4 if t < 7 else 14 if t < 20 else 18
            b.add("vehicle_status", ts, nav, 2 if armed else 1)
            b.add("vehicle_land_detected", ts, not (2.5 <= t < 25.5))
            b.add("trajectory_setpoint", ts, 0.1, 0.5, -vz_up)
            if with_gps:
                b.add("sensor_gps", ts, int((boot_utc_s + ts * 1e-6) * 1e6))
    return b.write(path)


def test_builder_output_parses_with_pyulog(tmp_path: Path) -> None:
    p = make_vehicle(
        tmp_path / "a.ulg", boot_utc_s=1.7e9, east_of_origin=0.0, north_local=0.0, sys_id=1
    )
    u = ULog(str(p))
    lp = u.get_dataset("vehicle_local_position")
    assert len(lp.data["timestamp"]) == 300 and u.initial_parameters["MAV_SYS_ID"] == 1
    v = load_ulog(p)
    assert v.sys_id == 1 and v.utc_offset_s == pytest.approx(1.7e9, abs=1e-3)
    assert v.columns["mode"][0] == "hold" and v.columns["mode"][100] == "offboard"


def test_two_ulogs_share_frame_and_clock(tmp_path: Path) -> None:
    # vehicle 2 booted 100 s later (UTC), its EKF origin 10 m east, it sits 5 m north locally:
    # in the shared frame it is at (10, 5) while vehicle 1 is at (0, 0); same altitude profile
    a = make_vehicle(
        tmp_path / "v1.ulg", boot_utc_s=1.7e9, east_of_origin=0.0, north_local=0.0, sys_id=1
    )
    b = make_vehicle(
        tmp_path / "v2.ulg",
        boot_utc_s=1.7e9 - 100.0,
        east_of_origin=10.0,
        north_local=5.0,
        sys_id=2,
    )
    out = tmp_path / "rep"
    m = write_report([a, b], out)
    assert m.vehicles == (1, 2)
    # vehicle 2's log starts 100 s earlier on the shared clock: logs do not overlap in time
    assert m.duration_s == pytest.approx(129.9, abs=0.01)
    assert m.min_separation_m is None  # never both logging at once
    assert m.all_landed_disarmed
    assert (out / "vehicle-1.csv").is_file() and (out / "report.md").is_file()
    text = (out / "report.md").read_text()
    assert "PX4 ULog" in text


def test_overlapping_ulogs_score_separation(tmp_path: Path) -> None:
    a = make_vehicle(
        tmp_path / "v1.ulg", boot_utc_s=1.7e9, east_of_origin=0.0, north_local=0.0, sys_id=1
    )
    b = make_vehicle(
        tmp_path / "v2.ulg", boot_utc_s=1.7e9 + 0.05, east_of_origin=10.0, north_local=5.0, sys_id=2
    )
    m = score_run([a, b])
    assert m.min_separation_m == pytest.approx(math.hypot(10.0, 5.0), abs=0.01)
    assert m.collisions == 0 and m.all_landed_disarmed
    assert m.steady_formation_error_m is None  # PX4 logs no slots
    assert any("formation metrics n/a" in n for n in m.notes)


def test_ulog_without_gps_time_says_clocks_not_shared(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = make_vehicle(
        tmp_path / "v1.ulg",
        boot_utc_s=0,
        east_of_origin=0.0,
        north_local=0.0,
        sys_id=3,
        with_gps=False,
    )
    assert main([str(a)]) == 0
    out = tmp_path / "v1-report"
    assert (out / "vehicle-3.csv").is_file()
    assert "clocks not shared" in (out / "report.md").read_text()
    capsys.readouterr()


def test_broken_ulog_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "x.ulg"
    p.write_bytes(b"not a ulog at all")
    with pytest.raises(ConfigError, match=r"x\.ulg"):
        score_run([p])
    empty = ULogBuilder()
    empty.topic(
        "vehicle_status",
        [("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("uint8_t", "arming_state")],
    )
    empty.add("vehicle_status", 1000, 4, 1)
    q = empty.write(tmp_path / "y.ulg")
    with pytest.raises(ConfigError, match="no vehicle_local_position"):
        score_run([q])


def test_global_position_when_no_ekf_origin(tmp_path: Path) -> None:
    a = make_vehicle(
        tmp_path / "v1.ulg",
        boot_utc_s=1.7e9,
        east_of_origin=0.0,
        north_local=0.0,
        sys_id=1,
        with_ref=False,
    )
    b = make_vehicle(
        tmp_path / "v2.ulg",
        boot_utc_s=1.7e9,
        east_of_origin=6.0,
        north_local=8.0,
        sys_id=2,
        with_ref=False,
    )
    m = score_run([a, b])
    assert m.min_separation_m == pytest.approx(10.0, abs=0.01)


# ------------------------------------------------------------------ a real PX4 ULog
REAL = Path(__file__).parent / "data" / "px4-sih-hop"  # tests/report/make_px4_ulog.py


def test_a_real_px4_ulog_reads_and_scores(tmp_path: Path) -> None:
    """Real PX4 v1.16 SIH: take off to 3 m, 3 s at 1 m/s north in offboard, land, disarm."""
    v = load_ulog(REAL / "vehicle-1.ulg")
    assert v.sys_id == 1 and v.utc_offset_s is None  # SIH logs no GPS UTC time
    assert v.ref is not None
    e, n, _ = pymap3d.geodetic2enu(v.ref[0], v.ref[1], v.ref[2], LAT0, LON0, ALT0)
    assert math.hypot(e, n) < 1.0  # the EKF origin is the SIH home given before boot
    modes = v.columns["mode"]
    changes = [modes[0]] + [modes[k] for k in range(1, len(modes)) if modes[k] != modes[k - 1]]
    assert changes[:6] == ["hold", "takeoff", "hold", "offboard", "hold", "land"], changes
    assert 2.0 < float(np.nanmax(v.columns["z"])) < 3.5
    offboard = modes == "offboard"
    moved = v.columns["y"][offboard][-1] - v.columns["y"][offboard][0]
    assert 1.5 < moved < 3.5, moved  # north, ENU y
    m = write_report([REAL / "vehicle-1.ulg"], tmp_path / "rep")
    assert m.vehicles == (1,) and m.all_landed_disarmed
    assert 25.0 < m.duration_s < 35.0
    assert not m.formation_logged and m.steady_formation_error_m is None
    assert "not judged" in m.summary() and "MISSED" not in m.summary()
    assert "PX4 ULogs hold none" in (tmp_path / "rep" / "report.md").read_text()


def test_the_sitl_clock_places_a_real_ulog_on_wall_time() -> None:
    a, b = read_clock(REAL / "clock.csv")
    assert 0.95 < b < 1.05  # PX4's lockstep clock runs about 1 % slow here
    pairs = np.loadtxt(REAL / "clock.csv", delimiter=",", skiprows=1, ndmin=2)
    assert np.allclose(a + b * pairs[:, 1], pairs[:, 0], atol=0.05)


def test_ulog_of_a_px4_run_carries_the_agents_slots(tmp_path: Path) -> None:
    """A --px4 run directory: the agent's log says when the vehicle was in formation; the
    merged log holds PX4's positions with those columns at the same wall-clock times."""
    run = tmp_path / "run"
    logs = run / "px4" / "vehicle-1" / "log" / "2026-01-01"
    logs.mkdir(parents=True)
    shutil.copyfile(REAL / "vehicle-1.ulg", logs / "10_00_00.ulg")
    shutil.copyfile(REAL / "clock.csv", run / "px4" / "vehicle-1" / "clock.csv")
    a, b = read_clock(REAL / "clock.csv")
    boot = load_ulog(REAL / "vehicle-1.ulg").t_boot
    epoch = a + b * boot[0] - 3.0  # the agents' t = 0, 3 s before PX4's log starts
    t_in, t_out = 15.0, 20.0  # agent t: in formation between these
    with FlightLogWriter(run / "vehicle-1.csv", ["offset_x", "offset_y"], vehicle=1) as w:
        for k in range(0, 400):
            t = k * 0.1
            inside = t_in <= t < t_out
            w.write(
                {
                    "t": t,
                    "x": 0.0,
                    "y": 0.0,
                    "z": 0.0,
                    "state": "formation" if inside else "hovering",
                    "formation": "line" if inside else "",
                    "offset_x": 0.0 if inside else None,
                    "offset_y": 0.0 if inside else None,
                }
            )
    assert [r.vehicle for r in find_run_ulogs(run)] == [1]
    out, notes = ulog_with_agent_logs(run, tmp_path / "merged", epoch, (LAT0, LON0, ALT0))
    assert notes == []
    merged = read_flight(out)[1]
    states = merged["state"]
    t = merged.t
    inside = np.array([s == "formation" for s in states])
    assert inside.any()
    assert t[inside].min() == pytest.approx(t_in, abs=0.15)
    assert t[inside].max() == pytest.approx(t_out, abs=0.15)
    assert np.nanmax(merged["z"]) > 2.0  # PX4's altitude, not the agent's zeros
