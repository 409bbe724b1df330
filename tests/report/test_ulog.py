"""PX4 ULog import: files built by ulog_writer, parsed by pyulog, scored like CSV logs."""

from __future__ import annotations

import math
from pathlib import Path

import pymap3d
import pytest
from pyulog import ULog

from duss.errors import ConfigError
from report import load_ulog, score_run, write_report
from report.cli import main

from .ulog_writer import ULogBuilder

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
LPOS = [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z"),
        ("float", "vx"), ("float", "vy"), ("float", "vz"), ("double", "ref_lat"),
        ("double", "ref_lon"), ("float", "ref_alt"), ("bool", "xy_global")]


def make_vehicle(path: Path, *, boot_utc_s: float, east_of_origin: float, north_local: float,
                 sys_id: int, with_gps: bool = True, with_ref: bool = True) -> Path:
    """A 30 s flight: disarmed 0-2 s, takeoff to 10 m, hover in offboard, land at 20-28 s."""
    lat, lon, _ = pymap3d.enu2geodetic(east_of_origin, 0.0, 0.0, LAT0, LON0, ALT0)
    b = ULogBuilder(start_us=0)
    b.params["MAV_SYS_ID"] = sys_id
    b.topic("vehicle_local_position", LPOS)
    b.topic("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                               ("uint8_t", "arming_state")])
    b.topic("vehicle_land_detected", [("uint64_t", "timestamp"), ("bool", "landed")])
    b.topic("trajectory_setpoint", [("uint64_t", "timestamp"), ("float", "vx"), ("float", "vy"),
                                    ("float", "vz")])
    if with_gps:
        b.topic("sensor_gps", [("uint64_t", "timestamp"), ("uint64_t", "time_utc_usec")])
    if not with_ref:
        b.topic("vehicle_global_position", [("uint64_t", "timestamp"), ("double", "lat"),
                                            ("double", "lon"), ("float", "alt")])
    boot0 = 5_000_000  # the log starts 5 s after boot
    for k in range(300):  # 10 Hz
        t = k * 0.1
        ts = boot0 + k * 100_000
        alt = 0.0 if t < 2 else min(10.0, (t - 2) * 2.0) if t < 20 else max(0.0, 10 - (t - 20) * 2)
        vz_up = 2.0 if 2 <= t < 7 else -2.0 if 20 <= t < 25 else 0.0
        b.add("vehicle_local_position", ts, north_local, 0.0, -alt, 0.0, 0.5, -vz_up,
              float(lat) if with_ref else 0.0, float(lon) if with_ref else 0.0, ALT0, with_ref)
        if not with_ref:
            glat, glon, galt = pymap3d.enu2geodetic(east_of_origin, north_local, alt,
                                                    LAT0, LON0, ALT0)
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
    p = make_vehicle(tmp_path / "a.ulg", boot_utc_s=1.7e9, east_of_origin=0.0, north_local=0.0,
                     sys_id=1)
    u = ULog(str(p))
    lp = u.get_dataset("vehicle_local_position")
    assert len(lp.data["timestamp"]) == 300 and u.initial_parameters["MAV_SYS_ID"] == 1
    v = load_ulog(p)
    assert v.sys_id == 1 and v.utc_offset_s == pytest.approx(1.7e9, abs=1e-3)
    assert v.columns["mode"][0] == "hold" and v.columns["mode"][100] == "offboard"


def test_two_ulogs_share_frame_and_clock(tmp_path: Path) -> None:
    # vehicle 2 booted 100 s later (UTC), its EKF origin 10 m east, it sits 5 m north locally:
    # in the shared frame it is at (10, 5) while vehicle 1 is at (0, 0); same altitude profile
    a = make_vehicle(tmp_path / "v1.ulg", boot_utc_s=1.7e9, east_of_origin=0.0,
                     north_local=0.0, sys_id=1)
    b = make_vehicle(tmp_path / "v2.ulg", boot_utc_s=1.7e9 - 100.0, east_of_origin=10.0,
                     north_local=5.0, sys_id=2)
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
    a = make_vehicle(tmp_path / "v1.ulg", boot_utc_s=1.7e9, east_of_origin=0.0,
                     north_local=0.0, sys_id=1)
    b = make_vehicle(tmp_path / "v2.ulg", boot_utc_s=1.7e9 + 0.05, east_of_origin=10.0,
                     north_local=5.0, sys_id=2)
    m = score_run([a, b])
    assert m.min_separation_m == pytest.approx(math.hypot(10.0, 5.0), abs=0.01)
    assert m.collisions == 0 and m.all_landed_disarmed
    assert m.steady_formation_error_m is None  # PX4 logs no slots
    assert any("formation metrics n/a" in n for n in m.notes)


def test_ulog_without_gps_time_says_clocks_not_shared(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    a = make_vehicle(tmp_path / "v1.ulg", boot_utc_s=0, east_of_origin=0.0, north_local=0.0,
                     sys_id=3, with_gps=False)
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
    empty.topic("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                                   ("uint8_t", "arming_state")])
    empty.add("vehicle_status", 1000, 4, 1)
    q = empty.write(tmp_path / "y.ulg")
    with pytest.raises(ConfigError, match="no vehicle_local_position"):
        score_run([q])


def test_global_position_when_no_ekf_origin(tmp_path: Path) -> None:
    a = make_vehicle(tmp_path / "v1.ulg", boot_utc_s=1.7e9, east_of_origin=0.0,
                     north_local=0.0, sys_id=1, with_ref=False)
    b = make_vehicle(tmp_path / "v2.ulg", boot_utc_s=1.7e9, east_of_origin=6.0,
                     north_local=8.0, sys_id=2, with_ref=False)
    m = score_run([a, b])
    assert m.min_separation_m == pytest.approx(10.0, abs=0.01)
