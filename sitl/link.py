"""One PX4-style UDP MAVLink link of one vehicle: socket, partner latching, stream schedule.

PX4 binds the link's local port, sends to 127.0.0.1:remote from the start, and latches onto
the source address of the first datagram it receives (it never changes partner afterwards).
Messages of one tick are batched into one datagram (PX4 buffers a loop's output the same way),
kept under MAX_DATAGRAM bytes so every client's receive buffer holds it.
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass, field

import numpy as np

from duss.errors import LinkError
from sitl.mavwire import Decoder

MAX_DATAGRAM = 1200

# PX4 default stream rates (Hz): mavlink_main.cpp configure_streams_to_default, plus the SITL
# px4-rc.mavlink raises on the GCS link. HEARTBEAT is always 1 Hz.
ONBOARD_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0, "GPS_RAW_INT": 8.0, "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5, "VFR_HUD": 10.0, "ALTITUDE": 10.0, "SYSTEM_TIME": 1.0,
}
NORMAL_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0,
    "GLOBAL_POSITION_INT": 50.0, "LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "GPS_RAW_INT": 5.0, "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5, "VFR_HUD": 4.0, "ALTITUDE": 1.0,
}


STREAMS: tuple[str, ...] = tuple(ONBOARD_RATES)
STREAM_INDEX: dict[str, int] = {name: k for k, name in enumerate(STREAMS)}


def default_interval(name: str, onboard: bool, cap_hz: float | None) -> float:
    """PX4's default interval (s) of a stream on an ONBOARD or NORMAL link; inf = off."""
    hz = (ONBOARD_RATES if onboard else NORMAL_RATES).get(name, 0.0)
    if cap_hz is not None and name != "HEARTBEAT":
        hz = min(hz, cap_hz)
    return 1.0 / hz if hz > 0 else float("inf")


@dataclass
class LinkStats:
    rx_datagrams: int = 0
    rx_messages: int = 0
    tx_datagrams: int = 0
    tx_errors: int = 0
    tx_other_errors: int = 0


@dataclass
class Link:
    """A vehicle's UDP link in PX4 ONBOARD (API) or NORMAL (GCS) mode."""

    name: str
    bind: tuple[str, int]
    default_remote: tuple[str, int]
    onboard: bool
    intervals: np.ndarray  # (len(STREAMS),) seconds, inf = off; a row view of the world's table
    next_due: np.ndarray  # (len(STREAMS),) sim time of the next send; a row view as well
    rate_cap_hz: float | None = None
    sock: socket.socket = field(init=False)
    partner: tuple[str, int] | None = None
    seq: int = 0
    decoder: Decoder = field(default_factory=Decoder)
    stats: LinkStats = field(default_factory=LinkStats)
    param_queue: list[int] = field(default_factory=list)
    _out: list[bytes] = field(default_factory=list)
    _out_len: int = 0

    def __post_init__(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(self.bind)
        except OSError as exc:
            s.close()
            raise LinkError(f"cannot bind {self.name} UDP {self.bind[0]}:{self.bind[1]}: "
                            f"{exc.strerror}") from exc
        s.setblocking(False)
        self.sock = s
        for k, name in enumerate(STREAMS):
            self.intervals[k] = default_interval(name, self.onboard, self.rate_cap_hz)

    def interval(self, name: str) -> float:
        return float(self.intervals[STREAM_INDEX[name]])

    def set_interval(self, name: str, interval_us: float, now: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: 0 = default, -1 = off, else microseconds."""
        if interval_us == 0:
            iv = default_interval(name, self.onboard, self.rate_cap_hz)
        elif interval_us < 0:
            iv = float("inf")
        else:
            iv = max(interval_us * 1e-6, 1e-4)
        k = STREAM_INDEX[name]
        self.intervals[k] = iv
        self.next_due[k] = now if iv != float("inf") else float("inf")

    @property
    def dest(self) -> tuple[str, int]:
        return self.partner if self.partner is not None else self.default_remote

    def queue(self, frame: bytes) -> None:
        if self._out_len + len(frame) > MAX_DATAGRAM:
            self.flush()
        self._out.append(frame)
        self._out_len += len(frame)

    def next_seq(self) -> int:
        s = self.seq
        self.seq = (s + 1) & 0xFF
        return s

    def flush(self) -> None:
        if not self._out:
            return
        data = self._out[0] if len(self._out) == 1 else b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        try:
            self.sock.sendto(data, self.dest)
            self.stats.tx_datagrams += 1
        except OSError as exc:  # buffer full, ICMP refusal, ...: a datagram lost, like UDP
            self.stats.tx_errors += 1
            if exc.errno not in (errno.EAGAIN, errno.ECONNREFUSED, errno.ENOBUFS):
                self.stats.tx_other_errors += 1

    def receive(self, limit: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        """Drain up to `limit` datagrams; latch the partner on the first one."""
        out: list[tuple[bytes, tuple[str, int]]] = []
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            self.stats.rx_datagrams += 1
            if self.partner is None:
                self.partner = (addr[0], addr[1])
            out.append((data, addr))
        return out

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
