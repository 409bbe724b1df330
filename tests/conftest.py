"""Fixtures shared by every test room: disjoint UDP port blocks and process reaping.

Parallel tests (pytest-xdist) must never share a UDP port: MAVSDK's udpin socket lets a second
process bind the same port, so a leftover client could keep another test's vehicle flying. Each
test gets its own block of PORT_BLOCK ports, chosen from the worker id and a per-worker counter.
"""

from __future__ import annotations

import itertools
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from duss.launch import ProcessGroup

PORT_BLOCK = 400
FIRST_PORT = 20000
BLOCKS_PER_WORKER = 10
_counter = itertools.count()


@dataclass(frozen=True)
class PortBlock:
    """A test's private port range, laid out like PX4 SITL but shifted.

    api_remote+i  : where the vehicle i's onboard/API link sends (MAVSDK listens), PX4 14540+i
    api_local+i   : the simulator's API socket, PX4 14580+i
    gcs_local+i   : the simulator's GCS socket, PX4 18570+i
    gcs_remote    : where every GCS link sends, PX4 14550
    link_gcs      : the swarm-link port of the GCS
    link_vehicle+i: the swarm-link port of agent i (i from 0)
    """

    base: int

    @property
    def api_remote(self) -> int:
        return self.base

    @property
    def api_local(self) -> int:
        return self.base + 100

    @property
    def gcs_local(self) -> int:
        return self.base + 200

    @property
    def gcs_remote(self) -> int:
        return self.base + 300

    @property
    def link_gcs(self) -> int:
        return self.base + 301

    @property
    def link_vehicle(self) -> int:
        return self.base + 302

    @property
    def spare(self) -> int:
        """First of a few ports (base+395..399) a test may use for its own sockets."""
        return self.base + 395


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


@pytest.fixture
def ports() -> PortBlock:
    worker = _worker_index()
    for _ in range(BLOCKS_PER_WORKER):
        slot = next(_counter) % BLOCKS_PER_WORKER
        base = FIRST_PORT + (worker * BLOCKS_PER_WORKER + slot) * PORT_BLOCK
        if base + PORT_BLOCK > 65000:
            raise RuntimeError("too many xdist workers for the port plan")
        if _block_is_free(base):
            return PortBlock(base)
    raise RuntimeError("no free port block for this test")


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[ProcessGroup]:
    """A ProcessGroup whose children are reaped when the test ends, pass or fail."""
    group = ProcessGroup(log_dir=tmp_path / "proc-logs")
    try:
        yield group
    finally:
        group.stop_all()
