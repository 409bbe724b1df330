"""The reader: typing, validation, truncated tails, joining files and resampling onto one grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightlog import (
    REQUIRED_COLUMNS,
    EventLogWriter,
    FlightLogError,
    FlightLogWriter,
    read_flight,
    vehicle_log_path,
)


def _write(run: Path, vid: int, ts: np.ndarray, **cols: object) -> None:
    with FlightLogWriter(vehicle_log_path(run, vid), vehicle=vid) as w:
        for k, t in enumerate(ts):
            row = {"t": float(t)}
            for name, val in cols.items():
                row[name] = val[k] if isinstance(val, (list, np.ndarray)) else val
            w.write(row)


def test_columns_are_typed(tmp_path: Path) -> None:
    ts = np.arange(5) * 0.05
    _write(
        tmp_path,
        2,
        ts,
        x=ts * 2,
        armed=[True, True, False, True, True],
        mode="offboard",
        neighbours="1;3",
        in_air=True,
    )
    f = read_flight(tmp_path)
    v = f[2]
    assert f.ids == (2,) and len(v) == 5
    assert v["x"].dtype == float and np.allclose(v["x"], ts * 2)
    assert v["armed"].dtype == bool and v["armed"].tolist() == [True, True, False, True, True]
    assert v["mode"][0] == "offboard" and v["neighbours"][0] == "1;3"
    assert np.isnan(v["vx"]).all() and not v.has("vx") and v.has("x")


def test_missing_required_column_is_named(tmp_path: Path) -> None:
    p = tmp_path / "log.csv"
    cols = [c for c in REQUIRED_COLUMNS if c != "slot_x"]
    p.write_text(",".join(cols) + "\n")
    with pytest.raises(FlightLogError, match="slot_x"):
        read_flight(p)


def test_garbage_cell_is_located(tmp_path: Path) -> None:
    p = tmp_path / "vehicle-1.csv"
    with FlightLogWriter(p, vehicle=1) as w:
        w.write({"t": 0.0, "x": 1.0})
    text = p.read_text().replace(",1,", ",1,", 1)
    lines = text.splitlines()
    cells = lines[1].split(",")
    cells[4] = "abc"
    p.write_text(lines[0] + "\n" + ",".join(cells) + "\n")
    with pytest.raises(FlightLogError, match=r"vehicle-1.csv:2:x: not a number"):
        read_flight(p)


def test_truncated_last_line_is_dropped_with_a_warning(tmp_path: Path) -> None:
    _write(tmp_path, 1, np.arange(3) * 0.1, x=1.0)
    p = vehicle_log_path(tmp_path, 1)
    p.write_text(p.read_text() + "0.3,1,offb")
    f = read_flight(tmp_path)
    assert len(f[1]) == 3 and any("incomplete" in w for w in f.warnings)


def test_vehicle_id_mismatch_and_empty_dir(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "vehicle-1.csv", vehicle=2) as w:
        w.write({"t": 0.0})
    with pytest.raises(FlightLogError, match="file name says vehicle 1"):
        read_flight(tmp_path)
    with pytest.raises(FlightLogError, match="no vehicle logs"):
        read_flight(tmp_path / "..." if False else _empty(tmp_path))
    with pytest.raises(FlightLogError, match="no such"):
        read_flight(tmp_path / "nope")


def _empty(tmp_path: Path) -> Path:
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_restarted_agent_files_are_joined(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "a.csv", vehicle=1) as w:
        w.write({"t": 2.0, "x": 2.0})
    with FlightLogWriter(tmp_path / "b.csv", vehicle=1) as w:
        w.write({"t": 1.0, "x": 1.0})
    f = read_flight([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert f[1].t.tolist() == [1.0, 2.0] and f[1]["x"].tolist() == [1.0, 2.0]


def test_resample_interpolates_inside_data_only(tmp_path: Path) -> None:
    # vehicle 1: 20 Hz from 0 to 2 s; vehicle 2: 20 Hz offset 0.013 s, from 1 to 4 s, gap 2.0-3.2
    t1 = np.arange(41) * 0.05
    t2 = 1.013 + np.arange(61) * 0.05
    t2 = t2[(t2 < 2.0) | (t2 > 3.2)]
    _write(tmp_path, 1, t1, x=3.0 * t1, formation="line")
    _write(tmp_path, 2, t2, x=-t2, formation=["tri" if t > 1.5 else "line" for t in t2])
    EventLogWriter(tmp_path / "events.csv").log(1.5, None, "formation", "triangle")
    f = read_flight(tmp_path)
    r = f.resample(10.0)
    assert r.ids == (1, 2) and r.t[0] == 0.0 and abs(r.t[1] - 0.1) < 1e-12
    x = r["x"]
    on1 = r.t <= 2.0
    assert np.allclose(x[0, on1], 3.0 * r.t[on1]) and np.isnan(x[0, ~on1]).all()
    last_before, first_after = t2[t2 < 2.0][-1], t2[t2 > 3.2][0]
    inside2 = (r.t >= t2[0]) & (r.t <= t2[-1]) & ~((r.t > last_before) & (r.t < first_after))
    assert np.allclose(x[1, inside2], -r.t[inside2])
    assert np.isnan(x[1, ~inside2]).all()
    assert r.valid.tolist() == (~np.isnan(x)).tolist()
    form = r["formation"]
    assert (
        form[1, np.searchsorted(r.t, 1.2)] == "line" and form[1, np.searchsorted(r.t, 1.8)] == "tri"
    )
    assert f.events[0].kind == "formation" and f.span() == (0.0, float(t2[-1]))
    merged = f.merged()
    assert np.all(np.diff(merged["t"]) >= 0) and len(merged["t"]) == len(t1) + len(t2)


def test_blank_bools_are_known_as_blank(tmp_path: Path) -> None:
    with FlightLogWriter(vehicle_log_path(tmp_path, 1), vehicle=1) as w:
        w.write({"t": 0.0, "armed": True})
        w.write({"t": 0.1})
    v = read_flight(tmp_path)[1]
    assert v["armed"].tolist() == [True, False]
    assert v.known("armed").tolist() == [True, False] and not v.known("in_air").any()
    assert v.has("armed") and not v.has("in_air")


def test_bad_event_time(tmp_path: Path) -> None:
    _write(tmp_path, 1, np.arange(2) * 0.1)
    (tmp_path / "events.csv").write_text("t,vehicle,kind,detail\n,1,state,x\n")
    with pytest.raises(FlightLogError, match="finite time"):
        read_flight(tmp_path)
