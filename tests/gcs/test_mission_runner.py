"""The mission runner's failure paths and its CLI, against real swarm-link receivers.

Successful flights need real agents and are in test_flight.py; here the vehicles only ack (or
reject) and report the states the test gives them, so every way a mission must stop is checked.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from duss.launch import Child, ProcessGroup
from duss.stack import mission_argv
from flightlog import read_events
from gcs import Mission, parse_mission
from gcs.cli import interruptible
from swarmconfig import dump_swarm
from swarmlink import AckStatus, CommandKind
from tests.gcs.linkswarm import LinkSwarm, swarm_config, wait_until

POS = {1: (0.0, 0.0), 2: (8.0, 0.0), 3: (16.0, 0.0)}


async def test_connect_timeout_names_the_silent_vehicles(ports: object) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission({"name": "t", "steps": [{"takeoff": {"altitude": 5}}]})
    async with LinkSwarm(cfg) as swarm, Mission.connect(cfg) as m:
        swarm[1].send_state()
        result = await m.run(spec, connect_timeout_s=0.5)
    assert not result.ok
    assert "connect: timed out" in result.reason and "[2, 3]" in result.reason
    assert all(not v.commands for v in swarm.all())  # nothing airborne: nothing sent


async def test_rejected_takeoff_stops_with_the_reason_and_applies_on_failure(
    ports: object, tmp_path: Path
) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission(
        {"name": "t", "on_failure": "land", "steps": [{"takeoff": {"altitude": 5}}, {"hover": 1}]}
    )
    async with LinkSwarm(cfg) as swarm:
        swarm[2].reject[CommandKind.TAKEOFF] = "battery 12% below battery_low"
        swarm.stream()
        async with Mission.connect(cfg, run_dir=tmp_path, epoch=time.time()) as m:
            result = await m.run(spec, connect_timeout_s=5)
    assert not result.ok and result.failed_step is not None
    assert result.failed_step.index == 0
    assert "takeoff rejected (vehicle 2: battery 12% below battery_low)" in result.reason
    assert all(CommandKind.LAND in v.kinds() for v in swarm.all())  # on_failure: land
    events = read_events(tmp_path / "events.csv")
    details = [(e.kind, e.detail) for e in events]
    assert ("command", "takeoff altitude=5") in details
    assert any(k == "info" and "failed at step 1" in d for k, d in details)


async def test_step_timeout(ports: object) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission(
        {
            "name": "t",
            "on_failure": "none",
            "steps": [{"takeoff": {"altitude": 5, "timeout_s": 0.5}}],
        }
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.stream()  # the vehicles ack but stay idle
        async with Mission.connect(cfg) as m:
            result = await m.run(spec, connect_timeout_s=5)
    assert not result.ok
    assert "takeoff: timed out after 0.5 s (waiting for 1:idle 2:idle 3:idle)" in result.reason
    assert all(v.kinds() == [CommandKind.TAKEOFF] for v in swarm.all())


async def test_failsafe_during_a_step_ends_the_mission(ports: object) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission({"name": "t", "on_failure": "hold", "steps": [{"hover": 10}]})
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        async with Mission.connect(cfg) as m:
            task = asyncio.create_task(m.run(spec, connect_timeout_s=5))
            await asyncio.sleep(0.5)
            swarm[3].send_state(failsafe="loop_stall", agent_state="hold")
            result = await asyncio.wait_for(task, 5)
    assert not result.ok
    assert "vehicle 3 failsafe: loop_stall (state hold)" in result.reason
    assert all(CommandKind.HOLD in v.kinds() for v in swarm.all())


async def test_formation_uses_assigned_slots_and_is_logged(ports: object, tmp_path: Path) -> None:
    cfg = swarm_config(ports)
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        async with Mission.connect(cfg, run_dir=tmp_path) as m:
            await m.wait_connected(5)
            await m.set_formation("triangle", spacing=6.0, heading_deg=30.0)
    cmd = swarm[1].commands[-1]
    assert cmd.kind is CommandKind.SET_FORMATION and cmd.shape == "triangle"
    assert (cmd.spacing, cmd.heading_deg) == (6.0, 30.0)
    assert sorted(cmd.slots.values()) == [0, 1, 2] and cmd.target == pytest.approx((8.0, 0.0))
    ev = [e for e in read_events(tmp_path / "events.csv") if e.kind == "formation"]
    assert len(ev) == 1 and ev[0].detail == "shape=triangle spacing=6 heading_deg=30"


def _mission_file(tmp_path: Path, steps: list[object]) -> Path:
    import yaml

    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump({"name": "cli", "on_failure": "none", "steps": steps}))
    return p


@pytest.mark.parametrize(
    ("sig", "stdout"),
    [(signal.SIGINT, "log"), (signal.SIGTERM, "log"), (signal.SIGHUP, "gone")],
    ids=["ctrl-c", "sigterm", "sighup-terminal-gone"],
)
async def test_cli_interrupt_sends_land_all_and_waits_for_acks(
    sig: signal.Signals, stdout: str, ports: object, tmp_path: Path, procs: ProcessGroup
) -> None:
    """A Ctrl-C, a `kill` or a hang-up lands the swarm. The hang-up case's stdout is a pipe
    whose reader is gone before the runner writes its first line, as a closed terminal or SSH
    session leaves it: the progress fails (EPIPE), the mission and its LAND-ALL must not."""
    cfg = swarm_config(ports)
    cfg_path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    mission = _mission_file(tmp_path, [{"set_formation": {"shape": "line"}}, {"hover": 60}])
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        if stdout == "log":
            child = procs.start("mission", mission_argv(mission, cfg_path))
        else:
            popen = subprocess.Popen(
                mission_argv(mission, cfg_path),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
            assert popen.stdout is not None
            popen.stdout.close()
            child = Child("mission", popen, None)
            procs.children.append(child)
        await wait_until(
            lambda: all(CommandKind.SET_FORMATION in v.kinds() for v in swarm.all()),
            timeout=30,
            what="the mission's first step at every vehicle",
        )
        if stdout == "log":
            await wait_until(lambda: "hover" in child.log_text(), timeout=10, what="hover step")
        assert child.alive()
        child.signal(sig)
        await wait_until(lambda: not child.alive(), timeout=15, what="runner exit")
        assert all(CommandKind.LAND_ALL in v.kinds() for v in swarm.all())
    out = child.log_text()
    assert child.popen.returncode == 128 + sig, out
    if stdout == "log":
        assert "sending EMERGENCY LAND-ALL" in out and "land-all acked by every vehicle" in out


async def test_a_stopped_mission_sends_no_further_step(ports: object, tmp_path: Path) -> None:
    """Mission.stop with no cancel of its task, as when the cancel was lost: the next step must
    not reach the swarm, nor a failure's follow-up."""
    cfg = swarm_config(ports)
    spec = parse_mission(
        {
            "name": "t",
            "on_failure": "land",
            "steps": [{"hover": 0.3}, {"set_formation": {"shape": "line"}}],
        }
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        async with Mission.connect(cfg, run_dir=tmp_path) as m:

            def progress(p: object) -> None:
                if getattr(p, "kind", "") == "start" and getattr(p, "index", -1) == 0:
                    m.stop()  # as the first step (the hover) starts

            task = asyncio.ensure_future(m.run(spec, progress))
            await asyncio.wait({task}, timeout=30)
            assert task.cancelled()
        assert all(not v.commands for v in swarm.all()), [v.kinds() for v in swarm.all()]
    assert any(e.detail.startswith("mission stopped") for e in read_events(tmp_path / "events.csv"))


async def test_an_interrupt_lands_first_and_outlasts_a_swallowed_cancel() -> None:
    """A step that swallows one cancel, as Python 3.11's wait_for does when the acks it waits
    for complete in the same loop turn: the interrupt must still stop the mission, after
    LAND-ALL went out."""
    order: list[str] = []

    async def step() -> None:
        try:
            await asyncio.sleep(60)
        except asyncio.CancelledError:
            order.append("cancel swallowed")  # wait_for returned the acks instead
        await asyncio.sleep(60)  # the mission flies on
        order.append("flew on")

    async def land_all() -> dict[int, str]:
        order.append("land_all")
        return {1: "accepted"}

    task = asyncio.create_task(step())
    loop = asyncio.get_running_loop()
    interrupt: asyncio.Future[int] = loop.create_future()
    loop.call_later(0.05, interrupt.set_result, signal.SIGINT)
    landing = await asyncio.wait_for(interruptible(task, interrupt, land_all), 10)
    assert landing is not None and await landing == {1: "accepted"}
    assert task.cancelled()
    assert order == ["land_all", "cancel swallowed"]


async def test_a_mission_that_ends_first_is_not_interrupted() -> None:
    async def land_all() -> dict[int, str]:
        raise AssertionError("LAND-ALL without an interrupt")

    task = asyncio.create_task(asyncio.sleep(0.01, result="done"))
    never: asyncio.Future[int] = asyncio.get_running_loop().create_future()
    assert await interruptible(task, never, land_all) is None
    assert task.result() == "done"


def test_cli_check_prints_the_steps() -> None:
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "duss",
            "mission",
            "check",
            str(root / "configs" / "missions" / "paper.yaml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "mission paper:" in out.stdout and "set_formation shape=triangle" in out.stdout


def test_cli_bad_mission_file_is_one_line_error(tmp_path: Path) -> None:
    bad = _mission_file(tmp_path, [{"goto": {"x": 1}}])
    out = subprocess.run(
        [sys.executable, "-m", "duss", "mission", "check", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "steps[0].goto: missing y" in out.stderr and "Traceback" not in out.stderr


async def test_cli_failure_exits_1_with_plain_progress(
    ports: object, tmp_path: Path, procs: ProcessGroup
) -> None:
    cfg = swarm_config(ports)
    cfg_path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    mission = _mission_file(tmp_path, [{"takeoff": {"altitude": 5}}])
    async with LinkSwarm(cfg) as swarm:
        swarm[1].reject[CommandKind.TAKEOFF] = "not idle: hold"
        swarm.stream()
        child = procs.start("mission", mission_argv(mission, cfg_path, tmp_path))
        await wait_until(lambda: not child.alive(), timeout=40, what="runner exit")
    out = child.log_text()
    assert child.popen.returncode == 1, out
    assert "connect ...\n" in out  # not a TTY: one plain line per step event
    assert "step 1/1 takeoff altitude=5: FAILED" in out
    assert (
        "mission cli: FAILED at step 1 takeoff altitude=5: takeoff rejected (vehicle 1: not idle: hold)"
        in out
    )
    assert (tmp_path / "events.csv").exists()


async def test_a_failure_the_agent_reports_ends_the_step_at_once(ports: object) -> None:
    """A takeoff first accepted and then reported failed (the agent could not arm) does not
    wait out the step's timeout: the step fails with the agent's reason."""
    cfg = swarm_config(ports)
    spec = parse_mission(
        {
            "name": "t",
            "on_failure": "land",
            "steps": [{"takeoff": {"altitude": 5, "timeout_s": 60}}],
        }
    )
    reason = "takeoff ended in idle: takeoff failed: arm: COMMAND_DENIED"
    async with LinkSwarm(cfg) as swarm:
        swarm.stream()
        async with Mission.connect(cfg) as m:
            task = asyncio.create_task(m.run(spec, connect_timeout_s=5))
            v2 = swarm[2]
            await wait_until(lambda: CommandKind.TAKEOFF in v2.kinds(), timeout=10, what="takeoff")
            await asyncio.sleep(0.5)  # accepted, then the arming fails on that vehicle
            v2.receiver.complete(v2.commands[-1].cmd_id, cfg.gcs_id, reason, AckStatus.REJECTED)
            result = await asyncio.wait_for(task, 20)
    assert not result.ok and result.failed_step is not None
    assert result.reason == f"takeoff failed (vehicle 2: {reason})"
    assert result.failed_step.duration_s < 30  # not the 60 s timeout
    assert result.followup == "on_failure: land"
    assert all(CommandKind.LAND in v.kinds() for v in swarm.all())


LOST_POLICY_STEPS = [{"hover": 8}, {"set_formation": {"shape": "line", "spacing": 6}}, {"hover": 1}]


@pytest.mark.parametrize("policy", ["continue", "hold", "land_all", "abort"])
async def test_lost_vehicle_policy(ports: object, tmp_path: Path, policy: str) -> None:
    """Vehicle 2 goes silent during the first hover; each policy does what the file says."""
    cfg = swarm_config(ports)
    spec = parse_mission(
        {"name": "t", "on_failure": "land", "on_vehicle_lost": policy, "steps": LOST_POLICY_STEPS}
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        async with Mission.connect(cfg, run_dir=tmp_path) as m:
            task = asyncio.create_task(m.run(spec, connect_timeout_s=5))
            await asyncio.sleep(1.0)
            swarm.silent.add(2)
            result = await asyncio.wait_for(task, 30)
    survivors = [swarm[1], swarm[3]]
    assert not result.ok and result.lost == (2,)
    # Nothing is sent to a silent vehicle, but LAND_ALL, which goes to every vehicle (one that
    # can still hear lands too) ...
    assert swarm[2].kinds() == ([CommandKind.LAND_ALL] if policy == "land_all" else [])
    if policy == "continue":  # ... the mission goes on with the others
        assert result.failed_step is None and len(result.outcomes) == 3
        assert result.reason.startswith("completed without vehicle(s) 2: vehicle 2 silent for")
        assert "(lost at step 1 hover seconds=8)" in result.reason
        for v in survivors:
            cmd = v.commands[-1]
            assert cmd.kind is CommandKind.SET_FORMATION and set(cmd.slots) == {1, 3}
            assert cmd.targets == (1, 3)
        details = [e.detail for e in read_events(tmp_path / "events.csv")]
        assert any("continuing without it (on_vehicle_lost: continue)" in d for d in details)
        return
    assert result.failed_step is not None and result.failed_step.index == 0
    assert result.reason.startswith("vehicle 2 silent for")
    sent = {"hold": CommandKind.HOLD, "land_all": CommandKind.LAND_ALL, "abort": CommandKind.LAND}
    assert (
        result.followup
        == {
            "hold": "on_vehicle_lost: hold",
            "abort": "on_failure: land",
            "land_all": "on_vehicle_lost: land_all",
        }[policy]
    )
    assert all(v.kinds() == [sent[policy]] for v in survivors), [v.kinds() for v in survivors]


async def test_cli_keeps_the_link_up_while_vehicles_fly(
    ports: object, tmp_path: Path, procs: ProcessGroup
) -> None:
    """A failed mission with on_failure none leaves the swarm flying: the runner must not take
    the GCS heartbeats away (the vehicles would fall into their GCS-loss failsafe)."""
    cfg = swarm_config(ports)
    cfg_path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    p = tmp_path / "m.yaml"
    import yaml

    p.write_text(
        yaml.safe_dump(
            {
                "name": "cli",
                "on_failure": "none",
                "on_vehicle_lost": "abort",
                "steps": [{"hover": 60}],
            }
        )
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        child = procs.start("mission", mission_argv(p, cfg_path))
        await wait_until(lambda: "hover" in child.log_text(), timeout=30, what="hover step")
        swarm.silent.add(2)
        await wait_until(
            lambda: "keeping the swarm link up" in child.log_text(),
            timeout=15,
            what="the runner waiting for the vehicles",
        )
        assert (
            "mission cli: FAILED at step 1 hover seconds=60: vehicle 2 silent for"
            in child.log_text()
        )
        assert "vehicle(s) 1, 3 still armed or in the air" in child.log_text()
        beats = len(swarm[1].heartbeats)
        gcs_loss_land = cfg.agent.gcs_loss_land_s
        await asyncio.sleep(3.0)  # the runner stays; its heartbeats go on
        assert child.alive() and len(swarm[1].heartbeats) >= beats + 3, gcs_loss_land
        for v in (1, 3):
            swarm[v].send_state(
                agent_state="landed", armed=False, in_air=False, position=(0.0, 0.0, 0.0)
            )
        await wait_until(lambda: not child.alive(), timeout=15, what="runner exit after landing")
    assert child.popen.returncode == 1, child.log_text()
