"""The simulator's link side: serial (pty) API links, a swarm split over several simulators."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from duss.errors import ConfigError
from sitl import World, WorldConfig
from sitl.link import SerialLink


@pytest.fixture
def world_factory() -> Iterator[Any]:
    worlds: list[World] = []

    def make(**kw: Any) -> World:
        w = World(WorldConfig(gcs_link=False, boot_s=0.0, **kw)).start()
        worlds.append(w)
        return w

    yield make
    for w in worlds:
        w.stop()


class PtyClient:
    """The client end of a serial link: opens the slave path as MAVSDK would."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=191)
        self.mav.robust_parsing = True

    def send(self, msg: Any) -> None:
        os.write(self.fd, msg.pack(self.mav))

    def messages(self, seconds: float) -> list[Any]:
        out: list[Any] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                time.sleep(0.005)
                continue
            out += [m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out

    def wait_for(self, pred: Any, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.messages(0.05):
                if pred(m):
                    return m
        return None

    def close(self) -> None:
        os.close(self.fd)


def test_serial_api_on_ptys_both_directions(world_factory: Any) -> None:
    w = world_factory(count=2, first_id=3, serial_api=True)
    links = w.api_links
    assert all(isinstance(lk, SerialLink) for lk in links)
    paths = [lk.path for lk in links]  # type: ignore[attr-defined]
    assert all(p.startswith("/dev/pts/") for p in paths) and len(set(paths)) == 2
    assert w.api_link_lines() == [
        f"vehicle {3 + k} API serial {paths[k]} 921600 baud" for k in range(2)
    ]
    for k, path in enumerate(paths):
        c = PtyClient(path)
        try:
            hb = c.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5.0)
            assert hb is not None and hb.get_srcSystem() == 3 + k
            c.send(mavlink2.MAVLink_command_long_message(3 + k, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            got = c.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 5.0)
            assert got is not None and got.get_srcSystem() == 3 + k
        finally:
            c.close()
    assert links[0].partner == (paths[0], 921600)


def test_serial_link_is_paced_at_the_baud_rate(world_factory: Any) -> None:
    # PX4's onboard streams are ~14 kB/s: 921600 baud carries them, 57600 (5.76 kB/s) cannot,
    # and the excess is dropped whole at the transmit buffer instead of queueing without end.
    fast = world_factory(count=1, serial_api=True)
    slow = world_factory(count=1, serial_api=True, serial_baud=57600)
    # ATTITUDE per simulated second: a loaded machine slows the simulator's loop, and the
    # count per wall second with it (26 in 2 s once, against 118 on the slow link later).
    att, drops = [], []
    for w in (fast, slow):
        c = PtyClient(w.api_links[0].path)  # type: ignore[attr-defined]
        try:
            c.messages(0.5)  # what queued while nobody read the port
            before, t0 = w.api_links[0].stats.tx_errors, w.sim_time
            got = c.messages(2.0)
            drops.append(w.api_links[0].stats.tx_errors - before)
            sim_s = w.sim_time - t0
        finally:
            c.close()
        assert sim_s > 0.2, f"the simulator barely ran ({sim_s:.2f} s in 2 s)"
        att.append(sum(m.get_type() == "ATTITUDE" for m in got) / sim_s)
    assert drops[0] == 0 and drops[1] > 0, drops
    assert 0 < att[1] < 0.8 * att[0], att


def test_first_id_shifts_ids_ports_and_spawn(world_factory: Any, ports: Any) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", ports.api_remote + 4))  # vehicle id 5 = swarm index 4
    rx.settimeout(5.0)
    try:
        whole = World(WorldConfig(count=6, gcs_link=False, serial_api=True))  # no ports taken
        part = world_factory(
            count=2, first_id=5, api_remote_base=ports.api_remote, api_local_base=ports.api_local
        )
        whole.close()
        assert [v.sysid for v in part.vehicles] == [5, 6]
        assert part.vehicles[0].params["MAV_SYS_ID"] == 5
        assert [lk.bind[1] for lk in part.api_links] == [ports.api_local + 4, ports.api_local + 5]
        assert part.origins.tolist() == whole.origins[4:].tolist()
        mav = mavlink2.MAVLink(None)
        data, _ = rx.recvfrom(65535)
        ids = {m.get_srcSystem() for m in mav.parse_buffer(data) or []}
        assert ids == {5}
    finally:
        rx.close()


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"count": 3, "first_id": 249}, "system ids"),
        ({"count": 2, "serial_api": True, "serial_devices": ("/dev/ttyUSB0",)}, "one per vehicle"),
        ({"count": 1, "serial_api": True, "serial_baud": 12345}, "baud"),
        ({"count": 3, "api_remote_hosts": ("10.0.0.1", "10.0.0.2")}, "one per vehicle"),
    ],
)
def test_link_options_are_checked(kw: dict[str, Any], words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        WorldConfig(**kw).validate()


def test_missing_serial_device_is_a_clear_error() -> None:
    from duss.errors import LinkError

    with pytest.raises(LinkError, match="/nonexistent/ttyX"):
        World(WorldConfig(count=1, serial_api=True, serial_devices=("/nonexistent/ttyX",)))
