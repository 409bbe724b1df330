"""`duss demo` end to end: the README's first command, shortened, scored against issue 7's targets.

The demo is started as the user starts it (a real `duss demo` process that starts the simulator,
three agents and the mission runner); the assertions read the run directory it leaves.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from duss.launch import ProcessGroup, duss_command
from tests.conftest import PortBlock

PLOTS = ("trajectories.png", "velocities.png", "formation_error.png", "min_separation.png")


def _demo(procs: ProcessGroup, ports: PortBlock, run_dir: Path, *extra: str) -> dict:
    child = procs.start("demo", duss_command(
        "demo", "--quick", "--count", "3", "--port-base", str(ports.base),
        "--run-dir", str(run_dir), *extra))  # fmt: skip
    try:
        code = child.popen.wait(timeout=420)
    except subprocess.TimeoutExpired:
        pytest.fail(f"duss demo did not finish in 420 s:\n{child.log_text()[-4000:]}")
    log = child.log_text()
    assert code == 0, f"duss demo exited {code}:\n{log[-4000:]}"
    assert "mission quick: OK" in log
    for name in ("vehicle-1.csv", "vehicle-2.csv", "vehicle-3.csv", "report.md", "metrics.json",
                 "conditions.json", "events.csv", *PLOTS):
        path = run_dir / name
        assert path.exists() and path.stat().st_size > 0, f"{name} missing from the run dir"
    return json.loads((run_dir / "metrics.json").read_text())


def _headline(metrics: dict) -> dict:
    """The numbers issue 7 sets targets on, whatever nesting metrics.json uses."""
    flat: dict = {}

    def walk(d: object) -> None:
        if isinstance(d, dict):
            for k, v in d.items():
                if k in ("steady_formation_error_m", "min_separation_m", "collisions",
                         "all_landed_disarmed") and k not in flat:
                    flat[k] = v
                walk(v)

    walk(metrics)
    return flat


@pytest.mark.flight
@pytest.mark.xdist_group("demo")
def test_demo_meets_the_targets_clean(procs: ProcessGroup, ports: PortBlock, tmp_path: Path) -> None:
    m = _headline(_demo(procs, ports, tmp_path / "run"))
    assert m["steady_formation_error_m"] <= 0.3
    assert m["min_separation_m"] >= 3.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True


@pytest.mark.flight
@pytest.mark.xdist_group("demo")
def test_demo_meets_the_targets_with_delay_and_loss(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    run_dir = tmp_path / "run"
    m = _headline(_demo(procs, ports, run_dir, "--delay", "200-600ms", "--loss", "10%",
                        "--seed", "3"))
    conditions = json.loads((run_dir / "conditions.json").read_text())
    assert conditions["link_delay"] == "200-600ms" and conditions["link_loss"] == "10%"
    assert m["steady_formation_error_m"] <= 1.0
    assert m["min_separation_m"] >= 3.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--loss", "150%"], "loss"),
        (["--delay", "soon"], "delay"),
        (["--count", "0"], "--count"),
        (["--mission", "/nonexistent/mission.yaml"], "does not exist"),
        (["--wind", "5"], "--wind"),
        (["--count", "120"], "at most 98"),
        (["--port-base", "70000"], "--port-base"),
        (["--cvpf", "/nonexistent/cvpf.yaml"], "cannot read"),
    ],
)
def test_demo_bad_options_fail_before_flying(args: list[str], message: str, tmp_path: Path) -> None:
    ports = [] if "--port-base" in args else ["--port-base", "59000"]
    out = subprocess.run([sys.executable, "-m", "duss", "demo", *args, "--run-dir",
                          str(tmp_path / "run"), *ports],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0], out.stderr
    assert not (tmp_path / "run").exists()


def test_demo_refuses_more_vehicles_than_the_px4_port_layout_holds(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "duss", "demo", "--count", "41", "--run-dir",
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--port-base" in out.stderr, out.stderr
    assert not (tmp_path / "run").exists()
