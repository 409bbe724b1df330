"""Multi-host runs on one machine: every node in a network namespace of its own.

The GCS (`duss mission run`), two simulators (one swarm split by `--first-id`) and three agents
each run on their own host of a bridged /24; nothing of it is on loopback. Skips, saying why,
where network namespaces cannot be created.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import report
from duss.launch import ProcessGroup
from duss.netlab import Netlab, lab_namespaces
from duss.stack import mission_argv, sitl_argv, start_agents, swarm_ports
from swarmconfig import dump_swarm, sitl_swarm

QUICK = Path(__file__).resolve().parents[2] / "configs" / "missions" / "quick.yaml"


def _sim(
    ports: Any, origin: Any, first_id: int, count: int, bind: str, agents: list[str], gcs: str
) -> list[str]:
    hosts = ["--bind", bind, "--api-remote-host", ",".join(agents), "--gcs-remote-host", gcs]
    home = (origin.lat, origin.lon, origin.alt)
    options = [*hosts, "--status-interval", "0"]
    return sitl_argv(ports, count, home=home, spacing=5, first_id=first_id, options=options)


@pytest.mark.flight
@pytest.mark.multihost
@pytest.mark.timeout(400)
def test_mission_across_hosts_gcs_apart_from_agents(
    netlab: Callable[..., Netlab], procs: ProcessGroup, ports: Any, tmp_path: Path
) -> None:
    lab = netlab(3, sims=2)
    vids = (1, 2, 3)
    cfg = sitl_swarm(
        3,
        **swarm_ports(ports),
        gcs_host=lab.gcs.address,
        vehicle_hosts=[lab.agent(v).address for v in vids],
    )
    assert cfg.gcs_addr[0] != "127.0.0.1" and len({v.link_host for v in cfg.vehicles}) == 3
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    cfg_path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    sim2 = lab.hosts["sim2"]
    sims = [
        procs.start(
            "sitl-a",
            lab.sim.argv(
                _sim(
                    ports,
                    cfg.origin,
                    1,
                    2,
                    lab.sim.address,
                    [lab.agent(1).address, lab.agent(2).address],
                    lab.gcs.address,
                )
            ),
        ),
        procs.start(
            "sitl-b",
            sim2.argv(
                _sim(ports, cfg.origin, 3, 1, sim2.address, [lab.agent(3).address], lab.gcs.address)
            ),
        ),
    ]
    epoch = time.time()
    agents = start_agents(
        procs,
        cfg_path,
        run_dir,
        vids,
        epoch,
        connect_timeout=20.0,
        netns={v: lab.agent(v).netns for v in vids},
    )
    mission = procs.start(
        "mission",
        lab.gcs.argv(mission_argv(QUICK, cfg_path, run_dir, epoch)),
    )
    deadline = time.monotonic() + 300
    while mission.alive() and time.monotonic() < deadline:
        broken = [c for c in (*sims, *agents.values()) if not c.alive()]
        assert not broken, f"{broken[0].name} exited:\n{broken[0].log_text()[-3000:]}"
        time.sleep(0.5)
    assert not mission.alive(), "the mission did not end in 300 s"
    assert mission.popen.returncode == 0, mission.log_text()[-3000:]
    for c in agents.values():
        procs.stop(c)
    # every host sent and received across its own veth: the GCS talked to the agents, each
    # agent to its simulator and peers, and each simulator served its own vehicles
    traffic = {role: lab.traffic(h) for role, h in lab.hosts.items()}
    assert all(sent > 200 and received > 200 for sent, received in traffic.values()), traffic
    m = report.score_run(run_dir)
    print(
        f"\nnetns mission: e_F {m.steady_formation_error_m:.3f} m, d_min "
        f"{m.min_separation_m:.2f} m, traffic (sent, received) {traffic}"
    )
    assert m.vehicles == vids
    assert m.passed(), m.summary()


def test_labs_are_unique_and_always_removed(netlab: Callable[..., Netlab]) -> None:
    a, b = netlab(1), netlab(1)
    assert a.tag != b.tag and not set(a.namespaces) & set(b.namespaces)
    assert sorted(lab_namespaces(a.tag)) == sorted(a.namespaces)
    # a's GCS host reaches a's simulator host across a's bridge (a TCP reset: "refused")
    probe = ["python3", "-c", "import socket,sys; s=socket.create_connection((sys.argv[1], 9), 1)"]
    res = subprocess.run(a.gcs.argv([*probe, a.sim.address]), capture_output=True, text=True)
    assert "refused" in res.stderr.lower(), res.stderr  # a host answered (RST): reachable
    a.down()
    assert lab_namespaces(a.tag) == []


def test_a_failed_build_leaves_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    from duss import netlab as nl

    if nl.unavailable_reason() is not None:
        pytest.skip("network namespaces unavailable")
    lab = Netlab(2)
    real = nl._ip

    def failing(*args: str, check: bool = True) -> Any:
        if args[:2] == ("-n", lab.agent(2).netns) and "addr" in args:
            raise nl.NetlabError("injected failure")
        return real(*args, check=check)

    monkeypatch.setattr(nl, "_ip", failing)
    with pytest.raises(nl.NetlabError, match="injected"):
        lab.up()
    monkeypatch.setattr(nl, "_ip", real)
    assert lab_namespaces(lab.tag) == []
