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
import yaml

from duss.demo import QUICK_MISSION
from duss.launch import ProcessGroup, duss_command
from flightlog import read_events
from tests.cli import duss_refuses
from tests.conftest import PortBlock, px4_bin

PLOTS = ("trajectories.png", "velocities.png", "formation_error.png", "min_separation.png")


def _demo(
    procs: ProcessGroup, ports: PortBlock, run_dir: Path, *extra: str, codes: tuple[int, ...] = (0,)
) -> dict:
    """Run the quick demo; its exit code must be one of `codes` (3: flown, targets missed)."""
    child = procs.start(
        "demo",
        duss_command(
            "demo",
            "--quick",
            "--count",
            "3",
            "--port-base",
            str(ports.base),
            "--run-dir",
            str(run_dir),
            *extra,
        ),
    )
    try:
        code = child.popen.wait(timeout=420)
    except subprocess.TimeoutExpired:
        pytest.fail(f"duss demo did not finish in 420 s:\n{child.log_text()[-4000:]}")
    log = child.log_text()
    assert code in codes, f"duss demo exited {code}:\n{log[-4000:]}"
    assert "mission quick: OK" in log
    for name in (
        "vehicle-1.csv",
        "vehicle-2.csv",
        "vehicle-3.csv",
        "report.md",
        "metrics.json",
        "conditions.json",
        "events.csv",
        *PLOTS,
    ):
        path = run_dir / name
        assert path.exists() and path.stat().st_size > 0, f"{name} missing from the run dir"
    # The runner (`duss mission run`) logged quick.yaml's formation changes in order, and its
    # goto, for report/ to cut the phases by.
    gcs = [e for e in read_events(run_dir / "events.csv") if str(e.vehicle) == "gcs"]
    shapes = [e.detail.split()[0] for e in gcs if e.kind == "formation"]
    assert shapes == ["shape=line", "shape=triangle", "shape=line"], shapes
    assert any(e.kind == "goto" for e in gcs), [e.kind for e in gcs]
    return json.loads((run_dir / "metrics.json").read_text())


def _headline(metrics: dict) -> dict:
    """The numbers issue 7 sets targets on, whatever nesting metrics.json uses."""
    flat: dict = {}

    def walk(d: object) -> None:
        if isinstance(d, dict):
            for k, v in d.items():
                if (
                    k
                    in (
                        "steady_formation_error_m",
                        "min_separation_m",
                        "collisions",
                        "all_landed_disarmed",
                    )
                    and k not in flat
                ):
                    flat[k] = v
                walk(v)

    walk(metrics)
    return flat


@pytest.mark.flight
@pytest.mark.xdist_group("demo")
def test_demo_meets_the_targets_clean(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    m = _headline(_demo(procs, ports, tmp_path / "run"))
    assert m["steady_formation_error_m"] <= 0.3
    assert m["min_separation_m"] >= 3.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True


@pytest.mark.flight
@pytest.mark.multihost
@pytest.mark.xdist_group("demo")
def test_demo_over_zenoh_meets_the_same_targets(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    from swarmlink import zenoh_available

    if not zenoh_available():
        pytest.skip("eclipse-zenoh not installed (pip install 'duss[zenoh]')")
    run_dir = tmp_path / "run"
    m = _headline(_demo(procs, ports, run_dir, "--transport", "zenoh"))
    assert json.loads((run_dir / "conditions.json").read_text())["link_transport"] == "zenoh"
    assert "transport: zenoh" in (run_dir / "swarm.yaml").read_text()
    assert m["steady_formation_error_m"] <= 0.3
    assert m["min_separation_m"] >= 3.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True


@pytest.mark.flight
@pytest.mark.xdist_group("demo")
def test_demo_across_network_namespaces_with_delay_and_loss(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    """A field day in one run: every node on its own network host (when this machine can make
    network namespaces; on loopback otherwise) and the paper's impaired link, 200-600 ms of delay
    and 10 % loss. One flight for both: each alone is a full demo."""
    from duss.netlab import lab_namespaces, unavailable_reason

    no_netns = unavailable_reason()
    run_dir = tmp_path / "run"
    impaired = ("--delay", "200-600ms", "--loss", "10%", "--seed", "3")
    m = _headline(_demo(procs, ports, run_dir, *impaired, *(() if no_netns else ("--netns",))))
    conditions = json.loads((run_dir / "conditions.json").read_text())
    assert conditions["link_delay"] == "200-600ms" and conditions["link_loss"] == "10%"
    assert m["steady_formation_error_m"] <= 1.0
    assert m["min_separation_m"] >= 3.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True
    if no_netns:
        pytest.skip(f"flown impaired on loopback; network namespaces unavailable: {no_netns}")
    hosts = json.loads((run_dir / "netlab.json").read_text())
    addrs = {h["address"] for h in hosts.values()}
    assert len(addrs) == 5 and "127.0.0.1" not in addrs  # gcs, sim, 3 agents
    swarm = (run_dir / "swarm.yaml").read_text()
    assert all(hosts[f"a{v}"]["address"] in swarm for v in (1, 2, 3))
    assert all(not lab_namespaces(h["netns"].rsplit("-", 1)[0]) for h in hosts.values())


@pytest.mark.flight
@pytest.mark.px4
@pytest.mark.xdist_group("demo-px4")  # not queued behind the built-in demos (the longest chain)
@pytest.mark.skipif(px4_bin() is None, reason="DUSS_PX4_BIN not set (real PX4 SITL)")
def test_demo_px4_flies_real_px4_and_keeps_its_ulogs(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    """`duss demo --px4`: the same mission and targets on real PX4 SITL; PX4's own logs (one
    ULog per vehicle) stay in the run directory and are scored with the agents' logs."""
    binary = px4_bin()
    assert binary is not None
    run_dir = tmp_path / "run"
    metrics = _demo(procs, ports, run_dir, "--px4", binary)
    conditions = json.loads((run_dir / "conditions.json").read_text())
    assert conditions["simulator"].startswith("PX4 SITL")
    for v in (1, 2, 3):
        ulogs = list((run_dir / "px4" / f"vehicle-{v}" / "log").rglob("*.ulg"))
        assert len(ulogs) == 1 and ulogs[0].stat().st_size > 100_000, ulogs
    for v in (1, 2, 3):
        assert (run_dir / "px4" / f"vehicle-{v}" / "clock.csv").is_file()
    m = _headline(metrics)
    # PX4's own estimate (ULog) against the agents' slots gives the same flight (measured:
    # e_F 0.318 vs 0.322 m, d_min 4.79 vs 4.79 m); a ULog alone has no formation metrics.
    px4 = metrics["px4_ulog"]
    assert px4["ulog_only"]["formation_logged"] is False
    assert px4["ulog_only"]["steady_formation_error_m"] is None
    mine = px4["ulog_with_slots"]
    assert mine["steady_formation_error_m"] == pytest.approx(
        m["steady_formation_error_m"], abs=0.05
    )
    assert mine["min_separation_m"] == pytest.approx(m["min_separation_m"], abs=0.3)
    assert mine["all_landed_disarmed"] is True
    assert "A ULog alone cannot give" in (run_dir / "report.md").read_text()
    # Pads at the formation's spacing (8 m): PX4's hover wander no longer decides d_min, and the
    # PX4-tuned gains (configs/cvpf-tuned.yaml) meet the demo's targets (exit 0 above).
    assert m["min_separation_m"] >= 4.0
    assert m["collisions"] == 0
    assert m["all_landed_disarmed"] is True
    assert m["steady_formation_error_m"] <= 0.3
    # What the agent-level PX4 mission flight judged before it was folded in here: the goto
    # ends at its target and every formation change settles.
    # The report scores the last 10 Hz sample in formation, up to 0.1 s before the goto step
    # ended; the step ends as the centroid comes within its tolerance, flying at up to its
    # speed. So the score may exceed the tolerance by speed x 0.1 s (seen: 1.002 m).
    goto = next(
        s["goto"] for s in yaml.safe_load(QUICK_MISSION.read_text())["steps"] if "goto" in s
    )
    limit = goto["tolerance"] + goto["speed"] * 0.1
    assert metrics["target_error_m"] is not None and metrics["target_error_m"] < limit
    settling = metrics["settling_times_s"]
    assert len(settling) >= 2 and None not in settling, settling
    # PX4's own words (STATUSTEXT) are in the run's events, beside the agents' and the GCS's.
    events = read_events(run_dir / "events.csv")
    for v in (1, 2, 3):
        said = [e.detail for e in events if e.kind == "autopilot" and str(e.vehicle) == str(v)]
        assert any("Armed by external command" in d for d in said), (v, said)
        assert any("Landing detected" in d for d in said), (v, said)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--loss", "150%"], "loss"),
        (["--delay", "soon"], "delay"),
        (["--count", "0"], "--count"),
        (["--mission", "/nonexistent/mission.yaml"], "does not exist"),
        (["--wind", "5"], "--wind"),
        (["--count", "201"], "at most 200"),
        (["--count", "3", "--host-size", "0"], "--host-size"),
        (["--port-base", "70000"], "--port-base"),
        (["--cvpf", "/nonexistent/cvpf.yaml"], "cannot read"),
    ],
)
def test_demo_bad_options_fail_before_flying(args: list[str], message: str, tmp_path: Path) -> None:
    ports = [] if "--port-base" in args else ["--port-base", "59000"]
    duss_refuses(["demo", *args, "--run-dir", str(tmp_path / "run"), *ports], message)
    assert not (tmp_path / "run").exists()


def test_demo_refuses_more_vehicles_than_the_px4_port_layout_holds(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "duss", "demo", "--count", "41", "--run-dir", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "--port-base" in out.stderr, out.stderr
    assert not (tmp_path / "run").exists()
