"""A small blocking pymavlink client for tests: send commands, wait for acks and messages."""

from __future__ import annotations

import math
import time
from typing import Any

from pymavlink import mavutil

MAV_RESULT = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
}


class MavClient:
    """pymavlink `udpin` on the port a PX4 link sends to, as QGC or a script would use it."""

    def __init__(self, port: int, source_system: int = 255, source_component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=source_system,
            source_component=source_component,
            dialect="common",
        )
        self.texts: list[str] = []

    @property
    def mav(self) -> Any:
        """The connection's current encoder. pymavlink starts a connection on MAVLink 1 (unless
        an earlier one in this process switched the whole process over) and replaces `conn.mav`
        at the first MAVLink 2 byte it receives; an encoder kept from before that keeps sending
        MAVLink 1, which drops every extension field (MISSION_REQUEST_LIST's mission_type).
        """
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def recv(
        self,
        types: list[str] | str | None = None,
        timeout: float = 3.0,
        sysid: int | None = None,
        cond: Any = None,
    ) -> Any:
        deadline = time.monotonic() + timeout
        want = [types] if isinstance(types, str) else types
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=max(0.01, deadline - time.monotonic()))
            if m is None:
                continue
            t = m.get_type()
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if want is not None and t not in want:
                continue
            if sysid is not None and m.get_srcSystem() != sysid:
                continue
            if cond is not None and not cond(m):
                continue
            return m
        return None

    def hello(self, sysid: int = 1) -> Any:
        """Wait for the first heartbeat, then answer so the simulator latches onto us."""
        hb = self.recv("HEARTBEAT", timeout=5.0, sysid=sysid)
        assert hb is not None, "no heartbeat"
        self.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        return hb

    def command(self, sysid: int, cmd: int, *params: float, target_component: int = 1) -> None:
        p = list(params) + [math.nan] * (7 - len(params))
        self.mav.command_long_send(sysid, target_component, cmd, 0, *p)

    def ack(self, cmd: int, timeout: float = 2.0, sysid: int | None = None) -> int | None:
        m = self.recv("COMMAND_ACK", timeout=timeout, sysid=sysid, cond=lambda a: a.command == cmd)
        return None if m is None else int(m.result)

    def command_ack(self, sysid: int, cmd: int, *params: float) -> int | None:
        self.command(sysid, cmd, *params)
        return self.ack(cmd, sysid=sysid)

    def wait_text(self, fragment: str, timeout: float = 3.0) -> str | None:
        for t in self.texts:
            if fragment in t:
                return t
        m = self.recv("STATUSTEXT", timeout=timeout, cond=lambda s: fragment in s.text)
        return None if m is None else str(m.text)

    def count(self, msg_type: str, seconds: float, sysid: int = 1) -> int:
        n = 0
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() == msg_type and m.get_srcSystem() == sysid:
                n += 1
        return n

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass
