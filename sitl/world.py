"""The simulated swarm: N PX4-like vehicles, their MAVLink links, one fixed-rate loop.

One thread runs everything at `rate_hz` in real time: drain incoming datagrams (epoll over all
sockets, once per tick, so a command waits at most one tick), step every commander, step the
vectorised physics, then send each link's due telemetry as one datagram per link. A slow or absent client
only loses datagrams; it never stalls the loop.
"""

from __future__ import annotations

import math
import select
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pymap3d

from duss.errors import ConfigError
from duss.ports import PX4_PORTS
from sitl.estimator import FIX_AFTER_S
from sitl.geo import LocalFrames
from sitl.link import BAUD_RATES, ONBOARD_RATES, STREAMS, Link, SerialLink
from sitl.mavwire import encoder
from sitl.modes import LandedState, NavState, base_mode, custom_mode, nav_state_from_set_mode
from sitl.params import PARAM_DEFS, ParamStore, encode_value
from sitl.physics import PX4_SIH_ESTIMATOR, Physics, quaternion
from sitl.vehicle import OffboardSetpoint, Result, Severity, Vehicle

DEFAULT_HOME = (47.397742, 8.545594, 488.0)
MAX_CATCH_UP_S = 0.25
COMPID = 1
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_GCS = 6
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 official
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 2048 | 8192 | 16384 | 32768

# SYS_STATUS sensor bits
_GYRO, _ACCEL, _MAG, _BARO, _GPS = 1, 2, 4, 8, 32
_MOTORS, _AHRS, _BATTERY, _PREARM, _EXT = 1 << 15, 1 << 21, 1 << 25, 1 << 28, 1 << 31
_SENSORS_BASE = _GYRO | _ACCEL | _MAG | _BARO | _MOTORS | _AHRS | _BATTERY

_MSG_IDS = {encoder(n).msgid: n for n in ONBOARD_RATES}
_STREAM_ENCODERS = [encoder(name) for name in STREAMS]
_VECTOR: dict[str, np.dtype] = {
    "ATTITUDE": np.dtype(
        [
            ("t", "<u4"),
            ("roll", "<f4"),
            ("pitch", "<f4"),
            ("yaw", "<f4"),
            ("rs", "<f4"),
            ("ps", "<f4"),
            ("ys", "<f4"),
        ]
    ),
    "ATTITUDE_QUATERNION": np.dtype(
        [
            ("t", "<u4"),
            ("q", "<f4", (4,)),
            ("rs", "<f4"),
            ("ps", "<f4"),
            ("ys", "<f4"),
            ("off", "<f4", (4,)),
        ]
    ),
    "LOCAL_POSITION_NED": np.dtype([("t", "<u4"), ("p", "<f4", (3,)), ("v", "<f4", (3,))]),
    "GLOBAL_POSITION_INT": np.dtype(
        [
            ("t", "<u4"),
            ("lat", "<i4"),
            ("lon", "<i4"),
            ("alt", "<i4"),
            ("rel", "<i4"),
            ("v", "<i2", (3,)),
            ("hdg", "<u2"),
        ]
    ),
}

# MAV_CMD numbers
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_HOME = 179
CMD_DO_FLIGHTTERMINATION = 185
CMD_DO_REPOSITION = 192
CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_PROTOCOL_VERSION = 519
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
_SP_BITS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048)  # x y z vx vy vz ax ay az yaw yawrate
_TARGET_ZERO_OK = {CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_REQUEST_PROTOCOL_VERSION}


def layout_positions(count: int, layout: str = "line", spacing: float = 5.0) -> np.ndarray:
    """Spawn points (N, 2) ENU metres about --home: where vehicle i's home is.

    line: east = i * spacing, north = 0.
    grid: c = ceil(sqrt(N)) columns; east = (i % c) * spacing, north = (i // c) * spacing.
    """
    if count < 1:
        raise ConfigError("count must be at least 1")
    if not (math.isfinite(spacing) and spacing >= 0):
        raise ConfigError(f"spacing must be a finite non-negative number, not {spacing}")
    i = np.arange(count)
    if layout == "line":
        return np.stack([i * spacing, np.zeros(count)], axis=1).astype(float)
    if layout == "grid":
        c = math.ceil(math.sqrt(count))
        return np.stack([(i % c) * spacing, (i // c) * spacing], axis=1).astype(float)
    raise ConfigError(f"unknown layout {layout!r} (line or grid)")


@dataclass(frozen=True)
class WorldConfig:
    """Everything a simulated swarm is built from; CLI flags map one to one."""

    count: int = 1
    layout: str = "line"
    spacing: float = 5.0
    home: tuple[float, float, float] = DEFAULT_HOME
    api_remote_base: int = PX4_PORTS.api_remote
    api_local_base: int = PX4_PORTS.api_local
    gcs_local_base: int = PX4_PORTS.gcs_local
    gcs_port: int = PX4_PORTS.gcs_remote
    bind: str = "127.0.0.1"
    rate_hz: float = 100.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # speed m/s, from deg, gust std m/s
    gps_noise: float = 0.0
    ideal: bool = False  # no estimator error: reported position and velocity are the truth
    no_gps: tuple[int, ...] = ()  # vehicle indices that never get a position fix
    boot_s: float = FIX_AFTER_S  # until the estimate is valid (EKF2's first global position)
    params: dict[str, float] = field(default_factory=dict)
    rate_cap_hz: float | None = None  # optional cap on every stream (default: PX4 rates)
    gcs_link: bool = True
    flush_ticks: int = 2  # telemetry of this many ticks goes out in one datagram per link
    seed: int = 0
    # The first vehicle's system id: one swarm can span several simulators (or machines), each
    # serving its own ids. Ports, spawn points and ids are those of the vehicle's place in the
    # whole swarm (vehicle id k: api ports base+k-1), so every part uses the same bases.
    first_id: int = 1
    # Where the API links send until a client latches (PX4's `mavlink start -t`): one host for
    # every vehicle or one per vehicle (agents on their own machines); same for the GCS links.
    api_remote_hosts: tuple[str, ...] = ("127.0.0.1",)
    gcs_remote_host: str = "127.0.0.1"
    # API links on serial ports instead of UDP: True = a pty pair per vehicle, or device paths
    # (one per vehicle) in serial_devices; at serial_baud (TELEM2's 921600 by default).
    serial_api: bool = False
    serial_devices: tuple[str, ...] = ()
    serial_baud: int = 921600

    @property
    def first_index(self) -> int:
        """The swarm-wide 0-based index of this simulator's first vehicle."""
        return self.first_id - 1

    def api_remote_host(self, i: int) -> str:
        h = self.api_remote_hosts
        return h[i] if len(h) > 1 else h[0]

    def validate(self) -> None:
        if not 1 <= self.count <= 250:
            raise ConfigError(f"count must be 1..250 (MAVLink system ids), not {self.count}")
        if not 1 <= self.first_id <= 251 - self.count:
            raise ConfigError(
                f"first id {self.first_id} with {self.count} vehicles leaves the "
                f"MAVLink system ids 1..250"
            )
        if len(self.api_remote_hosts) not in (1, self.count):
            raise ConfigError(
                f"api remote hosts: give one host or one per vehicle "
                f"({self.count}), not {len(self.api_remote_hosts)}"
            )
        if self.serial_devices and (not self.serial_api or len(self.serial_devices) != self.count):
            raise ConfigError(
                f"serial devices: give one per vehicle ({self.count}), not "
                f"{len(self.serial_devices)}"
            )
        if self.serial_baud not in BAUD_RATES:
            raise ConfigError(
                f"serial baud {self.serial_baud} is not one of {', '.join(map(str, BAUD_RATES))}"
            )
        if not 10.0 <= self.rate_hz <= 1000.0:
            raise ConfigError("rate_hz must be within 10..1000")
        if not 1 <= self.flush_ticks <= 10:
            raise ConfigError("flush_ticks must be within 1..10")
        layout_positions(self.count, self.layout, self.spacing)
        lat, lon, alt = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            raise ConfigError(f"bad home {self.home}")
        n = self.count
        ranges = {"api remote (--api-remote-base)": self.api_remote_base}
        if not self.serial_api:
            ranges["api local (--api-local-base)"] = self.api_local_base
        if self.gcs_link:
            ranges["gcs local (--gcs-local-base)"] = self.gcs_local_base
        f = self.first_index
        spans = [(b + f, b + f + n - 1, name) for name, b in ranges.items()]
        if self.gcs_link:
            spans.append((self.gcs_port, self.gcs_port, "gcs port (--gcs-port)"))
        for lo, hi, name in spans:
            if lo < 1 or hi > 65535:
                raise ConfigError(f"{name} range {lo}..{hi} is outside 1..65535")
        for a in range(len(spans)):
            for b in range(a + 1, len(spans)):
                (l1, h1, n1), (l2, h2, n2) = spans[a], spans[b]
                if l1 <= h2 and l2 <= h1:
                    raise ConfigError(
                        f"port ranges overlap for {n} vehicles: {n1} {l1}..{h1} and {n2} "
                        f"{l2}..{h2}; choose other bases, e.g. --api-remote-base 24540 "
                        f"--api-local-base 25540 --gcs-local-base 26540 --gcs-port 27540"
                    )
        for d in self.no_gps:
            if not 0 <= d < n:
                raise ConfigError(f"--no-gps index {d} is not a vehicle (0..{n - 1})")
        ParamStore(self.params)  # validates names


class World:
    """N simulated PX4 vehicles. `start()` runs them on a thread; `stop()` ends it."""

    def __init__(self, config: WorldConfig | None = None, **kwargs: Any) -> None:
        cfg = config if config is not None else WorldConfig(**kwargs)
        cfg.validate()
        self.config = cfg
        n = cfg.count
        self.dt = 1.0 / cfg.rate_hz
        self.rng = np.random.default_rng(cfg.seed)
        self.phys = Physics(n, self.rng, estimator=None if cfg.ideal else PX4_SIH_ESTIMATOR)
        if any(cfg.wind):
            self.phys.set_wind(*cfg.wind)
        self.phys.noise_sigma = cfg.gps_noise
        self._t0_wall = time.monotonic()
        self.sim_time = 0.0
        f = cfg.first_index
        enu = layout_positions(f + n, cfg.layout, cfg.spacing)[f:]
        lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], np.zeros(n), *cfg.home)
        self.origins = np.stack(
            [np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)], axis=1
        )
        self.frames = LocalFrames(self.origins)
        self.vehicles: list[Vehicle] = []
        self.api_links: list[Link] = []
        self.gcs_links: list[Link] = []
        n_links = n * (2 if cfg.gcs_link else 1)
        self._iv = np.full((n_links, len(STREAMS)), np.inf)
        self._nd = np.zeros((n_links, len(STREAMS)))
        self._link_vehicle: list[int] = []
        self._all_links: list[Link] = []
        try:
            for i in range(n):
                params = ParamStore(cfg.params)
                v = Vehicle(
                    i,
                    self.phys,
                    tuple(self.origins[i]),
                    params,
                    self.clock,
                    has_gps=i not in cfg.no_gps,
                    boot_s=cfg.boot_s,
                )
                v.sysid = f + i + 1
                v.params["MAV_SYS_ID"] = v.sysid
                v.statustext_sink = self._statustext
                self.vehicles.append(v)
                row = len(self._all_links)
                api: Link
                if cfg.serial_api:
                    api = SerialLink(
                        f"vehicle {f + i} API",
                        onboard=True,
                        intervals=self._iv[row],
                        next_due=self._nd[row],
                        rate_cap_hz=cfg.rate_cap_hz,
                        baud=cfg.serial_baud,
                        device=cfg.serial_devices[i] if cfg.serial_devices else None,
                    )
                else:
                    api = Link(
                        f"vehicle {f + i} API",
                        onboard=True,
                        intervals=self._iv[row],
                        next_due=self._nd[row],
                        rate_cap_hz=cfg.rate_cap_hz,
                        bind=(cfg.bind, cfg.api_local_base + f + i),
                        default_remote=(cfg.api_remote_host(i), cfg.api_remote_base + f + i),
                    )
                self.api_links.append(api)
                self._all_links.append(api)
                self._link_vehicle.append(i)
                if cfg.gcs_link:
                    row += 1
                    gcs = Link(
                        f"vehicle {f + i} GCS",
                        onboard=False,
                        intervals=self._iv[row],
                        next_due=self._nd[row],
                        rate_cap_hz=cfg.rate_cap_hz,
                        bind=(cfg.bind, cfg.gcs_local_base + f + i),
                        default_remote=(cfg.gcs_remote_host, cfg.gcs_port),
                    )
                    self.gcs_links.append(gcs)
                    self._all_links.append(gcs)
                    self._link_vehicle.append(i)
        except Exception:
            self.close()
            raise
        self._nd[np.isinf(self._iv)] = np.inf
        self._sysids = [v.sysid for v in self.vehicles]
        self._index_of = {v.sysid: i for i, v in enumerate(self.vehicles)}
        self._links_of = [
            [self.api_links[i]] + ([self.gcs_links[i]] if cfg.gcs_link else []) for i in range(n)
        ]
        self._fd_map: dict[int, tuple[int, Link]] = {}
        self._poll = select.epoll()
        for i, links in enumerate(self._links_of):
            for lk in links:
                self._fd_map[lk.fileno()] = (i, lk)
                self._poll.register(lk.fileno(), select.EPOLLIN)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lock = threading.RLock()
        self.overruns = 0
        self.ticks = 0
        self._wall_run = 0.0
        self._sim_run = 0.0
        self._max_behind = max(1, round(MAX_CATCH_UP_S / self.dt))
        self.errors = 0
        self._payload_cache: dict[tuple[str, int], bytes | None] = {}
        self._batches: dict[str, list[bytes | None]] = {}
        self._geo: np.ndarray | None = None
        self._geo_pos: np.ndarray | None = None
        self._geo_last = np.zeros((n, 3))
        self._av_payloads: dict[int, bytes] = {}

    # --------------------------------------------------------------- clock
    def clock(self) -> float:
        """Simulation time (s). It is wall-clock time as long as the loop keeps up."""
        return self.sim_time

    # ----------------------------------------------------------- lifecycle
    def start(self) -> World:
        """Run the loop on a daemon thread (returns at once)."""
        if self._thread is not None:
            return self
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="sitl-world", daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        """True while the loop thread started by start() is alive."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """Stop the loop and close every socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.close()

    def api_link_lines(self) -> list[str]:
        """`vehicle <id> API <link>` per vehicle: where clients connect (serial: the pty path)."""
        return [
            f"vehicle {v.sysid} API {lk.describe()}"
            for v, lk in zip(self.vehicles, self.api_links, strict=True)
        ]

    def close(self) -> None:
        for lk in self.api_links + self.gcs_links:
            lk.close()
        poll = getattr(self, "_poll", None)
        if poll is not None:
            poll.close()

    def __enter__(self) -> World:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run(self, duration: float | None = None) -> None:
        """The fixed-rate loop, in the calling thread, until stop() (or `duration` s)."""
        dt = self.dt
        start = time.monotonic()
        sim_start = self.sim_time
        next_tick = start
        while not self._stop.is_set():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if now < next_tick:
                # Sleep to the tick, then drain every socket at once: waking per datagram costs
                # more than the datagram (100 clients send ~2000/s); commands wait <= one tick.
                time.sleep(next_tick - now)
                continue
            # catch up after a scheduling hiccup (up to MAX_CATCH_UP_S), then slip: the
            # real-time factor drops below 1 only when the CPU is really short
            behind = int((now - next_tick) / dt)
            if behind > self._max_behind:
                self.overruns += behind - self._max_behind
                next_tick += (behind - self._max_behind) * dt
            with self.lock:
                try:
                    self._receive(0.0)
                    self.tick()
                except Exception:  # one bad state must not kill the swarm: count and go on
                    self.errors += 1
                    traceback.print_exc()
            next_tick += dt
            self._wall_run = time.monotonic() - start
            self._sim_run = self.sim_time - sim_start

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second over the current/last run() call."""
        return self._sim_run / self._wall_run if self._wall_run > 0 else 1.0

    # ------------------------------------------------------------------ tick
    def tick(self) -> None:
        """One simulation step of every vehicle and every link (public for tests/bench)."""
        dt = self.dt
        for v in self.vehicles:
            v.update(dt)
        self.phys.step(dt)
        self.sim_time += dt
        self.ticks += 1
        self._payload_cache.clear()
        self._batches.clear()
        self._geo = None
        self._send_telemetry(self.sim_time)

    def _send_telemetry(self, now: float) -> None:
        """Every (link, stream) pair that is due, found with one vectorised comparison."""
        nd, iv = self._nd, self._iv
        mask = nd <= now + 1e-9
        rows, cols = np.nonzero(mask)
        if len(rows):
            ivs = iv[rows, cols]
            nxt = nd[rows, cols] + ivs
            nd[rows, cols] = np.where(nxt > now, nxt, now + ivs)
            links, lv, sysids = self._all_links, self._link_vehicle, self._sysids
            payload = self._payload
            encs = _STREAM_ENCODERS
            for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                i = lv[r]
                data = payload(STREAMS[c], i)
                if data is not None:
                    lk = links[r]
                    seq = lk.seq
                    lk.seq = (seq + 1) & 0xFF
                    lk.queue(encs[c].frame_payload(seq, sysids[i], COMPID, data))
        flush = self.ticks % self.config.flush_ticks == 0
        for r, lk in enumerate(self._all_links):
            if lk.param_queue:
                v = self.vehicles[self._link_vehicle[r]]
                for idx in lk.param_queue[:8]:
                    self._send_param(v, lk, idx)
                del lk.param_queue[:8]
            if flush and lk._out:
                lk.flush()

    # -------------------------------------------------------------- receive
    def _receive(self, timeout: float) -> None:
        try:
            events = self._poll.poll(timeout)
        except InterruptedError:
            return
        for fd, _ in events:
            entry = self._fd_map.get(fd)
            if entry is None:
                continue
            i, lk = entry
            for data, _addr in lk.receive():
                msgs = lk.decoder.feed(data)
                lk.stats.rx_messages += len(msgs)
                for m in msgs:
                    try:
                        with self.lock:
                            self._handle(i, lk, m)
                    except Exception:
                        self.errors += 1
                        traceback.print_exc()
            if lk._out:
                lk.flush()

    # ------------------------------------------------------------- messages
    def _handle(self, i: int, lk: Link, m: Any) -> None:
        v = self.vehicles[i]
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        if src_sys == v.sysid and src_comp == COMPID:
            return  # our own message looped back
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.type == MAV_TYPE_GCS:
                v.gcs_heartbeat()
        elif t == "COMMAND_LONG":
            self._command(
                v,
                lk,
                src_sys,
                src_comp,
                m.command,
                m.target_system,
                m.target_component,
                [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                frame=None,
            )
        elif t == "COMMAND_INT":
            p5 = m.x / 1e7 if m.frame in (0, 3, 5, 6, 10, 11) else float(m.x)
            p6 = m.y / 1e7 if m.frame in (0, 3, 5, 6, 10, 11) else float(m.y)
            if m.x == 0x7FFFFFFF:
                p5 = math.nan
            if m.y == 0x7FFFFFFF:
                p6 = math.nan
            self._command(
                v,
                lk,
                src_sys,
                src_comp,
                m.command,
                m.target_system,
                m.target_component,
                [m.param1, m.param2, m.param3, m.param4, p5, p6, m.z],
                frame=m.frame,
            )
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_local(v, lk, m)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self._setpoint_global(v, lk, m)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_me(v, m.target_system, m.target_component):
                lk.param_queue = list(range(len(PARAM_DEFS)))
        elif t == "PARAM_REQUEST_READ":
            if self._for_me(v, m.target_system, m.target_component):
                idx = m.param_index
                if idx < 0:
                    idx = ParamStore.index(_param_name(m.param_id))
                if 0 <= idx < len(PARAM_DEFS):
                    self._send_param(v, lk, idx)
                else:
                    v.text(Severity.WARNING, f"[pm] unknown param: {_param_name(m.param_id)}")
        elif t == "PARAM_SET":
            if self._for_me(v, m.target_system, m.target_component):
                name = _param_name(m.param_id)
                err = v.params.set_wire(name, m.param_value, m.param_type)
                if err is not None:
                    v.text(Severity.ERROR, f"[pm] {err}")
                idx = ParamStore.index(name)
                if idx >= 0:
                    for other in self._links_of[i]:
                        self._send_param(v, other, idx)
        elif t == "MISSION_REQUEST_LIST":
            if self._for_me(v, m.target_system, m.target_component):
                lk.queue(
                    encoder("MISSION_COUNT").frame(
                        lk.next_seq(),
                        v.sysid,
                        COMPID,
                        0,
                        src_sys,
                        src_comp,
                        getattr(m, "mission_type", 0) or 0,
                    )
                )
        elif t in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"):
            if self._for_me(v, m.target_system, m.target_component):
                v.text(Severity.ERROR, "Mission upload is not supported by the simulator")
                lk.queue(
                    encoder("MISSION_ACK").frame(
                        lk.next_seq(),
                        v.sysid,
                        COMPID,
                        src_sys,
                        src_comp,
                        3,
                        getattr(m, "mission_type", 0) or 0,
                    )
                )
        elif t == "MISSION_CLEAR_ALL":
            if self._for_me(v, m.target_system, m.target_component):
                lk.queue(
                    encoder("MISSION_ACK").frame(
                        lk.next_seq(),
                        v.sysid,
                        COMPID,
                        src_sys,
                        src_comp,
                        0,
                        getattr(m, "mission_type", 0) or 0,
                    )
                )
        elif t == "TIMESYNC" and m.tc1 == 0:  # answer time sync requests as PX4 does
            now_ns = int(time.monotonic() * 1e9)
            lk.queue(encoder("TIMESYNC").frame(lk.next_seq(), v.sysid, COMPID, now_ns, m.ts1))

    @staticmethod
    def _for_me(v: Vehicle, tsys: int, tcomp: int) -> bool:
        return tsys in (0, v.sysid) and tcomp in (0, COMPID)

    def _ack(
        self, v: Vehicle, lk: Link, command: int, result: int, src_sys: int, src_comp: int
    ) -> None:
        lk.queue(
            encoder("COMMAND_ACK").frame(
                lk.next_seq(), v.sysid, COMPID, command, int(result), 0, 0, src_sys, src_comp
            )
        )

    def _command(
        self,
        v: Vehicle,
        lk: Link,
        src_sys: int,
        src_comp: int,
        cmd: int,
        tsys: int,
        tcomp: int,
        p: list[float],
        frame: int | None,
    ) -> None:
        target_ok = tsys == v.sysid and tcomp in (0, COMPID)
        if cmd in _TARGET_ZERO_OK and tsys == 0:
            target_ok = True
        if not target_ok:
            self._ack(v, lk, cmd, Result.FAILED, src_sys, src_comp)
            return
        res = self._dispatch(v, lk, cmd, p, frame, src_sys, src_comp)
        if res is not None:
            self._ack(v, lk, cmd, res, src_sys, src_comp)

    def _dispatch(
        self,
        v: Vehicle,
        lk: Link,
        cmd: int,
        p: list[float],
        frame: int | None,
        src_sys: int,
        src_comp: int,
    ) -> Result | None:
        fin = math.isfinite
        if cmd == CMD_COMPONENT_ARM_DISARM:
            if not fin(p[0]):
                return Result.DENIED
            arm = round(p[0])
            forced = fin(p[1]) and round(p[1]) == 21196
            if arm == 1:
                return v.arm(forced)
            if arm == 0:
                return v.disarm(forced)
            v.text(Severity.ERROR, "Unsupported ARM_DISARM param")
            return Result.DENIED
        if cmd == CMD_NAV_TAKEOFF:
            return v.takeoff(p[6], p[4], p[5])
        if cmd == CMD_NAV_LAND:
            return v.land()
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return v.rtl()
        if cmd == CMD_DO_SET_MODE:
            if not (fin(p[0]) and fin(p[1])):
                return Result.DENIED
            target = nav_state_from_set_mode(int(p[0]), int(p[1]), int(p[2]) if fin(p[2]) else 0)
            # PX4's MAVLink receiver acks at once; the commander's verdict follows.
            self._ack(v, lk, cmd, Result.ACCEPTED, src_sys, src_comp)
            if target is None or target == NavState.AUTO_MISSION:
                v.text(Severity.CRITICAL, "Switching to this mode is currently not available")
                return Result.TEMPORARILY_REJECTED
            if target == NavState.AUTO_TAKEOFF:
                return v.takeoff(math.nan, math.nan, math.nan)
            if target == NavState.AUTO_LAND:
                return v.land()
            if target == NavState.AUTO_RTL:
                return v.rtl()
            return v.set_mode(target)
        if cmd == CMD_DO_REPOSITION:
            if not fin(p[1]) or int(p[1]) != 1 or p[1] != 1.0:
                return Result.UNSUPPORTED
            alt = p[6]
            if frame in (6, 11) and fin(alt):  # relative altitude frames
                alt = alt + (v.home.alt if v.home is not None else v.origin[2])
            return v.do_reposition(p[4], p[5], alt, p[3], p[0])
        if cmd == CMD_DO_CHANGE_SPEED:
            if not fin(p[0]):
                return Result.DENIED
            return v.change_speed(int(p[0]), p[1])
        if cmd == CMD_DO_FLIGHTTERMINATION:
            if not fin(p[0]):
                return Result.DENIED
            return v.terminate() if p[0] > 0.5 else Result.ACCEPTED
        if cmd == CMD_DO_SET_HOME:
            return v.set_home(fin(p[0]) and round(p[0]) == 1, p[4], p[5], p[6])
        if cmd == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if not fin(p[0]) or round(p[0]) == 0:
                return Result.ACCEPTED
            if v.armed:
                return Result.DENIED
            if round(p[0]) in (1, 2):
                self._ack(v, lk, cmd, Result.ACCEPTED, src_sys, src_comp)
                v.reset()
                return None
            return Result.DENIED
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            if not (fin(p[0]) and fin(p[1])):
                return Result.FAILED
            name = _MSG_IDS.get(int(p[0]))
            if name is None or name == "HEARTBEAT":
                return Result.FAILED
            lk.set_interval(name, p[1], self.sim_time)
            return Result.ACCEPTED
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            name = _MSG_IDS.get(int(p[0])) if fin(p[0]) else None
            if name is None:
                return Result.FAILED
            iv = lk.interval(name)
            us = -1 if math.isinf(iv) else round(iv * 1e6)
            lk.queue(
                encoder("MESSAGE_INTERVAL").frame(lk.next_seq(), v.sysid, COMPID, us, int(p[0]))
            )
            return Result.ACCEPTED
        if cmd in (CMD_REQUEST_MESSAGE, CMD_GET_HOME_POSITION, CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == CMD_GET_HOME_POSITION:
                msgid = 242
            elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msgid = 148
            else:
                if not fin(p[0]):
                    return Result.FAILED
                msgid = int(p[0])
            return Result.ACCEPTED if self._send_requested(v, lk, msgid) else Result.FAILED
        return Result.UNSUPPORTED

    def _send_requested(self, v: Vehicle, lk: Link, msgid: int) -> bool:
        if msgid == 148:
            lk.queue(
                encoder("AUTOPILOT_VERSION").frame_payload(
                    lk.next_seq(), v.sysid, COMPID, self._autopilot_version(v)
                )
            )
            return True
        name = _MSG_IDS.get(msgid)
        if name is None:
            return False
        payload = self._payload(name, v.index)
        if payload is None:
            return False
        lk.queue(encoder(name).frame_payload(lk.next_seq(), v.sysid, COMPID, payload))
        return True

    def _setpoint_local(self, v: Vehicle, lk: Link, m: Any) -> None:
        if not self._for_me(v, m.target_system, m.target_component):
            return
        if not v.params["MAV_FWDEXTSP"]:
            return
        frame = m.coordinate_frame
        if frame not in (1, 8):
            self._reject_setpoint(v, f"coordinate frame {frame} unsupported")
            return
        tm = m.type_mask
        pos = (m.x, m.y, m.z)
        vel = (m.vx, m.vy, m.vz)
        acc = (m.afx, m.afy, m.afz)
        if frame == 8:  # BODY_NED: rotate velocity/acceleration by the current yaw
            yaw = float(v.phys.yaw[v.index])
            c, s = math.cos(yaw), math.sin(yaw)
            vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
            acc = (c * acc[0] - s * acc[1], s * acc[0] + c * acc[1], acc[2])
            tm |= 7  # position is ignored in body frame
        self._apply_setpoint(v, tm, pos, vel, acc, m.yaw, m.yaw_rate)

    def _setpoint_global(self, v: Vehicle, lk: Link, m: Any) -> None:
        if not self._for_me(v, m.target_system, m.target_component):
            return
        frame = m.coordinate_frame
        if frame not in (5, 6, 11):
            self._reject_setpoint(v, f"coordinate frame {frame} unsupported")
            return
        tm = m.type_mask
        if tm & 7 != 7:
            alt = m.alt
            if frame in (6, 11):
                alt = alt + (v.home.alt if v.home is not None else v.origin[2])
            if not all(math.isfinite(x) for x in (alt,)):
                self._reject_setpoint(v, "non-finite setpoint")
                return
            n, e, d = pymap3d.geodetic2ned(m.lat_int / 1e7, m.lon_int / 1e7, alt, *v.origin)
            pos = (float(n), float(e), float(d))
        else:
            pos = (0.0, 0.0, 0.0)
        self._apply_setpoint(
            v, tm, pos, (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate
        )

    def _apply_setpoint(
        self,
        v: Vehicle,
        tm: int,
        pos: Sequence[float],
        vel: Sequence[float],
        acc: Sequence[float],
        yaw: float,
        yaw_rate: float,
    ) -> None:
        nan = math.nan
        if tm & 512 and (tm & 448) != 448:
            self._reject_setpoint(v, "force setpoints are not supported")
            return
        if (tm & 0xDFF) == 0xDFF:
            return  # nothing controlled: PX4 publishes no offboard_control_mode
        vals = (*pos, *vel, *acc, yaw, yaw_rate)
        out = [nan] * 11
        finite = math.isfinite
        for k, bit in enumerate(_SP_BITS):
            if not tm & bit:
                x = float(vals[k])
                if not finite(x):
                    self._reject_setpoint(v, "setpoint with NaN/inf values rejected")
                    return
                if k < 9 and abs(x) > 1e6:
                    self._reject_setpoint(v, "setpoint out of range rejected")
                    return
                out[k] = x
        v.offboard_setpoint(
            OffboardSetpoint(
                (out[0], out[1], out[2]),
                (out[3], out[4], out[5]),
                (out[6], out[7], out[8]),
                out[9],
                out[10],
            )
        )

    def _reject_setpoint(self, v: Vehicle, why: str) -> None:
        now = self.sim_time
        if now - v.last_reject_text >= 5.0:
            v.last_reject_text = now
            v.text(Severity.WARNING, f"Offboard: {why}")

    # ------------------------------------------------------------ telemetry
    def _statustext(self, sysid: int, severity: int, text: str) -> None:
        if not hasattr(self, "_links_of"):  # a vehicle talking while the world is being built
            return
        raw = text.encode("utf-8")[:50]
        payload = encoder("STATUSTEXT").payload.pack(severity, raw, 0, 0)
        for lk in self._links_of[self._index_of[sysid]]:
            lk.queue(encoder("STATUSTEXT").frame_payload(lk.next_seq(), sysid, COMPID, payload))

    def _send_param(self, v: Vehicle, lk: Link, idx: int) -> None:
        d = PARAM_DEFS[idx]
        value = v.params.values[idx]
        lk.queue(
            encoder("PARAM_VALUE").frame(
                lk.next_seq(),
                v.sysid,
                COMPID,
                encode_value(value, d.type),
                len(PARAM_DEFS),
                idx,
                d.name.encode(),
                int(d.type),
            )
        )

    def _geodetic(self) -> np.ndarray:
        """(N, 3) lat, lon, alt of the reported positions; recomputed only when they moved."""
        if self._geo is None:
            p = self.phys.reported_pos()
            if self._geo_pos is not None and np.array_equal(p, self._geo_pos):
                self._geo = self._geo_last
            else:
                self._geo = self._geo_last = self.frames.ned_to_geodetic(p)
                self._geo_pos = p.copy()
        return self._geo

    def _payload(self, name: str, i: int) -> bytes | None:
        """This tick's payload of a message for vehicle i (shared by its links); None = none."""
        if name in _VECTOR:
            batch = self._batches.get(name)
            if batch is None:
                batch = self._batches[name] = self._build_batch(name)
            return batch[i]
        key = (name, i)
        cache = self._payload_cache
        if key in cache:
            return cache[key]
        payload = cache[key] = self._build(name, i)
        return payload

    def _build_batch(self, name: str) -> list[bytes | None]:
        """The hot high-rate messages, packed for all vehicles at once with numpy."""
        ph = self.phys
        n = ph.n
        arr = np.zeros(n, dtype=_VECTOR[name])
        arr["t"] = int(self.sim_time * 1000) & 0xFFFFFFFF
        if name == "ATTITUDE":
            arr["roll"], arr["pitch"], arr["yaw"] = ph.roll, ph.pitch, ph.yaw
            arr["rs"], arr["ps"], arr["ys"] = ph.rollspeed, ph.pitchspeed, ph.yawspeed
        elif name == "ATTITUDE_QUATERNION":
            q = quaternion(ph.roll, ph.pitch, ph.yaw)
            arr["q"] = q
            arr["rs"], arr["ps"], arr["ys"] = ph.rollspeed, ph.pitchspeed, ph.yawspeed
        elif name == "LOCAL_POSITION_NED":
            arr["p"] = ph.reported_pos()
            arr["v"] = ph.est_vel
        elif name == "GLOBAL_POSITION_INT":
            g = self._geodetic()
            home_alt = np.array(
                [v.home.alt if v.home is not None else v.origin[2] for v in self.vehicles]
            )
            arr["lat"] = np.round(g[:, 0] * 1e7)
            arr["lon"] = np.round(g[:, 1] * 1e7)
            arr["alt"] = np.round(g[:, 2] * 1000)
            arr["rel"] = np.round((g[:, 2] - home_alt) * 1000)
            arr["v"] = np.clip(np.round(ph.est_vel * 100), -32768, 32767)
            arr["hdg"] = np.round(np.degrees(ph.yaw) * 100) % 36000
        buf = arr.tobytes()
        size = arr.itemsize
        out: list[bytes | None] = [buf[k * size : (k + 1) * size] for k in range(n)]
        if name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            for k, v in enumerate(self.vehicles):
                if not v.gps_ok:
                    out[k] = None
        return out

    def _build(self, name: str, i: int) -> bytes | None:
        v = self.vehicles[i]
        ph = self.phys
        enc = encoder(name).payload
        if name == "HEARTBEAT":
            st = v.nav_state
            return enc.pack(
                custom_mode(st),
                MAV_TYPE_QUADROTOR,
                MAV_AUTOPILOT_PX4,
                base_mode(st, v.armed),
                v.system_status,
                3,
            )
        if name == "SYS_STATUS":
            present = _SENSORS_BASE | _GPS | _PREARM | _EXT
            health = _SENSORS_BASE | _EXT
            if v.gps_ok:
                health |= _GPS
            if v.can_arm() is None:
                health |= _PREARM
            volt, cur, rem = self._battery_electrics(v)
            return enc.pack(
                present,
                present,
                health,
                250,
                round(volt * 1000),
                round(cur * 100),
                0,
                0,
                0,
                0,
                0,
                0,
                round(rem * 100),
                0,
                0,
                0,
            )
        if name == "EXTENDED_SYS_STATE":
            return enc.pack(0, int(v.landed_state))
        if name == "GPS_RAW_INT":
            if v.gps_ok:
                g = self._geodetic()[i]
                vel = ph.est_vel[i]
                gs = math.hypot(vel[0], vel[1])
                cog = (
                    round(math.degrees(math.atan2(vel[1], vel[0])) * 100) % 36000
                    if gs > 0.1
                    else 65535
                )
                return enc.pack(
                    round(self.sim_time * 1e6),
                    round(g[0] * 1e7),
                    round(g[1] * 1e7),
                    round(g[2] * 1000),
                    70,
                    110,
                    min(round(gs * 100), 65534),
                    cog,
                    3,
                    12,
                    round(g[2] * 1000) + 47000,
                    700,
                    1100,
                    200,
                    0,
                    0,
                )
            return enc.pack(
                round(self.sim_time * 1e6),
                0,
                0,
                0,
                65535,
                65535,
                65535,
                65535,
                1,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "HOME_POSITION":
            h = v.home
            if h is None:
                return None
            return enc.pack(
                round(h.lat * 1e7),
                round(h.lon * 1e7),
                round(h.alt * 1000),
                h.ned[0],
                h.ned[1],
                h.ned[2],
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                round(self.sim_time * 1e6),
            )
        if name == "BATTERY_STATUS":
            volt, cur, rem = self._battery_electrics(v)
            cells = max(1, int(v.params["BAT1_N_CELLS"]))
            cell_mv = round(volt * 1000 / cells)
            voltages = [cell_mv] * min(cells, 10) + [65535] * (10 - min(cells, 10))
            charge = 1 + v.battery_warned
            return enc.pack(
                round(v.consumed_mah),
                -1,
                32767,
                *voltages,
                round(cur * 100),
                0,
                1,
                1,
                round(rem * 100),
                0,
                charge,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if name == "VFR_HUD":
            vel = ph.est_vel[i]
            g = self._geodetic()[i] if v.gps_ok else (0.0, 0.0, v.origin[2] - ph.est_pos[i, 2])
            hdg = round(math.degrees(ph.yaw[i])) % 360
            thr = (
                0
                if not ph.thrust_on[i]
                else min(100, round(float(np.linalg.norm(ph.thr_sp[i])) * 100))
            )
            gs = math.hypot(vel[0], vel[1])
            return enc.pack(gs, gs, g[2], -vel[2], hdg, thr)
        if name == "SYSTEM_TIME":
            return enc.pack(round(time.time() * 1e6), int(self.sim_time * 1000) & 0xFFFFFFFF)
        if name == "ALTITUDE":
            amsl = v.origin[2] - ph.est_pos[i, 2]
            local = -ph.est_pos[i, 2]
            rel = amsl - (v.home.alt if v.home is not None else v.origin[2])
            return enc.pack(round(self.sim_time * 1e6), amsl, amsl, local, rel, math.nan, -1.0)
        if name == "HIL_STATE_QUATERNION":  # the simulator's ground truth, as PX4 SIH sends it
            g = self.frames.ned_to_geodetic(ph.pos[i : i + 1])[0]
            q = quaternion(ph.roll[i : i + 1], ph.pitch[i : i + 1], ph.yaw[i : i + 1])[0]
            vel = np.clip(np.round(ph.vel[i] * 100), -32768, 32767).astype(int)
            acc = ph.acc[i] - np.array([0.0, 0.0, 9.80665])
            mg = np.clip(np.round(acc / 9.80665 * 1000), -32768, 32767).astype(int)
            speed = min(65535, round(float(np.linalg.norm(ph.vel[i])) * 100))
            return enc.pack(
                round(self.sim_time * 1e6),
                *q.tolist(),
                float(ph.rollspeed[i]),
                float(ph.pitchspeed[i]),
                float(ph.yawspeed[i]),
                round(g[0] * 1e7),
                round(g[1] * 1e7),
                round(g[2] * 1000),
                *vel.tolist(),
                speed,
                speed,
                *mg.tolist(),
            )
        return None

    def _battery_electrics(self, v: Vehicle) -> tuple[float, float, float]:
        cells = max(1, int(v.params["BAT1_N_CELLS"]))
        volt = cells * (3.6 + 0.6 * v.battery)
        cur = 10.0 if v.armed else 0.5
        return volt, cur, v.battery

    def _autopilot_version(self, v: Vehicle) -> bytes:
        got = self._av_payloads.get(v.sysid)
        if got is None:
            uid = 0x5349544C00000000 + v.sysid - 1
            git = list(b"d055sitl")
            uid2 = [0] * 18
            uid2[0] = v.sysid - 1
            got = encoder("AUTOPILOT_VERSION").payload.pack(
                CAPABILITIES,
                uid,
                FLIGHT_SW_VERSION,
                FLIGHT_SW_VERSION,
                0,
                0,
                0,
                0,
                *git,
                *([0] * 8),
                *([0] * 8),
                *uid2,
            )
            self._av_payloads[v.sysid] = got
        return got

    # --------------------------------------------------------------- status
    def status_lines(self) -> list[str]:
        """One compact line per vehicle for the CLI."""
        lines = []
        for v in self.vehicles:
            i = v.index
            p = self.phys.pos[i]
            lk = self.api_links[i]
            peer = f"{lk.partner[0]}:{lk.partner[1]}" if lk.partner else "-"  # serial: path:baud
            lines.append(
                f"v{v.sysid:<3} {v.nav_state.name:<12} {'ARMED' if v.armed else 'disarm':<6} "
                f"{LandedState(v.landed_state).name:<9} N{p[0]:8.1f} E{p[1]:8.1f} "
                f"alt{-p[2]:6.1f} bat{v.battery * 100:4.0f}% api<-{peer}"
            )
        return lines


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
