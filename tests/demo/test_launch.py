"""duss.launch: a process that starts children stops them, however it is told to end.

The children run in sessions of their own, so when their parent dies nothing reaches them. These
tests kill a real launcher process with the signals a user, `timeout`, systemd or a closed
terminal sends, and look for its children afterwards.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from duss.launch import ProcessGroup, Terminated, duss_command, exit_code
from flightlog import read_events
from tests.conftest import PortBlock

ROOT = Path(__file__).resolve().parents[2]

#: A child that says when it is ready and how it was stopped ("interrupted": SIGINT first).
#: It sets its SIGINT handler itself, as every duss program does: a background job of a script
#: (CI's, say) starts with SIGINT ignored, and Python then installs no KeyboardInterrupt.
CHILD = textwrap.dedent(
    """
    import signal, sys, time
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        open(sys.argv[1], "w").write("sleeping")
        time.sleep(120)
    except KeyboardInterrupt:
        open(sys.argv[1], "w").write("interrupted")
    """
)

LAUNCHER = textwrap.dedent(
    """
    import sys, time
    from duss.launch import ProcessGroup
    group = ProcessGroup()
    child = group.start("child", [sys.executable, "-c", sys.argv[1], sys.argv[2]])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until the child is in its sleep, SIGINT handled
        try:
            if open(sys.argv[2]).read() == "sleeping":
                break
        except FileNotFoundError:
            pass
        time.sleep(0.02)
    print(child.pid, flush=True)
    time.sleep(120)
    """
)


def _line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    assert ready, f"the launcher printed nothing in {timeout_s:g} s"
    return proc.stdout.readline().strip()


def _gone(pid: int, timeout_s: float) -> bool:
    """Exited, a zombie included (psutil.wait_procs waits for an orphan's zombie to be reaped,
    which a container's PID 1 may never do)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def test_the_exit_code_names_the_signal() -> None:
    assert exit_code(KeyboardInterrupt()) == 130
    assert exit_code(Terminated(signal.SIGTERM)) == 143
    assert exit_code(Terminated(signal.SIGHUP)) == 129
    assert isinstance(Terminated(signal.SIGTERM), KeyboardInterrupt)  # every Ctrl-C path runs
    assert not isinstance(Terminated(signal.SIGTERM), Exception)  # no `except Exception` eats it


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_launcher_killed_by_a_signal_stops_its_children_cleanly(
    sig: signal.Signals, tmp_path: Path
) -> None:
    said = tmp_path / "child-said"
    launcher = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER, CHILD, str(said)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        start_new_session=True,
    )
    child_pid = None
    try:
        child_pid = int(_line(launcher, 90.0))
        launcher.send_signal(sig)
        launcher.wait(timeout=30)
        assert _gone(child_pid, 10.0), f"the launcher's child {child_pid} outlived it"
        assert said.read_text() == "interrupted"  # SIGINT first: the child shut down itself
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        if child_pid is not None and not _gone(child_pid, 0.0):
            with contextlib.suppress(ProcessLookupError):  # the defect's leftover
                os.killpg(child_pid, signal.SIGKILL)


def test_a_handler_the_program_set_itself_is_kept() -> None:
    script = textwrap.dedent(
        """
        import signal
        from duss.launch import ProcessGroup
        def mine(signum, frame): pass
        signal.signal(signal.SIGTERM, mine)
        ProcessGroup()
        assert signal.getsignal(signal.SIGTERM) is mine
        assert signal.getsignal(signal.SIGHUP) is not signal.SIG_DFL
        """
    )
    subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        check=True,
        timeout=60,
    )


@pytest.mark.flight
@pytest.mark.xdist_group("demo")
def test_a_terminated_demo_lands_the_swarm_and_leaves_no_process(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    """`kill` of a flying `duss demo` does what its Ctrl-C does: LAND-ALL, every process
    stopped, the logs scored."""
    run_dir = tmp_path / "run"
    demo = procs.start(
        "demo",
        duss_command(
            "demo", "--quick", "--count", "3", "--port-base", str(ports.base),
            "--run-dir", str(run_dir),
        ),
    )  # fmt: skip
    events = run_dir / "events.csv"
    deadline = time.monotonic() + 240.0
    while True:  # until the mission flies its first formation
        assert demo.alive(), f"duss demo exited early:\n{demo.log_text()[-4000:]}"
        assert time.monotonic() < deadline, f"no formation in 240 s:\n{demo.log_text()[-4000:]}"
        if events.exists() and any(e.kind == "formation" for e in read_events(events)):
            break
        time.sleep(0.5)
    family = psutil.Process(demo.pid).children(recursive=True)
    try:
        names = " ".join(" ".join(p.cmdline()[2:4]) for p in family)
        assert "duss sitl" in names and "duss agent" in names and "duss mission" in names, names
        demo.signal(signal.SIGTERM)
        try:
            code = demo.popen.wait(timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail(
                f"duss demo did not end within 120 s of SIGTERM:\n{demo.log_text()[-4000:]}"
            )
        log = demo.log_text()
        assert code == 143, f"duss demo exited {code}:\n{log[-4000:]}"
        assert "interrupted (terminated by SIGTERM): landing all vehicles" in log, log[-4000:]
        assert "land-all acked by every vehicle" in log, log[-4000:]
        left = [p.pid for p in family if not _gone(p.pid, 10.0)]
        assert not left, f"still running after the demo ended: {left}"
    finally:  # the defect's leftovers are in sessions of their own, not in our group
        for p in family:
            with contextlib.suppress(psutil.Error):
                p.kill()
    landing = {
        str(e.vehicle)
        for e in read_events(events)
        if e.kind == "state" and "-> emergency_land" in e.detail
    }
    assert landing == {"1", "2", "3"}, landing
    for name in ("vehicle-1.csv", "vehicle-2.csv", "vehicle-3.csv", "report.md"):
        path = run_dir / name
        assert path.exists() and path.stat().st_size > 0, f"{name} missing from the run dir"
