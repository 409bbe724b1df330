"""One PX4-style MAVLink link of one vehicle: UDP socket or serial port, stream schedule.

UDP: PX4 binds the link's local port, sends to its partner address (`mavlink start -t`, by
default 127.0.0.1) at the remote port from the start, and latches onto the source address of
the first datagram it receives (it never changes partner afterwards). Messages of one tick are
batched into one datagram (PX4 buffers a loop's output the same way), kept under MAX_DATAGRAM
bytes so every client's receive buffer holds it.

Serial: a companion computer on TELEM2 (`MAV_1_CONFIG`, `SER_TEL2_BAUD`). The port is a
pseudo-terminal pair the simulator creates (the client opens the slave `/dev/pts/N`) or a real
device. The byte stream is paced at the baud rate (10 bits a byte) through a small transmit
buffer; what does not fit is dropped whole, as PX4 does when a UART's buffer is full.
"""

from __future__ import annotations

import errno
import os
import socket
import termios
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from duss.errors import LinkError
from sitl.mavwire import Decoder

MAX_DATAGRAM = 1200

# PX4 default stream rates (Hz): mavlink_main.cpp configure_streams_to_default, plus the SITL
# px4-rc.mavlink raises on the GCS link. HEARTBEAT is always 1 Hz.
ONBOARD_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "GPS_RAW_INT": 8.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "VFR_HUD": 10.0,
    "ALTITUDE": 10.0,
    "SYSTEM_TIME": 1.0,
    "HIL_STATE_QUATERNION": 0.0,  # off unless requested; PX4 streams SIH's ground truth in it
}
NORMAL_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "VFR_HUD": 4.0,
    "ALTITUDE": 1.0,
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
    onboard: bool
    intervals: np.ndarray  # (len(STREAMS),) seconds, inf = off; a row view of the world's table
    next_due: np.ndarray  # (len(STREAMS),) sim time of the next send; a row view as well
    rate_cap_hz: float | None = None
    sock: socket.socket = field(init=False, repr=False)
    partner: tuple[str, int] | None = None
    seq: int = 0
    decoder: Decoder = field(default_factory=Decoder)
    stats: LinkStats = field(default_factory=LinkStats)
    param_queue: list[int] = field(default_factory=list)
    _out: list[bytes] = field(default_factory=list)
    _out_len: int = 0
    bind: tuple[str, int] = field(default=("127.0.0.1", 0), kw_only=True)
    default_remote: tuple[str, int] = field(default=("127.0.0.1", 0), kw_only=True)

    def __post_init__(self) -> None:
        self._open()
        for k, name in enumerate(STREAMS):
            self.intervals[k] = default_interval(name, self.onboard, self.rate_cap_hz)

    def _open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(self.bind)
        except OSError as exc:
            s.close()
            raise LinkError(
                f"cannot bind {self.name} UDP {self.bind[0]}:{self.bind[1]}: {exc.strerror}"
            ) from exc
        s.setblocking(False)
        self.sock = s

    def fileno(self) -> int:
        """The descriptor the world's epoll waits on."""
        return self.sock.fileno()

    def describe(self) -> str:
        return f"udp {self.bind[0]}:{self.bind[1]} -> {self.default_remote[0]}:{self.default_remote[1]}"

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

    def queue_many(self, frames: list[bytes]) -> None:
        """queue() of each frame in turn (the same datagrams), in one call."""
        out = self._out
        n = self._out_len
        for frame in frames:
            size = len(frame)
            if n + size > MAX_DATAGRAM:
                self._out_len = n
                self.flush()  # clears `out` in place
                n = 0
            out.append(frame)
            n += size
        self._out_len = n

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


#: termios speed constants by baud rate (the ones Linux UARTs and ptys take).
BAUD_RATES: dict[int, int] = {
    b: getattr(termios, f"B{b}")
    for b in (
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
        1500000,
        2000000,
        3000000,
    )
    if hasattr(termios, f"B{b}")
}
#: Transmit buffer of a serial link (PX4's UART TX buffer is of this order).
SERIAL_TX_BUFFER = 4096


def _configure_tty(fd: int, baud: int) -> None:
    """Raw 8N1 at `baud`, no echo, no flow control (what MAVSDK and PX4 set as well)."""
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    speed = BAUD_RATES[baud]
    attrs[4] = attrs[5] = speed  # ispeed, ospeed
    attrs[2] &= ~termios.CRTSCTS
    attrs[2] |= termios.CLOCAL | termios.CREAD
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


@dataclass
class SerialLink(Link):
    """A vehicle's API link on a serial port: a pty pair made here (device None) or a device.

    `path` is what the client opens (`serial://PATH:BAUD`). The slave end of a pty stays open
    here too, so a client that closes and reopens the port (an agent restart) finds it as it
    was, like a UART that is always there.
    """

    device: str | None = field(default=None, kw_only=True)
    baud: int = field(default=921600, kw_only=True)
    path: str = field(init=False, default="")
    _fd: int = field(init=False, default=-1)
    _slave: int = field(init=False, default=-1)
    _tx: bytearray = field(init=False, default_factory=bytearray)
    _credit: float = field(init=False, default=0.0)
    _credit_t: float = field(init=False, default=0.0)

    def _open(self) -> None:
        if self.baud not in BAUD_RATES:
            raise LinkError(
                f"{self.name}: baud rate {self.baud} is not one of "
                f"{', '.join(map(str, BAUD_RATES))}"
            )
        self.decoder = Decoder(stream=True)
        try:
            if self.device is None:
                master, slave = os.openpty()
                self._fd, self._slave = master, slave
                _configure_tty(slave, self.baud)
                self.path = os.ttyname(slave)
            else:
                self._fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
                _configure_tty(self._fd, self.baud)
                self.path = self.device
            os.set_blocking(self._fd, False)
        except OSError as exc:
            self.close()
            where = self.device or "a pseudo-terminal"
            raise LinkError(
                f"cannot open {self.name} serial port {where}: {exc.strerror or exc}"
            ) from exc
        self._credit_t = time.monotonic()

    def fileno(self) -> int:
        return self._fd

    def describe(self) -> str:
        return f"serial {self.path} {self.baud} baud"

    @property
    def dest(self) -> tuple[str, int]:
        return (self.path, self.baud)

    def flush(self) -> None:
        if self._out:
            data = b"".join(self._out)
            self._out.clear()
            self._out_len = 0
            if len(self._tx) + len(data) > SERIAL_TX_BUFFER:
                self.stats.tx_errors += 1  # buffer full: the tick's messages are dropped whole
            else:
                self._tx += data
                self.stats.tx_datagrams += 1
        self._drain()

    def _drain(self) -> None:
        """Write what the baud rate allows since the last write (10 bits a byte)."""
        now = time.monotonic()
        rate = self.baud / 10.0
        self._credit = min(self._credit + (now - self._credit_t) * rate, SERIAL_TX_BUFFER)
        self._credit_t = now
        n = min(len(self._tx), int(self._credit))
        if n <= 0:
            return
        try:
            written = os.write(self._fd, self._tx[:n])
        except BlockingIOError:  # nobody reads the port: the pty's buffer is full
            return
        except OSError as exc:
            self.stats.tx_errors += 1
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                self.stats.tx_other_errors += 1
            return
        del self._tx[:written]
        self._credit -= written

    def receive(self, limit: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        out: list[tuple[bytes, tuple[str, int]]] = []
        for _ in range(limit):
            try:
                data = os.read(self._fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: no client has the port open
                break
            if not data:
                break
            self.stats.rx_datagrams += 1
            if self.partner is None:
                self.partner = self.dest
            out.append((data, self.dest))
        return out

    def close(self) -> None:
        for fd in (self._fd, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._fd = self._slave = -1
