"""One dead agent under `duss mission run`, real processes: the policies that keep the rest flying.

`duss sitl`, three `duss agent` processes and the headless runner; agent 2 is killed (-9) in the
middle of the mission. Whatever the policy, the runner keeps the swarm link and its GCS
heartbeats up while the other two fly, so they never fall into their GCS-loss failsafe; what it
does with them is the policy's. The vehicles' own reports are read from their flight logs.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
import yaml

from duss.launch import Child, ProcessGroup
from duss.stack import mission_argv
from flightlog import read_events
from tests.agent.driver import tolerant_agent
from tests.gcs.stack import Stack, start_stack

pytestmark = [pytest.mark.flight, pytest.mark.timeout(300), pytest.mark.xdist_group("gcs-lost")]

STEPS = [
    {"takeoff": {"altitude": 4, "timeout_s": 60}},
    {"set_formation": {"shape": "line"}},
    {"wait_formed": {"tolerance": 0.5, "hold_s": 2, "timeout_s": 60}},
    {"hover": {"seconds": 12}},  # agent 2 is killed as this starts: lost 5 s later
    {"set_formation": {"shape": "line", "spacing": 6}},
    {"wait_formed": {"tolerance": 0.5, "hold_s": 2, "timeout_s": 60}},
    {"land": {"timeout_s": 90}},
]
SURVIVORS = (1, 3)


def wait_log(child: Child, text: str, stack: Stack, timeout: float) -> str:
    end = time.monotonic() + timeout
    while text not in child.log_text():
        broken = stack.crashed()
        assert not broken, f"stack broken while waiting for {text!r}: {broken}"
        assert child.alive() or text in child.log_text(), f"runner exited:\n{child.log_text()}"
        assert time.monotonic() < end, f"runner never printed {text!r}:\n{child.log_text()}"
        time.sleep(0.2)
    return child.log_text()


def wait_exit(child: Child, stack: Stack, timeout: float) -> str:
    end = time.monotonic() + timeout
    while child.alive():
        broken = stack.crashed()
        assert not broken, f"stack broken while the runner ran: {broken}\n{child.log_text()}"
        assert time.monotonic() < end, f"runner still running:\n{child.log_text()}"
        time.sleep(0.3)
    return child.log_text()


# Real agents for the two policies that keep the survivors flying (on with the mission, or
# holding on a link the runner keeps up). `land_all` and `abort` land the survivors and the
# runner waits for them: their choice of command is checked on the link
# (tests/gcs/test_mission_runner.py), agents landing on LAND_ALL and LAND in tests/agent.
@pytest.mark.parametrize("policy", ["continue", "hold"])
def test_an_agent_killed_mid_mission(
    procs: ProcessGroup, ports: object, tmp_path: Path, policy: str
) -> None:
    stack = start_stack(
        procs,
        ports,
        tmp_path,
        3,
        name=f"lost-{policy}",  # type: ignore[arg-type]
        agent=tolerant_agent(),
    )
    hold_s = stack.cfg.agent.gcs_loss_hold_s
    mission = tmp_path / "lost.yaml"
    mission.write_text(
        yaml.safe_dump(
            {"name": "lost", "on_failure": "land", "on_vehicle_lost": policy, "steps": STEPS}
        )
    )
    runner = procs.start(
        "mission",
        mission_argv(
            mission, stack.cfg_path, stack.run_dir, stack.epoch, ["--connect-timeout", "60"]
        ),
    )
    wait_log(runner, "step 4/7 hover seconds=12 ...", stack, 150)
    stack.kill_agent(2)
    t_kill = time.monotonic()
    out = wait_log(runner, "vehicle 2 silent for", stack, 30)
    print(f"\n{policy}: vehicle 2 lost {time.monotonic() - t_kill:.1f} s after kill -9")

    if policy == "continue":
        out = wait_exit(runner, stack, 150)
        assert runner.popen.returncode == 1, out  # done, but not with every vehicle
        assert "continuing without it (on_vehicle_lost: continue)" in out
        assert "mission lost: INCOMPLETE, completed without vehicle(s) 2" in out
        # The second formation went to the two survivors only, as a formation of two.
        events = read_events(stack.run_dir / "events.csv")
        for v in SURVIVORS:
            assert any(
                str(e.vehicle) == str(v)
                and e.kind == "formation"
                and "spacing=6" in e.detail
                and "of 2 " in e.detail
                for e in events
            ), v
    else:
        wait_log(runner, "(on_vehicle_lost: hold)", stack, 30)
        stack.wait_rows("the survivors holding", lambda r: r["state"] == "hold", 20)
        end = time.monotonic() + 2 * hold_s + 1.0  # long past the agents' GCS-loss T1
        while time.monotonic() < end:
            rows = stack.wait_rows(
                "hold without failsafe", lambda r: r["state"] == "hold" and r["failsafe"] == "", 5
            )
            assert all(r["armed"] == "1" for r in rows.values()), rows
            assert runner.alive(), runner.log_text()
            time.sleep(0.5)
        assert "keeping the swarm link up" in runner.log_text()
        runner.signal(signal.SIGINT)  # the operator lands them
        out = wait_exit(runner, stack, 30)
        assert runner.popen.returncode == 130, out
        assert "vehicle 2: NO ACK (lost)" in out
    assert "Traceback" not in out and "exception" not in out, out
    # The survivors are down and disarmed: the runner stayed until they were.
    rows = stack.wait_rows(
        "the survivors landed",
        lambda r: r["state"] == "landed" and r["armed"] == "0",
        60 if policy == "hold" else 5,
    )
    assert set(rows) == set(SURVIVORS)
    failsafes = [
        e
        for e in read_events(stack.run_dir / "events.csv")
        if e.kind == "failsafe" and "gcs_lost" in e.detail
    ]
    assert failsafes == [], failsafes
