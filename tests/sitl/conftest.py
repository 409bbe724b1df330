"""Start `duss sitl` in a subprocess on the test's private port block and wait until bound."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from duss.errors import DussError
from duss.launch import Child, ProcessGroup
from duss.stack import sitl_argv, wait_sim_ready
from tests.conftest import px4_bin


def sim_args(ports: object, count: int, *extra: str) -> list[str]:
    return sitl_argv(ports, count, options=["--status-interval", "2", *extra])  # type: ignore[arg-type]


def wait_ready(child: Child, timeout: float = 60.0) -> None:
    """The banner is printed once every socket is bound (with --px4: once PX4 is ready)."""
    try:
        wait_sim_ready(child, timeout)
    except DussError as e:
        raise AssertionError(str(e)) from None


@pytest.fixture
def start_sim(procs: ProcessGroup, ports: object, tmp_path: Path) -> Callable[..., Child]:
    """Start the simulator; `px4=True` starts real PX4 (DUSS_PX4_BIN) instead."""

    def _start(count: int, *extra: str, name: str = "sitl", px4: bool = False) -> Child:
        if px4:
            binary = px4_bin()
            assert binary, "DUSS_PX4_BIN is not set"
            extra = ("--px4", binary, "--work-dir", str(tmp_path / f"{name}-px4"), *extra)
        child = procs.start(name, sim_args(ports, count, *extra))
        wait_ready(child)
        return child

    return _start
