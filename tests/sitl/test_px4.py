"""`duss sitl --px4` with a real PX4 build (DUSS_PX4_BIN names its bin/px4; skipped without one).

What the backend promises (docs/sitl.md, "Real PX4"): the layout's links and no others, vehicle i
as system id i+1 with its home from the layout, nothing written into the PX4 build, parallel
runs on disjoint port blocks that do not interfere, clear errors, every PX4 process reaped.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import psutil
import pymap3d
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink2

from duss.launch import Child, ProcessGroup
from sitl.world import DEFAULT_HOME
from tests.cli import duss_refuses
from tests.conftest import PortBlock, free_block, px4_bin
from tests.sitl.conftest import sim_args, wait_ready

PX4_BIN = px4_bin()
F = TypeVar("F", bound=Callable[..., Any])


def px4_test(f: F) -> F:
    """Marks of a test that runs real PX4 (grouped: at most one such test flies per worker)."""
    for mark in (
        pytest.mark.px4,
        pytest.mark.flight,
        pytest.mark.timeout(180),
        pytest.mark.xdist_group("px4-sitl"),
        pytest.mark.skipif(PX4_BIN is None, reason="DUSS_PX4_BIN is not set"),
    ):
        f = mark(f)
    return f


def _start(
    procs: ProcessGroup, ports: PortBlock, count: int, work: Path, *extra: str, name: str = "px4"
) -> Child:
    assert PX4_BIN is not None
    child = procs.start(
        name, sim_args(ports, count, "--px4", PX4_BIN, "--work-dir", str(work), *extra)
    )
    wait_ready(child, timeout=60.0)
    return child


def _px4_processes(child: Child) -> list[psutil.Process]:
    """The autopilots the simulator started (not its short-lived `px4-listener` clients)."""
    out = []
    for p in psutil.Process(child.pid).children():
        with contextlib.suppress(psutil.NoSuchProcess):
            if p.name() == "px4" and "-i" in p.cmdline():
                out.append(p)
    return out


async def _healthy(tel: Any) -> None:
    async for h in tel.subscribe_health():
        if h.is_global_position_ok and h.is_home_position_ok:
            return


async def _relative_altitude(tel: Any) -> float:
    async for p in tel.subscribe_position():
        return float(p.relative_altitude_m)
    raise AssertionError("no position")


async def _fly(port: int, sysid: int, altitude: float = 3.0) -> float:
    """Connect as an API client, take off to `altitude`, land; returns the highest altitude."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=30.0)
        assert system is not None
        assert await system.get_system_id() == sysid
        tel, action = TelemetryAsync(system), ActionAsync(system)
        await asyncio.wait_for(_healthy(tel), 40.0)
        await action.set_takeoff_altitude(altitude)
        await action.arm()
        await action.takeoff()
        top, t0 = 0.0, time.monotonic()
        while top < altitude - 0.5:
            assert time.monotonic() - t0 < 40, f"vehicle {sysid} reached only {top:.1f} m"
            top = max(top, await _relative_altitude(tel))
        await action.land()
        return top


def test_a_bad_px4_path_is_a_clear_error(tmp_path: Path) -> None:
    for path, message in (
        ("/nonexistent/px4", "not an executable PX4 binary"),
        (sys.executable, "not the bin/px4 of a PX4 SITL build"),
    ):
        duss_refuses(["sitl", "--px4", path, "--work-dir", str(tmp_path / "w")], message)
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize("option", ["--wind=3,90", "--gps-noise=0.5", "--no-gps=0"])
def test_builtin_only_options_are_refused_with_px4(tmp_path: Path, option: str) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "duss", "sitl", "--px4", "/nonexistent/px4", option],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "built-in simulator" in out.stderr, out.stderr


@px4_test
@pytest.mark.parametrize("gcs", [True, False], ids=["gcs-link", "no-gcs-link"])
async def test_px4_opens_exactly_the_links_of_the_layout(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path, gcs: bool
) -> None:
    assert PX4_BIN is not None
    build = Path(PX4_BIN).resolve().parent.parent
    before = {p: p.stat().st_mtime for p in build.rglob("*")}
    # The test is the API clients and the GCS: it binds their ports before PX4 boots.
    socks = {}
    for port in (ports.api_remote, ports.api_remote + 1, ports.gcs_remote):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        socks[port] = s
    try:
        child = _start(procs, ports, 2, tmp_path / "work", *([] if gcs else ["--no-gcs-link"]))
        pids = _px4_processes(child)
        assert len(pids) == 2, child.log_text()
        bound = {c.laddr.port for p in pids for c in p.net_connections(kind="udp")}
        want = {ports.api_local, ports.api_local + 1}
        if gcs:
            want |= {ports.gcs_local, ports.gcs_local + 1}
        assert bound == want, (sorted(bound), child.log_text())
        # Each link carries its vehicle's HEARTBEAT (system id i+1) from the expected port.
        seen: dict[int, set[tuple[int, int]]] = {p: set() for p in socks}
        parsers = {p: mavlink2.MAVLink(None) for p in socks}
        homes: dict[int, tuple[float, float]] = {}
        deadline = time.monotonic() + 20.0
        expect = {
            ports.api_remote: {(1, ports.api_local)},
            ports.api_remote + 1: {(2, ports.api_local + 1)},
            ports.gcs_remote: {(1, ports.gcs_local), (2, ports.gcs_local + 1)} if gcs else set(),
        }
        while time.monotonic() < deadline and (
            any(not expect[p] <= seen[p] for p in socks) or len(homes) < 2
        ):
            for port, s in socks.items():
                while True:  # drain: PX4 streams hundreds of messages a second per link
                    try:
                        data, addr = s.recvfrom(65536)
                    except BlockingIOError:
                        break
                    for msg in parsers[port].parse_buffer(data) or []:
                        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                            seen[port].add((msg.get_srcSystem(), addr[1]))
                        if msg.get_type() == "HOME_POSITION" and port != ports.gcs_remote:
                            homes[msg.get_srcSystem()] = (msg.latitude * 1e-7, msg.longitude * 1e-7)
            await asyncio.sleep(0.005)
        assert seen == expect, seen
        assert set(homes) == {1, 2}, homes
        # Homes from the layout (line east, 5 m): vehicle 2 is 5 m east of vehicle 1.
        lat0, lon0, alt0 = DEFAULT_HOME
        for sysid, east in ((1, 0.0), (2, 5.0)):
            e, n, _ = pymap3d.geodetic2enu(*homes[sysid], alt0, lat0, lon0, alt0)
            assert math.hypot(e - east, n) < 1.0, (sysid, e, n)
        procs.stop(child)
        assert child.popen.returncode == 0, child.log_text()
        assert not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in pids)
    finally:
        for s in socks.values():
            s.close()
    # PX4's files are in the work dir, never in the build.
    for v in (1, 2):
        assert (tmp_path / "work" / f"vehicle-{v}" / "out.log").stat().st_size > 0
        assert list((tmp_path / "work" / f"vehicle-{v}" / "log").rglob("*.ulg"))
    assert {p: p.stat().st_mtime for p in build.rglob("*")} == before


@px4_test
async def test_two_px4_runs_at_once_on_different_port_blocks_both_fly(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    other = free_block()
    assert other.base != ports.base
    a = _start(procs, ports, 1, tmp_path / "a", name="px4-a")
    b = _start(procs, other, 1, tmp_path / "b", name="px4-b")
    inst = {ports.api_local, other.api_local}
    cmdlines = [" ".join(p.cmdline()) for c in (a, b) for p in _px4_processes(c)]
    assert {int(c.split(" -i ")[1].split()[0]) for c in cmdlines} == inst, cmdlines
    tops = await asyncio.gather(_fly(ports.api_remote, 1), _fly(other.api_remote, 1))
    print(f"\ntwo PX4 runs at once: both flew, to {tops[0]:.1f} m and {tops[1]:.1f} m")
    assert a.alive() and b.alive()
    for c in (a, b):
        procs.stop(c)
        assert c.popen.returncode == 0, c.log_text()


@px4_test
def test_a_dead_instance_is_reported_and_the_rest_reaped(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    child = _start(procs, ports, 2, tmp_path / "work", "--no-gcs-link")
    pids = _px4_processes(child)
    victim = next(p for p in pids if f"-i {ports.api_local + 1}" in " ".join(p.cmdline()))
    victim.kill()
    assert child.popen.wait(timeout=30) == 1, child.log_text()
    assert (
        f"vehicle 2 (PX4 instance {ports.api_local + 1}) exited with code -9" in child.log_text()
    ), child.log_text()
    assert not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in pids)


@px4_test
def test_a_port_in_use_is_a_clear_error(
    procs: ProcessGroup, ports: PortBlock, tmp_path: Path
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports.gcs_local + 1))
        out = subprocess.run(
            sim_args(ports, 2, "--px4", PX4_BIN, "--work-dir", str(tmp_path / "w")),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert out.returncode == 1, out.stdout + out.stderr
    assert f"udp {ports.gcs_local + 1} is in use" in out.stderr, out.stderr
