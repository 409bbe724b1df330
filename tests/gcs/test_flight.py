"""End to end: the real `duss gcs` in a real terminal (tmux), flying `duss sitl` + `duss agent`
processes. Assertions come from the vehicles' own reports (their flight logs) and from the screen
as the operator sees it. (`duss mission run` on quick.yaml flies in every `duss demo` test, on
both autopilots: tests/demo.)

These need the whole stack; when it is broken they fail with the broken process's log (they are
never skipped, except the terminal test when tmux itself is not installed).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from duss.launch import ProcessGroup, duss_command
from tests.gcs.stack import Stack, start_stack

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
        return subprocess.run(
            ["tmux", "-L", self.socket, "-f", "/dev/null", *args],
            capture_output=True,
            text=True,
            timeout=20,
            check=check,
        )

    def start(self, argv: list[str]) -> None:
        cmd = shlex.join(argv) + "; echo GCS-EXITED $?; sleep 600"
        w, h = self.size
        env = {"TERM": "xterm-256color", "COLORTERM": "truecolor", "PYTHONUNBUFFERED": "1"}
        env_args = [a for k, v in env.items() for a in ("-e", f"{k}={v}")]
        # The app must see exactly w x h: the size is set before the window exists (a detached
        # session starts at tmux's 80x24 default), no status line takes a row, and COLUMNS /
        # LINES are dropped from the environment (a tmux server started without a terminal,
        # as under pytest, puts COLUMNS=80 LINES=24 there, which the app would believe first).
        self._tmux(
            "set-option",
            "-g",
            "default-size",
            f"{w}x{h}",
            ";",
            "set-option",
            "-g",
            "status",
            "off",
            ";",
            "set-environment",
            "-gu",
            "COLUMNS",
            ";",
            "set-environment",
            "-gu",
            "LINES",
            ";",
            "new-session",
            "-d",
            "-s",
            "gcs",
            "-x",
            str(w),
            "-y",
            str(h),
            *env_args,
            "-c",
            str(ROOT),
            cmd,
        )

    def screen(self) -> str:
        text = self._tmux("capture-pane", "-p", "-t", "gcs").stdout
        self.captures.append(text)
        return text

    def keys(self, *keys: str) -> None:
        for k in keys:
            self._tmux("send-keys", "-t", "gcs", k)
            time.sleep(0.15)

    def wait_for(
        self, what: str, cond: Callable[[str], bool], stack: Stack, timeout: float = 30.0
    ) -> str:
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

    def stays(self, what: str, cond: Callable[[str], bool], seconds: float) -> str:
        """Every capture for `seconds` satisfies `cond` (something that must not change)."""
        end = time.monotonic() + seconds
        text = self.screen()
        while True:
            if not cond(text):
                raise AssertionError(f"screen stopped showing {what}:\n{text}")
            if time.monotonic() > end:
                return text
            time.sleep(0.3)
            text = self.screen()

    def __enter__(self) -> Tmux:
        return self

    def __exit__(self, *exc: object) -> None:
        (self.tmp_path / "screens.txt").write_text("\n\f\n".join(self.captures))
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


TMUX = shutil.which("tmux")
LANDED_IN = re.compile(r"all landed (\d+\.\d) s")


@pytest.mark.skipif(TMUX is None, reason="tmux is not installed (apt-get install tmux)")
def test_tui_in_a_real_terminal_land_all_panel_lifecycle(
    procs: ProcessGroup, ports: object, tmp_path: Path
) -> None:
    """An operator's flight at 100x30 (issue 16): takeoff, a formation, the emergency key from
    inside the formation dialog, then the land-all panel through its phases: landing, done with
    the time it took and its timer stopped, named by a takeoff question, dismissed with `d`."""
    stack = start_stack(procs, ports, tmp_path, 3, name="gcs-tmux")
    vids = stack.cfg.vehicle_ids
    sock = f"duss-gcs-{os.getpid()}-{ports.base}"  # type: ignore[attr-defined]
    with Tmux(sock, tmp_path, size=(100, 30)) as tmux:
        tmux.start(duss_command("gcs", "--config", str(stack.cfg_path)))
        # every vehicle reports, healthy, on the ground; the emergency key is on screen
        tmux.wait_for(
            "three healthy idle vehicles and the emergency key",
            lambda s: (
                _all_rows(s, vids, "idle")
                and "idle !" not in s
                and "^e/F12 EMERGENCY LAND-ALL" in s
                and "q quit" in s
            ),
            stack,
            60,
        )
        screen = tmux.screen()
        assert max(len(ln) for ln in screen.splitlines()) == 100, f"not 100 wide:\n{screen}"

        tmux.keys("t")
        tmux.wait_for("the takeoff confirmation", lambda s: "TAKEOFF ALL vehicles" in s, stack, 10)
        tmux.keys("y")
        stack.wait_rows("every vehicle hovering", lambda r: r["state"] == "hovering", 60)
        tmux.wait_for("hovering rows", lambda s: _all_rows(s, vids, "hovering"), stack, 10)

        tmux.keys("f")  # config formation is line: the next one is triangle
        tmux.wait_for("the formation confirmation", lambda s: "FORMATION triangle" in s, stack, 10)
        tmux.keys("y")
        stack.wait_rows(
            "triangle formation",
            lambda r: r["state"] == "formation" and r["formation"] == "triangle",
            30,
        )
        tmux.wait_for("triangle in the summary", lambda s: "formation triangle" in s, stack, 10)

        tmux.keys("F")  # the formation list is open when the emergency comes
        tmux.wait_for("the formation list", lambda s: "Select formation" in s, stack, 10)
        tmux.keys("C-e")  # EMERGENCY LAND-ALL, no confirmation, from inside the dialog
        tmux.wait_for(
            "the land-all panel, dialog closed",
            lambda s: (
                (
                    "EMERGENCY LAND-ALL " in s.replace("^e/F12 EMERGENCY LAND-ALL", "")
                    or "ALL VEHICLES LANDING" in s
                )
                and "Select formation" not in s
            ),
            stack,
            10,
        )
        rows = stack.wait_rows(
            "every vehicle in Land",
            lambda r: r["mode"] == "LAND" or r["state"] in ("emergency_land", "landed"),
            20,
        )
        assert all(r["state"] in ("emergency_land", "landed") for r in rows.values()), rows
        stack.wait_rows(
            "every vehicle landed and disarmed",
            lambda r: r["state"] == "landed" and r["armed"] == "0",
            90,
        )

        # done: the time it took, the timer stopped, and the autopilot's mode shown as disarmed
        done = tmux.wait_for(
            "the done panel",
            lambda s: (
                "LAND-ALL DONE" in s
                and LANDED_IN.search(s) is not None
                and _all_rows(s, vids, "landed")
            ),
            stack,
            15,
        )
        match = LANDED_IN.search(done)
        assert match is not None
        took = float(match.group(1))
        assert 3.0 < took < 90.0, done
        tmux.stays(
            f"'all landed {match.group(1)} s' (a stopped timer)",
            lambda s: f"all landed {match.group(1)} s" in s,
            2.5,
        )
        assert all("disarmed (" in r for r in _vehicle_rows(done, vids).values()), done
        assert "d dismiss" in done

        # a takeoff question names the stale panel; cancelled, the panel stays
        tmux.keys("t")
        tmux.wait_for(
            "the takeoff question naming the land-all",
            lambda s: "TAKEOFF ALL vehicles" in s and "LAND-ALL is still shown" in s,
            stack,
            10,
        )
        tmux.keys("n")
        # (the event log keeps "cancelled: TAKEOFF ALL ...": the dialog's own lines must go)
        tmux.wait_for(
            "the question gone, the panel still there",
            lambda s: "still shown" not in s and "esc: cancel" not in s and "LAND-ALL DONE" in s,
            stack,
            10,
        )
        tmux.keys("d")  # dismissed: the panel and its key go
        tmux.wait_for(
            "the panel dismissed",
            lambda s: (
                "LAND-ALL DONE" not in s and "d dismiss" not in s and _all_rows(s, vids, "landed")
            ),
            stack,
            10,
        )

        tmux.keys("q")
        tmux.wait_for("the quit confirmation", lambda s: "Quit the GCS?" in s, stack, 10)
        tmux.keys("y")
        tmux.wait_for("a clean exit", lambda s: "GCS-EXITED 0" in s, stack, 15)
