"""A day of sorties: the same running autopilots and agents fly takeoff, formation, land several
times in a row (three on PX4, two on the built-in simulator), each sortie its own `duss mission
run` (a new GCS process, as a field crew runs them). Real processes throughout; the same test
flies real PX4 SITL with DUSS_PX4_BIN.

After a landing the autopilot goes back to the mode it flew before Land: OFFBOARD, where it will
not arm without setpoints (PX4's UserModeIntention). Each next takeoff therefore has to leave
it for Hold first; the autopilots' own MAVLink link shows both.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
import yaml

from duss.launch import ProcessGroup
from duss.stack import mission_argv
from flightlog import read_events
from tests.agent.driver import PX4_MAIN_OFFBOARD, rig

pytestmark = [
    pytest.mark.flight,
    pytest.mark.timeout(900),
    pytest.mark.xdist_group("agent-flight-3"),
]

# Three on PX4, the judge; two on the built-in simulator, enough to show what it must predict (the
# second takeoff leaving OFFBOARD for Hold) within the suite's time budget.
SORTIES = {"px4": 3, "sim": 2}
SORTIE = {
    "name": "sortie",
    "on_failure": "land",
    "steps": [
        {"takeoff": {"altitude": 4, "timeout_s": 60}},
        {"set_formation": {"shape": "line", "spacing": 6}},
        {"wait_formed": {"tolerance": 0.5, "hold_s": 3, "timeout_s": 60}},
        {"land": {"timeout_s": 90}},
    ],
}
HOLD_BEFORE_ARMING = "Hold selected before arming"


async def test_sorties_in_a_row_with_the_same_agents_and_autopilots(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    sorties = SORTIES[autopilot]
    mission = tmp_path / "sortie.yaml"
    mission.write_text(yaml.safe_dump(SORTIE, sort_keys=False))
    # A GCS id other than the default: the runner and the agents both take it from the YAML.
    async with rig(procs, ports, tmp_path, 3, autopilot=autopilot, altitude=4.0, gcs_id=200) as r:
        for n in range(1, sorties + 1):
            t0 = time.monotonic()
            runner = procs.start(
                f"mission-{n}",
                mission_argv(mission, r.cfg_path, r.run_dir, r.epoch, ["--connect-timeout", "60"]),
            )
            while runner.alive():
                assert time.monotonic() - t0 < 300, f"sortie {n} unfinished:\n{runner.log_text()}"
                broken = r.crashed()
                assert not broken, f"sortie {n}: {broken}\n{runner.log_text()}"
                await asyncio.sleep(0.5)
            out = runner.log_text()
            assert runner.popen.returncode == 0 and "mission sortie: OK" in out, out
            print(f"\nsortie {n}: {time.monotonic() - t0:.1f} s from runner start to exit")
            # Down and disarmed, and (as PX4 does) back in OFFBOARD, which cannot arm as it is.
            deadline = time.monotonic() + 10
            while not all(
                not r.mav.vehicles[v].armed and r.mav.vehicles[v].main_mode == PX4_MAIN_OFFBOARD
                for v in r.vids
            ):
                modes = {v: (r.mav.vehicles[v].main_mode, r.mav.vehicles[v].armed) for v in r.vids}
                assert time.monotonic() < deadline, f"after sortie {n}: (main mode, armed) {modes}"
                await asyncio.sleep(0.1)
        assert not r.crashed()
    # Sorties 2 and 3 each began by leaving OFFBOARD for Hold; the first began in Hold.
    events = read_events(r.run_dir / "events.csv")
    for v in r.vids:
        left = [e for e in events if str(e.vehicle) == str(v) and HOLD_BEFORE_ARMING in e.detail]
        assert len(left) == sorties - 1, [e.detail for e in events if str(e.vehicle) == str(v)]
        assert all("OFFBOARD" in e.detail for e in left)
    gcs = [e for e in events if str(e.vehicle) == "gcs" and e.kind == "info"]
    assert sum("mission sortie done" in e.detail for e in gcs) == sorties
