"""End to end: the real `duss gcs` in a real terminal (tmux) and `duss mission run`, flying
`duss sitl` + `duss agent` processes. Assertions come from the vehicles' own reports (their
flight logs) and from the screen as the operator sees it.

These need the whole stack; when it is broken they fail with the broken process's log (they are
never skipped).
"""

from __future__ import annotations

import os
import shlex
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from duss.launch import ProcessGroup, duss_command
from flightlog import read_events
from tests.conftest import px4_bin

from .stack import Stack, start_stack

pytestmark = [pytest.mark.flight, pytest.mark.timeout(300), pytest.mark.xdist_group("gcs-flight")]

ROOT = Path(__file__).resolve().parents[2]


class Tmux:
    """A private tmux server (its own socket) holding one window: the GCS in a real terminal."""

    def __init__(self, socket: str, tmp_path: Path, size: tuple[int, int] = (150, 45)) -> None:
        self.socket = socket
        self.tmp_path = tmp_path
        self.size = size
        self.captures: list[str] = []

    def _tmux(self, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["tmux", "-L", self.socket, "-f", "/dev/null", *args],
                              capture_output=True, text=True, timeout=20, check=check)  # fmt: skip

    def start(self, argv: list[str]) -> None:
        cmd = shlex.join(argv) + "; echo GCS-EXITED $?; sleep 600"
        w, h = self.size
        env = {"TERM": "xterm-256color", "COLORTERM": "truecolor", "PYTHONUNBUFFERED": "1"}
        env_args = [a for k, v in env.items() for a in ("-e", f"{k}={v}")]
        self._tmux("new-session", "-d", "-s", "gcs", "-x", str(w), "-y", str(h), *env_args,
                   "-c", str(ROOT), cmd)  # fmt: skip

    def screen(self) -> str:
        text = self._tmux("capture-pane", "-p", "-t", "gcs").stdout
        self.captures.append(text)
        return text

    def keys(self, *keys: str) -> None:
        for k in keys:
            self._tmux("send-keys", "-t", "gcs", k)
            time.sleep(0.15)

    def wait_for(self, what: str, cond: Callable[[str], bool], stack: Stack,
                 timeout: float = 30.0) -> str:  # fmt: skip
        end = time.monotonic() + timeout
        text = ""
        while time.monotonic() < end:
            text = self.screen()
            if cond(text):
                return text
            if "GCS-EXITED" in text:
                break
            broken = stack.crashed()
            if broken:
                raise AssertionError(f"stack broken while waiting for {what}: {broken}")
            time.sleep(0.3)
        raise AssertionError(f"screen never showed {what}; last screen:\n{text}")

    def __enter__(self) -> Tmux:
        return self

    def __exit__(self, *exc: object) -> None:
        (self.tmp_path / "screens.txt").write_text("\n\f\n".join(self.captures[-20:]))
        self._tmux("kill-server", check=False)


def _vehicle_rows(screen: str, vids: tuple[int, ...]) -> dict[int, str]:
    rows: dict[int, str] = {}
    for line in screen.splitlines():
        parts = line.split()
        if parts and parts[0].isdigit() and int(parts[0]) in vids and len(parts) > 3:
            rows.setdefault(int(parts[0]), line)
    return rows


def _all_rows(screen: str, vids: tuple[int, ...], word: str) -> bool:
    rows = _vehicle_rows(screen, vids)
    return len(rows) == len(vids) and all(f" {word} " in r + " " for r in rows.values())


def test_tui_in_a_real_terminal_takeoff_formation_land_all(
    procs: ProcessGroup, ports: object, tmp_path: Path
) -> None:
    stack = start_stack(procs, ports, tmp_path, 3, name="gcs-tmux")
    vids = stack.cfg.vehicle_ids
    sock = f"duss-gcs-{os.getpid()}-{ports.base}"  # type: ignore[attr-defined]
    with Tmux(sock, tmp_path) as tmux:
        tmux.start(duss_command("gcs", "--config", str(stack.cfg_path)))
        # every vehicle reports, healthy, on the ground
        tmux.wait_for("three healthy idle vehicles",
                      lambda s: _all_rows(s, vids, "idle") and "idle !" not in s, stack, 60)  # fmt: skip

        tmux.keys("t")
        tmux.wait_for("the takeoff confirmation", lambda s: "TAKEOFF ALL vehicles" in s, stack, 10)
        tmux.keys("y")
        stack.wait_rows("every vehicle hovering", lambda r: r["state"] == "hovering", 60)
        tmux.wait_for("hovering rows", lambda s: _all_rows(s, vids, "hovering"), stack, 10)

        tmux.keys("f")  # config formation is line: the next one is triangle
        tmux.wait_for("the formation confirmation", lambda s: "FORMATION triangle" in s, stack, 10)
        tmux.keys("y")
        stack.wait_rows("triangle formation",
                        lambda r: r["state"] == "formation" and r["formation"] == "triangle", 30)  # fmt: skip
        tmux.wait_for("triangle in the summary", lambda s: "formation triangle" in s, stack, 10)

        tmux.keys("F12")  # EMERGENCY LAND-ALL, no confirmation
        rows = stack.wait_rows("every vehicle in Land",
                               lambda r: r["mode"] == "LAND" or r["state"] in
                               ("emergency_land", "landed"), 20)  # fmt: skip
        assert all(r["state"] in ("emergency_land", "landed") for r in rows.values()), rows
        tmux.wait_for("the land-all status", lambda s: "ALL VEHICLES LANDING" in s, stack, 10)
        stack.wait_rows("every vehicle landed and disarmed",
                        lambda r: r["state"] == "landed" and r["armed"] == "0", 90)  # fmt: skip

        tmux.keys("q")
        tmux.wait_for("the quit confirmation", lambda s: "Quit the GCS?" in s, stack, 10)
        tmux.keys("y")
        tmux.wait_for("a clean exit", lambda s: "GCS-EXITED 0" in s, stack, 15)


def test_mission_runner_flies_the_paper_structure(
    procs: ProcessGroup, ports: object, tmp_path: Path, autopilot: str
) -> None:
    """quick.yaml: paper.yaml's structure (take off, hover, line -> triangle -> line, goto, land)."""
    stack = start_stack(procs, ports, tmp_path, 3, name="gcs-mission",
                        px4=px4_bin() if autopilot == "px4" else None)
    mission = ROOT / "configs" / "missions" / "quick.yaml"
    runner = procs.start("mission", duss_command(
        "mission", "run", str(mission), "--config", str(stack.cfg_path),
        "--run-dir", str(stack.run_dir), "--epoch", repr(stack.epoch)))  # fmt: skip
    end = time.monotonic() + 240
    while runner.alive() and time.monotonic() < end:
        broken = stack.crashed()
        assert not broken, f"stack broken during the mission: {broken}\n{runner.log_text()}"
        time.sleep(0.5)
    out = runner.log_text()
    assert not runner.alive(), f"mission did not finish in 240 s:\n{out}"
    assert runner.popen.returncode == 0, out
    assert "mission quick: OK" in out
    # the vehicles say they are down
    rows = stack.last_rows()
    assert all(r["state"] == "landed" and r["armed"] == "0" for r in rows.values()), rows
    # events.csv has the formation changes, in order, for report/ to cut phases
    gcs_events = [e for e in read_events(stack.run_dir / "events.csv") if str(e.vehicle) == "gcs"]
    shapes = [e.detail.split()[0] for e in gcs_events if e.kind == "formation"]
    assert shapes == ["shape=line", "shape=triangle", "shape=line"]
    assert any(e.kind == "goto" for e in gcs_events)
