"""Fixtures shared by every test room: disjoint UDP port blocks and process reaping.

Parallel tests (pytest-xdist) must never share a UDP port: MAVSDK's udpin socket lets a second
process bind the same port, so a leftover client could keep another test's vehicle flying. Each
test gets its own block of PORT_BLOCK ports, chosen from the worker id and a per-worker counter.
Two suites run at once on one machine (two checkouts, say) keep apart by giving each its own
DUSS_TEST_PORT_BASE (default 20000): a suite with two workers uses 8,000 ports from there.
"""

from __future__ import annotations

import itertools
import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from duss.launch import ProcessGroup
from duss.stack import Ports

PORT_BLOCK = 400
FIRST_PORT = int(os.environ.get("DUSS_TEST_PORT_BASE", "20000"))
BLOCKS_PER_WORKER = 10
_counter = itertools.count()


# The layout of a test's block is the demo's and the benchmarks' (duss.stack.Ports.block).
PortBlock = Ports


def _worker_index() -> int:
    wid = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(wid[2:]) if wid.startswith("gw") and wid[2:].isdigit() else 0


def _block_is_free(base: int) -> bool:
    for port in (base, base + 100, base + 200, base + 300, base + 301):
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
