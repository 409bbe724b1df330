"""`duss report` on the committed fixture run: same numbers as recorded, figures, report.md."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from report import PLOT_FILES, score_run, write_report
from report.cli import main

DATA = Path(__file__).parent / "data" / "paper-3"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def run_copy(tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(DATA, dst)
    (dst / "metrics.json").unlink()
    return dst


def _compare(a: Any, b: Any, path: str = "") -> list[str]:
    """Differences between two metrics.json trees (floats within 1e-6)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}/{k}: only in one" for k in set(a) ^ set(b)]
        for k in set(a) & set(b):
            out += _compare(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in _compare(x, y, f"{path}[{i}]")
        ]
    if isinstance(a, float) or isinstance(b, float):
        ok = a is not None and b is not None and abs(float(a) - float(b)) <= 1e-6
        return [] if ok else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_report_reproduces_the_recorded_numbers(
    run_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([str(run_copy)]) == 0
    assert "steady formation error" in capsys.readouterr().out
    new = json.loads((run_copy / "metrics.json").read_text())
    old = json.loads((DATA / "metrics.json").read_text())
    new.pop("source")
    old.pop("source")
    assert _compare(new, old) == []
    for name in PLOT_FILES.values():
        data = (run_copy / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    md = (run_copy / "report.md").read_text()
    for needle in (
        "## Conditions",
        "## Metrics",
        "## Formation phases",
        "trajectories.png",
        "point-mass swarm",
        "steady formation error",
    ):
        assert needle in md


def test_fixture_flight_matches_its_schedule() -> None:
    """Facts of the simulated flight known from make_fixture.py, independent of the metrics."""
    m = score_run(DATA)
    assert m.vehicles == (1, 2, 3)
    assert [p.formation for p in m.phases] == ["line", "triangle", "line"]
    assert [round(p.start_s) for p in m.phases] == [12, 32, 52]
    assert all(s is not None and 0 < s < 10 for s in m.settling_times_s)
    assert m.collisions == 0 and m.min_separation_m is not None and m.min_separation_m > 3.0
    assert [g.target for g in m.gotos] == [(30.0, 20.0)]
    assert m.all_landed_disarmed
    assert m.conditions["link_loss"] == "none" and m.conditions["vehicle_count"] == 3
    assert m.steady_formation_error_m is not None and 0.05 < m.steady_formation_error_m < 1.0


def test_out_dir_and_csv_list(run_copy: Path, tmp_path: Path) -> None:
    out = tmp_path / "elsewhere"
    bare = tmp_path / "bare"
    bare.mkdir()
    csvs = [Path(shutil.copy(f, bare)) for f in sorted(run_copy.glob("vehicle-*.csv"))]
    m = write_report(csvs, out)
    assert (out / "metrics.json").is_file() and (out / "report.md").is_file()
    assert not (bare / "metrics.json").exists()
    # without events.csv and conditions.json: phases from the logs, conditions unknown
    assert [round(p.start_s) for p in m.phases] == [12, 32, 52]
    assert m.conditions["wind"] == "unknown" and "from logs" in str(m.conditions["vehicle_count"])


def test_bad_input_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "missing")]) == 1
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "vehicle-1.csv"
    bad.write_text("t,vehicle,x\n0,1,0\n")
    assert main([str(bad)]) == 1
    err = capsys.readouterr().err
    assert "missing required columns" in err and err.count("\n") == 1
    (tmp_path / "conditions.json").write_text("[1, 2]")
    shutil.copy(DATA / "vehicle-1.csv", bad)
    assert main([str(tmp_path)]) == 1
    assert "conditions must be a mapping" in capsys.readouterr().err


def test_duss_report_command(run_copy: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "duss", "report", str(run_copy), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert (out / "metrics.json").is_file() and "report written" in r.stdout


def test_failsafes_listed_in_report(tmp_path: Path) -> None:
    from tests.report.synth import LINE3, formation_row, write_flight

    run = write_flight(
        tmp_path / "run",
        (1, 2, 3),
        8.0,
        lambda vid, t: formation_row(*LINE3[vid], LINE3[vid]),
        events=((3.0, "failsafe", "gcs_lost_hold after 3.0 s"),),
    )
    write_report(run)
    md = (run / "report.md").read_text()
    assert "## Failsafes" in md and "gcs_lost_hold after 3.0 s" in md
    assert json.loads((run / "metrics.json").read_text())["schema"] == "duss-metrics/1"


SITL_RUN = Path(__file__).parent / "data" / "demo-sitl-3"


def test_report_reproduces_a_real_demo_run(tmp_path: Path) -> None:
    """Logs and metrics.json exactly as `duss demo --quick --delay 200-600ms --loss 10%` wrote
    them (3 agents on the built-in simulator): `duss report` on the logs alone agrees."""
    run = tmp_path / "run"
    shutil.copytree(SITL_RUN, run)
    (run / "metrics.json").unlink()
    r = subprocess.run(
        [sys.executable, "-m", "duss", "report", str(run)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    new = json.loads((run / "metrics.json").read_text())
    old = json.loads((SITL_RUN / "metrics.json").read_text())
    new.pop("source")
    old.pop("source")
    assert _compare(new, old) == []
    assert old["conditions"]["link_delay"] == "200-600ms"
