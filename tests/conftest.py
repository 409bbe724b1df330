"""Fixtures shared by every test room: disjoint UDP port blocks and process reaping.

Parallel tests (pytest-xdist) must never share a UDP port: MAVSDK's udpin socket lets a second
process bind the same port, so a leftover client could keep another test's vehicle flying. Each
test gets its own block of PORT_BLOCK ports, chosen from the worker id and a per-worker counter.
Two suites run at once on one machine (two checkouts, say) keep apart by giving each its own
DUSS_TEST_PORT_BASE (default 20000): a suite with two workers uses 8,000 ports from there.

Real PX4: DUSS_PX4_BIN names a PX4 SITL build's bin/px4 (`make test` sets it to
../shared/px4-v1.16.0-sitl/bin/px4 when that exists and the variable is unset). Without it the
tests marked `px4` skip; with it, a `px4` test that skips is a failure, so a CI that has PX4
runs every PX4 test or fails. A PX4 test that fails after PX4 itself stopped publishing its
simulated sensors (tests/px4_faults.py) runs once more; any other failure stands.
"""

from __future__ import annotations

import itertools
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from duss.launch import ProcessGroup
from duss.netlab import Netlab
from duss.ports import BLOCK_SIZE, Ports
from tests.px4_faults import px4_sensor_stall

PORT_BLOCK = BLOCK_SIZE
FIRST_PORT = int(os.environ.get("DUSS_TEST_PORT_BASE", "20000"))
BLOCKS_PER_WORKER = 10
_counter = itertools.count()


# The layout of a test's block is the demo's and the benchmarks' (duss.ports.Ports.block).
PortBlock = Ports


def _worker_index() -> int:
    wid = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(wid[2:]) if wid.startswith("gw") and wid[2:].isdigit() else 0


def _block_is_free(base: int) -> bool:
    for port in Ports.block(base).firsts():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_block() -> PortBlock:
    """The next free block of this worker (a test that needs two calls this once more)."""
    worker = _worker_index()
    for _ in range(BLOCKS_PER_WORKER):
        slot = next(_counter) % BLOCKS_PER_WORKER
        base = FIRST_PORT + (worker * BLOCKS_PER_WORKER + slot) * PORT_BLOCK
        if base + PORT_BLOCK > 65000:
            raise RuntimeError("too many xdist workers for the port plan")
        if _block_is_free(base):
            return Ports.block(base)
    raise RuntimeError("no free port block for this test")


def px4_bin() -> str | None:
    """The PX4 binary the PX4 tests fly, or None (they skip)."""
    return os.environ.get("DUSS_PX4_BIN") or None


AUTOPILOTS = [
    pytest.param("sim", id="sim"),
    pytest.param(
        "px4",
        id="px4",
        marks=[
            pytest.mark.px4,
            pytest.mark.skipif(px4_bin() is None, reason="DUSS_PX4_BIN not set (real PX4 SITL)"),
        ],
    ),
]


#: The only failure a PX4 test is run again for (pytest-rerunfailures matches its name).
PX4_FAULT_RERUN = pytest.mark.flaky(reruns=1, only_rerun=["Px4InternalFault"])


class Px4InternalFault(AssertionError):
    """A PX4 test failed after PX4's own simulated sensors went silent (tests/px4_faults.py)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """PX4 tests get their one rerun; flights run first (a stable sort, the order otherwise
    kept). xdist hands out work in collection order, so the minute-long flights and their
    groups start early and the seconds-long unit tests fill the two workers' ends: with the
    flights last, one worker could still fly for minutes while the other had nothing left."""
    for item in items:
        if item.get_closest_marker("px4") is not None:
            item.add_marker(PX4_FAULT_RERUN)
    items.sort(key=lambda item: item.get_closest_marker("flight") is None)


@pytest.hookimpl(hookwrapper=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> Iterator[None]:
    """A PX4 test that failed after PX4 said its sensors went silent fails as Px4InternalFault
    (the original failure its cause), the one failure PX4_FAULT_RERUN runs again."""
    outcome = yield
    exc = outcome.exception  # type: ignore[attr-defined]
    if exc is None or pyfuncitem.get_closest_marker("px4") is None:
        return
    tmp = pyfuncitem.funcargs.get("tmp_path")
    fault = px4_sensor_stall(tmp) if isinstance(tmp, Path) else ""
    if fault:
        named = Px4InternalFault(fault)
        named.__cause__ = exc
        outcome.force_exception(named)  # type: ignore[attr-defined]


@pytest.fixture(params=AUTOPILOTS)
def autopilot(request: pytest.FixtureRequest) -> str:
    """'sim' (our simulator) or 'px4' (real PX4 SITL via `duss sitl --px4`)."""
    return str(request.param)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """With DUSS_PX4_BIN set, a skipped PX4 test fails: PX4 was named, so it must have run."""
    outcome = yield
    rep = outcome.get_result()  # type: ignore[attr-defined]
    if rep.skipped and px4_bin() is not None and item.get_closest_marker("px4") is not None:
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = (
            f"PX4 test skipped although DUSS_PX4_BIN={px4_bin()} names a PX4 binary: {reason}"
        )


@pytest.fixture
def ports() -> PortBlock:
    return free_block()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[ProcessGroup]:
    """A ProcessGroup whose children are reaped when the test ends, pass or fail."""
    group = ProcessGroup(log_dir=tmp_path / "proc-logs")
    try:
        yield group
    finally:
        group.stop_all()


@pytest.fixture
def netlab(procs: ProcessGroup) -> Iterator[Callable[..., Netlab]]:
    """Make a `duss.netlab.Netlab` (GCS, simulator and agent hosts in network namespaces).

    Skips, saying why, where namespaces cannot be created. Every process of the test is
    stopped before the lab's namespaces are removed, pass or fail.
    """
    from duss.netlab import unavailable_reason

    why = unavailable_reason()
    if why is not None:
        pytest.skip(f"network namespaces unavailable: {why}")
    labs: list[Netlab] = []

    def make(count: int, **kwargs: Any) -> Netlab:
        lab = Netlab(count, **kwargs).up()
        labs.append(lab)
        return lab

    try:
        yield make
    finally:
        procs.stop_all()
        for lab in labs:
            lab.down()
