"""End-to-end flights: real `duss sitl` and `duss agent` processes, MAVSDK, the swarm link.

A test driver stands in for the GCS (swarmlink CommandSender + heartbeats); the simulator's GCS
MAVLink link gives an independent view of each autopilot's mode. The same tests fly real PX4
SITL when DUSS_PX4_BIN names a px4 binary (the `autopilot` fixture).
"""

from __future__ import annotations

import asyncio
import math
import random
import signal
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from duss.launch import ProcessGroup
from flightlog import read_events
from swarmconfig import LinkConfig
from swarmlink import (
    Command,
    CommandKind,
    GcsHeartbeat,
    LinkEndpoint,
    Signer,
    VehicleState,
    dev_key,
    load_key,
)
from tests.agent.driver import GCS_ID, PX4_MAIN_OFFBOARD, Flight, flight, tolerant_agent
from tests.conftest import AUTOPILOTS

pytestmark = [pytest.mark.flight, pytest.mark.timeout(240)]

PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3


def e_f(states: dict[int, VehicleState], vids: Sequence[int]) -> float:
    """Translation-aligned formation error (docs/metrics.md) from the reported states."""
    p = np.array([states[v].position[:2] for v in vids])
    o = np.array([states[v].offset for v in vids])
    d = (p - p.mean(axis=0)) - (o - o.mean(axis=0))
    return float(np.sqrt((d**2).sum(axis=1).mean()))


def formed(vids: Sequence[int], shape: str, tol: float = 0.5):
    def pred(st: dict[int, VehicleState]) -> bool:
        return (
            all(
                v in st and st[v].agent_state == "formation" and st[v].formation == shape
                for v in vids
            )
            and e_f(st, vids) < tol
        )

    return pred


async def hold_for(
    f: Flight, seconds: float, vids: Sequence[int], state: str = "formation"
) -> None:
    """Stay `seconds` and check every listed vehicle keeps `state` the whole time."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for v in vids:
            s = f.driver.states[v]
            assert s.agent_state == state and s.failsafe == "", (v, s.agent_state, s.failsafe)
        await asyncio.sleep(0.1)


def stop_agents(f: Flight) -> None:
    """SIGINT every agent (clean exit, logs flushed) and wait for them."""
    for c in f.agents.values():
        f.procs.stop(c)


@pytest.mark.xdist_group("agent-flight-3")
async def test_killed_agent_falls_back_and_the_rest_keep_formation(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    async with flight(procs, ports, tmp_path, 3, autopilot=autopilot) as f:
        d = f.driver
        await f.take_off()
        await f.formation("line", 8.0, target=(5.0, 0.0))
        await d.wait_for(formed((1, 2, 3), "line"), 30, "line formed")
        assert (await f.mav.fresh(2)).main_mode == PX4_MAIN_OFFBOARD
        f.agents[2].signal(signal.SIGKILL)
        t_kill = time.monotonic()
        # The autopilot's own offboard-loss failsafe takes vehicle 2 out of Offboard.
        while f.mav.vehicles[2].main_mode == PX4_MAIN_OFFBOARD:
            assert time.monotonic() - t_kill < 15, "vehicle 2 stayed in Offboard"
            await asyncio.sleep(0.05)
        print(f"\nkill -9: vehicle 2 left Offboard after {time.monotonic() - t_kill:.2f} s")
        await d.wait_for(
            lambda st: all(2 not in st[v].neighbours for v in (1, 3)),
            10,
            "vehicle 2 dropped from the neighbour sets",
        )
        print(f"kill -9: dropped from neighbour sets after {time.monotonic() - t_kill:.2f} s")
        end = time.monotonic() + 6.0
        while time.monotonic() < end:
            st = d.states
            for v in (1, 3):
                assert st[v].agent_state == "formation" and st[v].failsafe == "", st[v]
            assert e_f(st, (1, 3)) < 1.0, e_f(st, (1, 3))
            await asyncio.sleep(0.1)
        assert not f.agents[2].alive()


@pytest.mark.xdist_group("agent-flight-3")
async def test_the_autopilot_s_own_geofence_landing_is_followed_not_fought(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    """The autopilot lands by itself (a geofence 8 m around home, GF_ACTION Land) while the
    vehicle flies to a formation target 20 m out: the agent follows it into landing and
    reports autopilot_land. PX4 v1.16 first holds for COM_FAIL_ACT_T (5 s): the agent's state
    follows that Hold too, but it sends none (PX4 takes a Hold command then for an operator
    taking over, and does not land: that happened before the agent knew)."""
    async with flight(procs, ports, tmp_path, 1, autopilot=autopilot, altitude=3.0) as f:
        d = f.driver
        await f.take_off()
        await f.mav.fresh(1)
        for _ in range(2):  # as QGC would, over the GCS link; a second copy changes nothing
            f.mav.set_param(1, "GF_MAX_HOR_DIST", 8.0)
            f.mav.set_param(1, "GF_ACTION", 5)
            await asyncio.sleep(0.5)
        await f.formation("line", 8.0, slots={1: 0}, target=(20.0, 0.0))
        await d.wait_for(
            lambda st: (
                st[1].agent_state in ("landing", "landed") and st[1].failsafe == "autopilot_land"
            ),
            40,
            "the agent following the autopilot's landing",
        )
        await d.wait_for(lambda st: st[1].agent_state == "landed" and not st[1].armed, 60, "landed")
        far = max(math.hypot(s.position[0], s.position[1]) for s in d.history[1])
        assert far < 20.0 - 2.0, far  # stopped well short of the formation target
        # why, in the autopilot's words, passed on to the GCS (warnings and worse only)
        said = [(t.vehicle_id, t.severity, t.text) for t in d.texts]
        assert (1, "critical", "Geofence: exceeding maximum distance to Home") in said, said
        assert all(
            sev in ("emergency", "alert", "critical", "error", "warning") for _, sev, _ in said
        )
    events = read_events(f.run_dir / "events.csv")
    failsafes = [e.detail for e in events if e.kind == "failsafe"]
    assert any(x.startswith("autopilot_land -> land") for x in failsafes), failsafes
    held = [x for x in failsafes if x.startswith("offboard_lost")]
    assert all("not sent" in x for x in held), failsafes


@pytest.mark.xdist_group("agent-flight-1")
async def test_gcs_loss_holds_after_t1_and_lands_after_t2(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    t1, t2 = 1.5, 4.0
    agent = tolerant_agent(gcs_loss_hold_s=t1, gcs_loss_land_s=t2)
    async with flight(procs, ports, tmp_path, 1, autopilot=autopilot, agent=agent) as f:
        d = f.driver
        await f.take_off()
        await f.formation("line", 8.0, slots={1: 0})
        await d.wait_for(formed((1,), "line"), 20, "in formation")
        # A node that holds the swarm key but is not the GCS keeps sending heartbeats and a
        # command: neither may keep the vehicle from its GCS-loss failsafe.
        key = load_key(f.cfg.key_file, f.cfg.kind, dev_name=f.cfg.name)
        impostor = await LinkEndpoint.open(254, ("127.0.0.1", ports.spare), key)
        answers: list[object] = []
        impostor.on_message = lambda msg, sender, addr: answers.append(msg)

        async def impersonate() -> None:
            seq = 0
            while True:
                seq += 1
                impostor.send(GcsHeartbeat(254, seq, time.time()), f.cfg.vehicle(1).link_addr)
                if seq % 5 == 1:
                    impostor.send(Command.goto(d.new_id(), 0.0, 30.0), f.cfg.vehicle(1).link_addr)
                await asyncio.sleep(0.2)

        d.heartbeats = False
        t0 = time.monotonic()
        task = asyncio.create_task(impersonate())
        try:
            await d.wait_for(
                lambda st: st[1].agent_state == "hold" and st[1].failsafe == "gcs_lost_hold",
                15,
                "hold",
            )
            t_hold = time.monotonic() - t0
            await d.wait_for(
                lambda st: (
                    st[1].agent_state in ("landing", "landed") and st[1].failsafe == "gcs_lost_land"
                ),
                20,
                "landing",
            )
            t_land = time.monotonic() - t0
        finally:
            task.cancel()
            impostor.close()
        assert answers == []  # not even a rejection: the agent does not talk to it
        print(
            f"\nGCS loss: hold after {t_hold:.2f} s (T1 {t1}), land after {t_land:.2f} s (T2 {t2})"
        )
        # Never early: the last heartbeat went out at most one period before t0.
        period = 1.0 / f.cfg.link.gcs_heartbeat_hz
        assert t_hold >= t1 - period and t_land >= t2 - period
        await d.wait_for(lambda st: st[1].agent_state == "landed" and not st[1].armed, 60, "landed")
    refused = [
        e.detail
        for e in read_events(f.run_dir / "events.csv")
        if str(e.vehicle) == "1" and "refused datagrams" in e.detail
    ]
    assert refused and "node 254" in refused[0] and "GCS id(s) 255 only" in refused[0], refused


@pytest.mark.xdist_group("agent-flight-1")
async def test_frozen_control_loop_is_held_by_the_watchdog(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    agent = tolerant_agent(loop_stall_s=0.5)
    hooks = {1: {"DUSS_FAULT_HOOKS": "1"}}
    async with flight(
        procs, ports, tmp_path, 1, autopilot=autopilot, agent=agent, agent_env=hooks
    ) as f:
        d = f.driver
        await f.take_off()
        await f.formation("line", 8.0, slots={1: 0})
        await d.wait_for(formed((1,), "line"), 20, "in formation")
        await d.send(Command.goto(d.new_id(), 0.0, 40.0))  # moving when it freezes
        await d.wait_for(lambda st: math.hypot(*st[1].velocity[:2]) > 1.5, 20, "moving")
        f.agents[1].signal(signal.SIGUSR1)
        t0 = time.monotonic()
        await d.wait_for(
            lambda st: st[1].agent_state == "hold" and st[1].failsafe == "loop_stall",
            10,
            "hold by the loop watchdog",
        )
        print(
            f"\nloop stall: hold reported {time.monotonic() - t0:.2f} s after the freeze "
            f"(limit {agent.loop_stall_s} s)"
        )
        mav = f.mav.vehicles[1]
        t_mode = time.monotonic()
        while not (
            (mav.custom_mode >> 16) & 0xFF == PX4_MAIN_AUTO
            and (mav.custom_mode >> 24) & 0xFF == PX4_SUB_LOITER
        ):
            assert time.monotonic() - t_mode < 5, "autopilot not in Hold"
            await asyncio.sleep(0.05)
        # Hold stops the vehicle although MAVSDK still repeats the frozen loop's last setpoint.
        await asyncio.sleep(3.0)
        p0 = np.array(d.states[1].position)
        await asyncio.sleep(2.0)
        assert np.linalg.norm(np.array(d.states[1].position) - p0) < 1.0
        f.agents[1].signal(signal.SIGUSR1)  # unfreeze: it stays in hold until commanded
        await asyncio.sleep(1.0)
        assert d.states[1].agent_state == "hold" and f.agents[1].alive()


# On the built-in simulator only: what is judged is the agent's link, which hands the autopilot
# nothing of what it drops (the test passed on both autopilots until 24 Dec, when it was cut
# to one for the suite's time).
@pytest.mark.xdist_group("agent-flight-1")
@pytest.mark.parametrize("autopilot", [p for p in AUTOPILOTS if p.id == "sim"])
async def test_garbage_and_forged_datagrams_change_nothing(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    vids = (1, 2)
    async with flight(procs, ports, tmp_path, 2, autopilot=autopilot) as f:
        d = f.driver
        await f.take_off()
        await f.formation("line", 8.0, target=(2.5, 0.0))
        await d.wait_for(formed(vids, "line"), 30, "line formed")
        before = {v: d.states[v] for v in vids}
        target = f.cfg.vehicle(1).link_addr
        rng = random.Random(7)
        wrong = dev_key("not-this-swarm")
        real = load_key(f.cfg.key_file, f.cfg.kind, dev_name=f.cfg.name)
        async with await LinkEndpoint.open(GCS_ID, ("127.0.0.1", ports.spare), wrong) as forger:
            me = before[1]
            forged: list[Command | GcsHeartbeat] = [
                Command.simple(CommandKind.LAND_ALL, d.new_id()),
                Command.kill(d.new_id(), "KILL-DISARM-IN-AIR"),
                Command.goto(d.new_id(), 500.0, 500.0),
                Command.simple(CommandKind.HOLD, d.new_id()),
                GcsHeartbeat(GCS_ID, 1, time.time()),
            ]
            # A "neighbour" sitting on top of vehicle 1 would push it away if believed.
            fake_peer = VehicleState(2, time.time(), me.position, (0.0, 0.0, 0.0), seq=10**6)
            genuine = Signer(real, GCS_ID).seal(Command.simple(CommandKind.LAND_ALL, d.new_id()))
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                forger.send_raw(rng.randbytes(rng.randrange(0, 1400)), target)
                for msg in forged:
                    forger.send(msg, target)
                async with await LinkEndpoint.open(
                    2, ("127.0.0.1", ports.spare + 1), wrong
                ) as peer:
                    peer.send(fake_peer, target)
                cut = rng.randrange(1, len(genuine))
                forger.send_raw(genuine[:cut], target)  # truncated genuine LAND_ALL
                flipped = bytearray(genuine)
                flipped[rng.randrange(len(flipped))] ^= 0x40
                forger.send_raw(bytes(flipped), target)  # one bit off
                await asyncio.sleep(0.02)
        await hold_for(f, 2.0, vids)
        after = {v: d.states[v] for v in vids}
        for v in vids:
            assert after[v].agent_state == "formation" and after[v].failsafe == ""
            assert after[v].last_cmd_id == before[v].last_cmd_id
            assert after[v].armed and f.agents[v].alive()
        assert e_f(d.states, vids) < 0.5
        assert (await f.mav.fresh(1)).main_mode == PX4_MAIN_OFFBOARD


@pytest.mark.xdist_group("agent-flight-1")
async def test_land_all_lands_at_once_and_wrong_commands_are_rejected(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    vids = (1, 2)
    async with flight(procs, ports, tmp_path, 2, autopilot=autopilot) as f:
        d = f.driver
        await f.take_off()
        await f.formation("line", 8.0, target=(2.5, 0.0))
        await d.wait_for(formed(vids, "line"), 30, "line formed")
        acks = await d.send(Command.takeoff(d.new_id(), 5.0))
        assert all(a.status.value == "rejected" and "takeoff" in a.reason for a in acks.values()), (
            acks
        )
        acks = await d.send(Command.set_formation(d.new_id(), "line", 8.0, slots={1: 0, 2: 5}))
        assert all(a.status.value == "rejected" for a in acks.values()), acks
        assert d.sender is not None
        t0 = time.monotonic()
        progress = d.sender.land_all()
        assert await progress.wait(10.0), progress.status
        t_ack = time.monotonic() - t0
        while not all(
            (f.mav.vehicles[v].custom_mode >> 16) & 0xFF == 4
            and (f.mav.vehicles[v].custom_mode >> 24) & 0xFF == 6
            for v in vids
        ):
            assert time.monotonic() - t0 < 10, "autopilots not in Land"
            await asyncio.sleep(0.02)
        t_land = time.monotonic() - t0
        print(
            f"\nLAND_ALL: acked by all after {t_ack:.3f} s, every autopilot in Land after "
            f"{t_land:.2f} s"
        )
        await d.wait_for(d.all_in(vids, "emergency_land", "landed"), 5, "emergency_land")
        acks = await d.send(Command.simple(CommandKind.HOLD, d.new_id()))
        assert all(
            a.status.value == "rejected" and "emergency" in a.reason for a in acks.values()
        ), acks
        await d.wait_for(
            lambda st: all(st[v].agent_state == "landed" and not st[v].armed for v in vids),
            60,
            "landed",
        )


@pytest.mark.xdist_group("agent-flight-1")
async def test_confirmed_kill_disarms_in_the_air(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    async with flight(procs, ports, tmp_path, 1, autopilot=autopilot, altitude=3.0) as f:
        d = f.driver
        await f.take_off()
        assert (await f.mav.fresh(1)).armed
        acks = await d.send(Command.kill(d.new_id(), "KILL-DISARM-IN-AIR"))
        assert acks[1].status.value == "accepted", acks
        await d.wait_for(
            lambda st: st[1].agent_state == "killed" and not st[1].armed, 10, "killed and disarmed"
        )
        t0 = time.monotonic()
        while f.mav.vehicles[1].armed:
            assert time.monotonic() - t0 < 5, "autopilot still armed"
            await asyncio.sleep(0.05)


@pytest.mark.xdist_group("agent-flight-3")
async def test_formation_holds_over_an_impaired_link(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    """The paper's field link: 200-600 ms delay and loss, applied at every agent's endpoint."""
    vids = (1, 2, 3)
    link = LinkConfig(delay="200-600ms", loss="10%", seed=5)
    async with flight(procs, ports, tmp_path, 3, autopilot=autopilot, link=link) as f:
        d = f.driver
        await f.take_off()
        await f.formation("triangle", 8.0, target=(5.0, 0.0))
        await d.wait_for(formed(vids, "triangle", tol=1.0), 40, "triangle formed")
        await hold_for(f, 5.0, vids)
        assert e_f(d.states, vids) < 1.0
        ages = [d.states[v].nbr_age_p50 for v in vids]
        print(f"\nimpaired link: neighbour age p50 {ages} s, e_F {e_f(d.states, vids):.2f} m")
        assert all(0.2 <= a <= 0.9 for a in ages), ages  # the delay shows up as information age
