"""The stack's options: the simulator's MAVLink GCS links (PX4's up to 20 vehicles, none beyond
unless asked) and the agent hosts' autopilot client."""

from __future__ import annotations

import argparse

import pytest

from duss.demo import build_parser, resolve_hosts, run
from duss.errors import ConfigError
from duss.ports import Ports
from duss.stack import (
    DEFAULT_HOST_SIZE,
    MAVLINK_GCS_UP_TO,
    add_agent_host_options,
    agent_host_options,
    autopilot_clients,
    check_sim,
    mavlink_gcs,
    sim_argv,
)
from swarmconfig import sitl_swarm


@pytest.mark.parametrize(
    ("argv", "count", "on"),
    [
        ([], MAVLINK_GCS_UP_TO, True),
        ([], MAVLINK_GCS_UP_TO + 1, False),
        (["--mavlink-gcs"], 100, True),
        (["--no-mavlink-gcs"], 3, False),
    ],
)
def test_the_mavlink_gcs_links_follow_the_count_unless_asked(
    argv: list[str], count: int, on: bool
) -> None:
    args = build_parser().parse_args(["--count", str(count), *argv])
    assert mavlink_gcs(args, count) is on


def test_a_stack_without_gcs_links_starts_either_simulator_without_them() -> None:
    ports = Ports.block(41000, 3)
    cfg = sitl_swarm(3, api_remote_base=ports.api_remote)
    assert "--no-gcs-link" in sim_argv(cfg, ports, mavlink_gcs=False)
    assert "--no-gcs-link" not in sim_argv(cfg, ports)
    assert "--no-gcs-link" in sim_argv(cfg, ports, mavlink_gcs=False, px4="/opt/px4/bin/px4")
    check_sim(cfg, ports, mavlink_gcs=False)  # `duss sitl` accepts what the stack passes


def test_parameter_defaults_reach_the_simulator_and_are_checked_by_it() -> None:
    ports = Ports.block(41000, 2)
    cfg = sitl_swarm(2, api_remote_base=ports.api_remote)
    argv = sim_argv(cfg, ports, params={"MPC_TKO_SPEED": 2.5, "COM_DISARM_LAND": 0.5})
    pairs = [argv[i + 1] for i, a in enumerate(argv) if a == "--param"]
    assert pairs == ["MPC_TKO_SPEED=2.5", "COM_DISARM_LAND=0.5"]
    check_sim(cfg, ports, params={"MPC_TKO_SPEED": 2.5})
    with pytest.raises(ConfigError, match="MPC_TKO_SPED"):  # not a parameter it models
        check_sim(cfg, ports, params={"MPC_TKO_SPED": 2.5})


def test_the_mavlink_client_is_the_agent_hosts_default_and_reaches_hosts_only() -> None:
    """Agent hosts get `--mavlink-client` unless told otherwise; a process per vehicle keeps
    MAVSDK (the field's), and a demo asked for the client with one refuses rather than ignores."""
    ap = argparse.ArgumentParser()
    add_agent_host_options(ap)
    hosts = ap.parse_args([])
    assert agent_host_options(hosts) == ("--mavlink-client",)
    assert autopilot_clients(hosts) == "pymavlink on each agent's event loop"
    assert agent_host_options(ap.parse_args(["--no-mavlink-client"])) == ()
    assert autopilot_clients(ap.parse_args(["--no-mavlink-client"])) == "a MAVSDK per vehicle"
    assert agent_host_options(ap.parse_args(["--host-size", "1"])) == ()
    assert agent_host_options(ap.parse_args(["--shared-mavsdk"])) == ("--shared-mavsdk",)
    assert autopilot_clients(ap.parse_args(["--shared-mavsdk"])) == "one MAVSDK per host"
    assert agent_host_options(ap.parse_args(["--mavlink-client"])) == ("--mavlink-client",)
    demo = build_parser().parse_args(["--count", "3", "--mavlink-client"])
    with pytest.raises(ConfigError, match="--mavlink-client is for agent hosts"):
        run(demo)
    for argv, client in (([], True), (["--no-mavlink-client"], False)):
        big = build_parser().parse_args(["--count", "30", "--port-base", "41000", *argv])
        resolve_hosts(big)
        assert big.host_size == DEFAULT_HOST_SIZE and big.mavlink_client is client
    small = build_parser().parse_args(["--count", "3"])
    resolve_hosts(small)
    assert small.host_size == 1 and small.mavlink_client is False
