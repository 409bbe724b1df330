"""The writer: column order, cell formats, errors, flush-within-interval and crash safety."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from flightlog import (
    REQUIRED_COLUMNS,
    STANDARD_COLUMNS,
    EventLogWriter,
    FlightLogError,
    FlightLogWriter,
    format_value,
    new_run_dir,
    read_events,
    read_flight,
    vehicle_log_path,
)


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _rows(path: Path) -> list[list[str]]:
    return list(csv.reader(path.open(encoding="utf-8")))


def test_header_is_required_then_standard_then_extras(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path / "v.csv", extra_columns=("rssi", "note")) as w:
        w.write({"t": 0.0, "vehicle": 1})
    header = _rows(tmp_path / "v.csv")[0]
    assert tuple(header[: len(REQUIRED_COLUMNS)]) == REQUIRED_COLUMNS
    assert tuple(header[: len(STANDARD_COLUMNS)]) == STANDARD_COLUMNS
    assert header[len(STANDARD_COLUMNS) :] == ["rssi", "note"]


def test_missing_keys_are_empty_and_values_formatted(tmp_path: Path) -> None:
    p = tmp_path / "v.csv"
    with FlightLogWriter(p, vehicle=3) as w:
        w.write(
            {
                "t": 1.25,
                "armed": np.bool_(True),
                "x": np.float32(0.5),
                "neighbours": (1, 2),
                "formation": "tri,angle",
                "vz": float("nan"),
                "missed_deadlines": np.int64(4),
            }
        )
    header, row = _rows(p)
    cell = dict(zip(header, row, strict=True))
    assert cell["t"] == "1.25" and cell["vehicle"] == "3" and cell["armed"] == "1"
    assert cell["x"] == "0.5" and cell["neighbours"] == "1;2" and cell["formation"] == "tri,angle"
    assert (
        cell["vz"] == ""
        and cell["y"] == ""
        and cell["mode"] == ""
        and cell["missed_deadlines"] == "4"
    )


def test_format_value_cases() -> None:
    assert format_value(-0.0000001) == "0"
    assert format_value(1234.5678912) == "1234.567891"
    assert format_value(False) == "0"
    assert format_value(None) == ""
    assert format_value(float("inf")) == "inf"
    assert format_value({3, 1}) == "1;3"
    with pytest.raises(FlightLogError):
        format_value(object())


def test_unknown_column_and_bad_use_raise(tmp_path: Path) -> None:
    w = FlightLogWriter(tmp_path / "v.csv")
    with pytest.raises(FlightLogError, match=r"unknown columns.*'xx'"):
        w.write({"t": 0.0, "xx": 1})
    with pytest.raises(FlightLogError, match="without 't'"):
        w.write({"x": 1.0})
    w.close()
    w.close()
    with pytest.raises(FlightLogError, match="after close"):
        w.write({"t": 1.0})
    with pytest.raises(FlightLogError, match="exists"):
        FlightLogWriter(tmp_path / "v.csv")
    with pytest.raises(FlightLogError, match="repeat"):
        FlightLogWriter(tmp_path / "w.csv", extra_columns=("x",))
    with pytest.raises(FlightLogError, match="flush_interval"):
        FlightLogWriter(tmp_path / "z.csv", flush_interval=5.0)


def test_rows_reach_the_file_within_the_flush_interval(tmp_path: Path) -> None:
    """Read the file while the writer is open: rows older than the interval are already there."""
    clock = FakeClock()
    p = tmp_path / "v.csv"
    w = FlightLogWriter(p, vehicle=1, flush_interval=0.5, clock=clock)
    assert len(_rows(p)) == 1  # header at once
    for k in range(40):  # 2 s of 20 Hz ticks
        clock.now = k * 0.05
        w.write({"t": clock.now})
        on_disk = [round(float(r[0]), 6) for r in _rows(p)[1:]]
        assert on_disk == sorted(on_disk)
        written_ts = [round(j * 0.05, 6) for j in range(k + 1)]
        missing = [t for t in written_ts if t not in on_disk]
        assert not missing or clock.now - min(missing) < 0.5 + 1e-9
    w.close()
    assert len(_rows(p)) == 41


def test_new_run_dir_is_named_by_time_and_unique(tmp_path: Path) -> None:
    now = 1_700_000_000.0
    a = new_run_dir(tmp_path / "runs", now=now)
    b = new_run_dir(tmp_path / "runs", now=now)
    assert a.is_dir() and b.is_dir() and a != b
    assert len(a.name) == len("YYYYmmdd-HHMMSS") and a.name[8] == "-"
    assert b.name == a.name + "-2"
    assert vehicle_log_path(a, 4) == a / "vehicle-4.csv"


def test_event_writer_appends_from_two_writers(tmp_path: Path) -> None:
    p = tmp_path / "events.csv"
    a, b = EventLogWriter(p), EventLogWriter(p)
    a.log(1.0, None, "formation", "line spacing=8, heading=0")
    b.log(2.0, 2, "state", "hovering->formation")
    a.write({"t": 3.0, "vehicle": "gcs", "kind": "command", "detail": "land_all"})
    with pytest.raises(FlightLogError):
        a.log(4.0, 1, "")
    a.close()
    b.close()
    ev = read_events(p)
    assert [(e.t, e.vehicle, e.kind) for e in ev] == [
        (1.0, None, "formation"),
        (2.0, 2, "state"),
        (3.0, "gcs", "command"),
    ]
    assert ev[0].detail == "line spacing=8, heading=0"
    assert _rows(p)[0] == ["t", "vehicle", "kind", "detail"]


CHILD = textwrap.dedent(
    """
    import sys, time
    from flightlog import FlightLogWriter
    w = FlightLogWriter(sys.argv[1], vehicle=1, flush_interval=0.5)
    while True:
        t = time.monotonic()
        w.write({"t": t, "x": 1.0, "formation": "line"})
        sys.stdout.write(f"{t!r}\\n")
        sys.stdout.flush()
        time.sleep(0.01)
    """
)


def test_kill_9_loses_less_than_the_flush_interval(tmp_path: Path) -> None:
    p = tmp_path / "vehicle-1.csv"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(p)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        reported = [float(proc.stdout.readline()) for _ in range(150)]  # >= 1.5 s of rows
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        reported += [float(s) for s in proc.stdout.read().split()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    flight = read_flight(p)
    t = flight[1].t
    # every row on disk is whole and in order; the lost tail is under one flush interval
    assert len(t) >= 100 and np.all(np.diff(t) > 0)
    assert reported[-1] - t[-1] < 1.0
    rep = np.sort(np.array(reported))
    nearest = np.abs(rep[np.clip(np.searchsorted(rep, t), 0, len(rep) - 1)] - t)
    nearest = np.minimum(nearest, np.abs(rep[np.clip(np.searchsorted(rep, t) - 1, 0, None)] - t))
    assert nearest.max() < 2e-6  # every row on disk is one the child wrote


def test_a_row_cell_is_format_value_of_its_value(tmp_path: Path) -> None:
    # write() formats finite and NaN floats inline (its hot path): the text must be
    # format_value's for every kind of value.
    rng = np.random.default_rng(3)
    floats = [0.0, -0.0, 1.0, -1.0, 1e-7, -4e-7, 5e-7, 0.1234565, 2.5e15, 1e300, -1e300]
    floats += [math.nan, math.inf, -math.inf, 5e-324, -5e-324]
    floats += list(rng.normal(0, 10, 200)) + list(rng.normal(0, 1e-6, 50))
    others = ["HOLD", "a,b", True, False, 3, -7, (1, 2, 3), (), None, np.float64(0.25)]
    w = FlightLogWriter(tmp_path / "f.csv", ("a", "b"), vehicle=1)
    values = [float(v) for v in floats] + others
    for v in values:
        w.write({"t": 1.0, "x": v, "a": v, "b": -0.0})
    w.close()
    rows = _rows(tmp_path / "f.csv")
    x, a, b = rows[0].index("x"), rows[0].index("a"), rows[0].index("b")
    for v, r in zip(values, rows[1:], strict=True):
        assert r[x] == r[a] == format_value(v), v
        assert r[b] == "0"


def test_a_value_repeated_or_changed_between_rows_keeps_its_text(tmp_path: Path) -> None:
    # write() remembers each column's last value and text: a repeat must give the same
    # text as format_value, and a change of value or of type its own.
    arr = np.array([1.0, 2.0])
    values = [1.0, 1.0, 1, 1, True, True, math.nan, math.nan, 1.0, -0.0, 0.0, 0, False]
    values += ["a,b", "a,b", 'q"q', "cr\r", "cr\r", "", "HOLD", "HOLD"]
    values += [(1, 2), (1, 2), (1.0, 2), (arr,), (arr,), (np.array([1.0, 2.0]),), (1, 2)]
    values += [np.float64(0.5), 0.5, 0.5, None, None, 3, 3.0, 3.0, math.inf, math.inf]
    held = [1.5]
    values += [(held,), (held,)]  # the list changes in place between the two rows
    want = []  # format_value's text when the row is written
    w = FlightLogWriter(tmp_path / "f.csv", ("a",), vehicle=1)
    for k, v in enumerate(values):
        if k == len(values) - 1:
            held[0] = 2.5
        want.append(format_value(v))
        w.write({"t": float(k), "x": v, "a": 2.5 if k % 3 else 7})
    w.close()
    with (tmp_path / "f.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    x, a = rows[0].index("x"), rows[0].index("a")
    for k, (v, r) in enumerate(zip(values, rows[1:], strict=True)):
        assert r[x] == want[k], (k, v)
        assert r[a] == ("2.5" if k % 3 else "7")
