"""The simulated swarm: N PX4-like vehicles, their MAVLink links, one fixed-rate loop.

One thread runs everything at `rate_hz` in real time: drain incoming datagrams (epoll over all
sockets, once per tick, so a command waits at most one tick), step every commander, step the
vectorised physics, then send each link's due telemetry as one datagram per link. A slow or
absent client only loses datagrams; it never stalls the loop. What a message does is
sitl/mavlink_receiver.py's business, what the telemetry says sitl/mavlink_streams.py's.
"""

from __future__ import annotations

import math
import select
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pymap3d

from duss.errors import ConfigError
from duss.ports import PX4_PORTS
from sitl.estimator import FIX_AFTER_S
from sitl.geo import LocalFrames
from sitl.link import BAUD_RATES, STREAMS, Link, SerialLink
from sitl.mavlink_receiver import MavlinkReceiver
from sitl.mavlink_streams import (
    MavlinkStreams,
    send_param,
    send_payload,
    statustext_payload,
)
from sitl.modes import LandedState
from sitl.params import ParamStore
from sitl.physics import PX4_SIH_ESTIMATOR, Physics
from sitl.vehicle import Vehicle

DEFAULT_HOME = (47.397742, 8.545594, 488.0)
MAX_CATCH_UP_S = 0.25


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
                        **self._schedule(row),
                        baud=cfg.serial_baud,
                        device=cfg.serial_devices[i] if cfg.serial_devices else None,
                    )
                else:
                    api = Link(
                        f"vehicle {f + i} API",
                        onboard=True,
                        **self._schedule(row),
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
                        **self._schedule(row),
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
        self._link_vehicle_arr = np.array(self._link_vehicle, np.int64)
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
        self.streams = MavlinkStreams(self.phys, self.vehicles, self.frames, self.clock)
        self.receiver = MavlinkReceiver(self.vehicles, self._links_of, self.streams, self.clock)

    def _schedule(self, row: int) -> dict[str, Any]:
        """A link's stream schedule: its rows of the world's interval and due tables."""
        return {
            "intervals": self._iv[row],
            "next_due": self._nd[row],
            "rate_cap_hz": self.config.rate_cap_hz,
        }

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
        self.streams.new_tick()
        self._send_telemetry(self.sim_time)

    def _send_telemetry(self, now: float) -> None:
        """Every (link, stream) pair that is due, found with one vectorised comparison.

        After a send, a stream is next due at the next multiple of its interval in sim time
        (a new interval's first message goes at once). On that common grid the slower
        streams fall on the ticks of the faster ones, so they share a datagram: 20 a second
        per link at the agent's rates instead of ~28, and each datagram to a MAVSDK client
        costs the simulator a sendto and a wake-up of the client's thread (a fifth of the
        simulator's CPU at 100 vehicles). PX4's phases are arbitrary (when a stream was
        configured), so this is one of them."""
        nd, iv = self._nd, self._iv
        mask = nd <= now + 1e-9
        rows, cols = np.nonzero(mask)
        if len(rows):
            ivs = iv[rows, cols]
            nd[rows, cols] = (np.floor(now / ivs + 1e-6) + 1.0) * ivs
            links = self._all_links
            seq0 = np.fromiter((lk.seq for lk in links), np.int64, len(links))
            fr_rows, frames, seq1 = self.streams.due_frames(
                rows, cols, self._link_vehicle_arr[rows], seq0
            )
            if frames:  # each link's frames are consecutive: one queue call per link
                cut = np.flatnonzero(fr_rows[1:] != fr_rows[:-1]) + 1
                starts = [0, *cut.tolist()]
                ends = [*cut.tolist(), len(frames)]
                for r, a, b in zip(fr_rows[starts].tolist(), starts, ends, strict=True):
                    links[r].queue_many(frames[a:b])
            for lk, seq in zip(links, seq1.tolist(), strict=True):
                lk.seq = seq
        flush = self.ticks % self.config.flush_ticks == 0
        for r, lk in enumerate(self._all_links):
            if lk.param_queue:
                v = self.vehicles[self._link_vehicle[r]]
                for idx in lk.param_queue[:8]:
                    send_param(v, lk, idx)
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
                            self.receiver.handle(i, lk, m)
                    except Exception:
                        self.errors += 1
                        traceback.print_exc()
            if lk._out:
                lk.flush()

    # ------------------------------------------------------------ telemetry
    def _statustext(self, sysid: int, severity: int, text: str) -> None:
        """A vehicle's STATUSTEXT, on every link of that vehicle."""
        if not hasattr(self, "_links_of"):  # a vehicle talking while the world is being built
            return
        payload = statustext_payload(severity, text)
        for lk in self._links_of[self._index_of[sysid]]:
            send_payload(lk, sysid, "STATUSTEXT", payload)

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
