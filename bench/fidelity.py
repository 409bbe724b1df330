"""Fidelity of `duss sitl` against real PX4 SITL: one scripted MAVSDK flight on both, side by side.

    .venv/bin/python bench/fidelity.py                                  # sitl/ only
    .venv/bin/python bench/fidelity.py --px4 ../shared/px4-v1.16.0-sitl/bin/px4 --px4-runs 3

The same MAVSDK 4.1 script flies one vehicle on the built-in simulator and on real PX4 v1.16 SIH:
boot, arm + takeoff to 5 m, a 60 s hover (estimate noise against ground truth), offboard velocity
steps of 2 and 5 m/s north and up, a stop from 5 m/s, a 90 deg yaw step, goto_location, RTL,
then a second takeoff whose offboard setpoints stop (the client goes away) so that the
COM_OBL_RC_ACT fallback lands and disarms the vehicle. A second part flies 3 vehicles with
`duss agent` (CVPF) in a line formation and measures the steady formation error e_F and its
spectrum. Every row is printed with the ratio sitl/PX4 and PX4's run-to-run spread (min..max over
--px4-runs). The vehicle is flown through MAVSDK on the API link; what it does is read on the
GCS link with pymavlink at 50 Hz: LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT (the
estimate) and HIL_STATE_QUATERNION (the simulator's ground truth, which PX4 streams on request).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from duss.launch import ProcessGroup  # noqa: E402
from duss.stack import Ports, sitl_argv  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)
TAKEOFF_ALT = 5.0
GCS_SYSID = 250  # the monitor's MAVLink system id (not 255: MAVSDK is the GCS on the API link)
EARTH_R = 6378137.0

# ---------------------------------------------------------------------------- the autopilots


@dataclass
class Autopilot:
    """A running simulator (ours or PX4) with vehicle i on the api/gcs ports of `ports`."""

    kind: str  # "sitl" | "px4"
    ports: Ports
    count: int
    t_launch: float
    stop: Callable[[], object]

    def api_url(self, i: int = 0) -> str:
        return f"udpin://127.0.0.1:{self.ports.api_remote + i}"


def _sitl_argv(ports: Ports, count: int, extra: list[str]) -> list[str]:
    """`duss sitl` on `ports` with the bench's homes; `extra` picks the backend and its options."""
    return sitl_argv(ports, count, home=HOME, spacing=5, options=["--status-interval", "0", *extra])


def _start(group: ProcessGroup, name: str, argv: list[str], ports: Ports, count: int) -> Autopilot:
    t0 = time.monotonic()
    child = group.start(name, argv)
    return Autopilot(name, ports, count, t0, lambda: group.stop(child))


def start_sitl(group: ProcessGroup, ports: Ports, count: int, extra: list[str]) -> Autopilot:
    return _start(group, "sitl", _sitl_argv(ports, count, extra), ports, count)


def start_px4(
    group: ProcessGroup, px4_bin: Path, ports: Ports, count: int, work: Path
) -> Autopilot:
    """Real PX4 SIH instances through `duss sitl --px4`, on the same port layout and homes."""
    extra = ["--px4", str(px4_bin), "--work-dir", str(work / "px4")]
    return _start(group, "px4", _sitl_argv(ports, count, extra), ports, count)


# ------------------------------------------------------------------------- the GCS monitor


class Monitor:
    """pymavlink on the GCS link: every message of interest, stamped with time.monotonic()."""

    # HIL_STATE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, EXTENDED_SYS_STATE
    RATES: ClassVar[dict[int, float]] = {115: 50.0, 32: 50.0, 33: 50.0, 30: 50.0, 245: 10.0}

    def __init__(self, port: int, sysids: list[int]) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=190,
            dialect="common",
        )
        self.sysids = sysids
        self.data: dict[tuple[int, str], list[tuple[float, ...]]] = {}
        self.texts: list[tuple[float, int, str]] = []
        self.modes: list[tuple[float, int, int, bool]] = []  # t, sysid, custom_mode, armed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.lock = threading.Lock()

    def __enter__(self) -> Monitor:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=3)
        self.conn.close()

    def _run(self) -> None:
        last_hb = 0.0
        requested: dict[int, float] = {}
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0:
                last_hb = now
                with contextlib.suppress(OSError):
                    self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError):
                continue
            if m is None:
                continue
            t = time.monotonic()
            sid = m.get_srcSystem()
            if sid not in self.sysids:
                continue
            typ = m.get_type()
            if typ == "HEARTBEAT":
                if t - requested.get(sid, -1e9) > 2.0 and not self._has_truth(sid):
                    requested[sid] = t
                    for msgid, hz in self.RATES.items():
                        self.conn.mav.command_long_send(
                            sid, 1, 511, 0, msgid, 1e6 / hz, 0, 0, 0, 0, 0
                        )
                self.add_mode(t, sid, m.custom_mode, bool(m.base_mode & 128))
            elif typ == "STATUSTEXT":
                self.add_text(t, sid, m.text)
            elif typ == "LOCAL_POSITION_NED":
                self.add(sid, typ, (t, m.x, m.y, m.z, m.vx, m.vy, m.vz))
            elif typ == "GLOBAL_POSITION_INT":
                self.add(
                    sid,
                    typ,
                    (
                        t,
                        m.lat * 1e-7,
                        m.lon * 1e-7,
                        m.alt * 1e-3,
                        m.vx * 0.01,
                        m.vy * 0.01,
                        m.vz * 0.01,
                        m.relative_alt * 1e-3,
                    ),
                )
            elif typ == "HIL_STATE_QUATERNION":
                self.add(
                    sid,
                    typ,
                    (
                        t,
                        m.lat * 1e-7,
                        m.lon * 1e-7,
                        m.alt * 1e-3,
                        m.vx * 0.01,
                        m.vy * 0.01,
                        m.vz * 0.01,
                    ),
                )
            elif typ == "ATTITUDE":
                self.add(sid, typ, (t, m.roll, m.pitch, m.yaw))
            elif typ == "EXTENDED_SYS_STATE":
                self.add(sid, typ, (t, float(m.landed_state)))

    @classmethod
    def replay(cls, raw: dict[str, Any], sysid: int) -> Monitor:
        """A monitor holding the recording of an earlier run (raw.json), for --reanalyse."""
        mon = cls.__new__(cls)
        mon.sysids = [sysid]
        mon.lock = threading.Lock()
        mon.data = {(sysid, typ): [tuple(r) for r in rows] for typ, rows in raw["series"].items()}
        mon.texts = [tuple(x) for x in raw["texts"]]  # type: ignore[misc]
        mon.modes = [tuple(x) for x in raw["modes"]]  # type: ignore[misc]
        return mon

    def _has_truth(self, sid: int) -> bool:
        rows = self.data.get((sid, "HIL_STATE_QUATERNION"))
        return bool(rows) and rows is not None and time.monotonic() - rows[-1][0] < 1.0

    def add(self, sid: int, typ: str, row: tuple[float, ...]) -> None:
        """One message's row (time first), as the receive thread records it."""
        with self.lock:
            self.data.setdefault((sid, typ), []).append(row)

    def add_mode(self, t: float, sid: int, custom_mode: int, armed: bool) -> None:
        """One HEARTBEAT: the mode and whether armed."""
        with self.lock:
            self.modes.append((t, sid, custom_mode, armed))

    def add_text(self, t: float, sid: int, text: str) -> None:
        with self.lock:
            self.texts.append((t, sid, text))

    def series(self, sid: int, typ: str, t0: float = -math.inf, t1: float = math.inf) -> np.ndarray:
        with self.lock:
            rows = list(self.data.get((sid, typ), ()))
        a = np.array(rows, dtype=float) if rows else np.zeros((0, 8))
        if len(a):
            a = a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]
        return a

    def latest(self, sid: int, typ: str) -> tuple[float, ...] | None:
        with self.lock:
            rows = self.data.get((sid, typ))
            return rows[-1] if rows else None

    def first_text(self, sid: int, fragment: str, after: float) -> float | None:
        with self.lock:
            for t, s, text in self.texts:
                if s == sid and t >= after and fragment in text:
                    return t
        return None

    def first_mode(self, sid: int, after: float, pred: Callable[[int, bool], bool]) -> float | None:
        with self.lock:
            for t, s, mode, armed in self.modes:
                if s == sid and t >= after and pred(mode, armed):
                    return t
        return None

    def first_landed(self, sid: int, after: float) -> float | None:
        a = self.series(sid, "EXTENDED_SYS_STATE", after)
        if not len(a):
            return None
        hit = np.nonzero(a[:, 1] == 1)[0]
        return float(a[hit[0], 0]) if len(hit) else None


async def wait_until(pred: Callable[[], Any], timeout: float, what: str, step: float = 0.02) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        await asyncio.sleep(step)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


# --------------------------------------------------------------------- the scripted flight

POSCTL = 3 << 16
OFFBOARD = 6 << 16
TAKEOFF = 2 << 24 | 4 << 16
HOLD = 3 << 24 | 4 << 16


_T0 = time.monotonic()


def progress(msg: str) -> None:
    """One line on stderr per phase: a run takes minutes and the user should see where it is."""
    print(f"  [{time.monotonic() - _T0:7.1f} s] {msg}", file=sys.stderr, flush=True)


class _Events(dict[str, float]):
    """Event times that announce themselves (progress) as the flight reaches them."""

    def __setitem__(self, key: str, value: float) -> None:
        super().__setitem__(key, value)
        progress(key)


@dataclass
class Flight:
    """Event times (time.monotonic()) of one scripted single-vehicle flight."""

    ev: dict[str, float] = field(default_factory=_Events)
    steps: list[tuple[str, str, float, float, float, float]] = field(default_factory=list)
    # (name, axis, value, t_cmd, t_zero, t_end)
    yaw_steps: list[tuple[float, float, float, float]] = field(default_factory=list)
    # (from_deg, to_deg, t_cmd, t_end)
    goto_target: tuple[float, float, float] = (0.0, 0.0, 0.0)


@contextlib.asynccontextmanager
async def mavsdk_client(url: str) -> AsyncIterator[Any]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=30.0)
        if system is None:
            raise RuntimeError(f"no autopilot on {url}")
        yield system


def _ned_of(mon: Monitor, sid: int) -> tuple[float, float, float, float, float, float] | None:
    row = mon.latest(sid, "LOCAL_POSITION_NED")
    return None if row is None else tuple(row[1:7])  # type: ignore[return-value]


async def _healthy(system: Any) -> None:
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async for h in TelemetryAsync(system).subscribe_health():
        if (
            h.is_global_position_ok
            and h.is_home_position_ok
            and h.is_local_position_ok
            and h.is_armable
        ):
            return


async def _takeoff(system: Any, mon: Monitor, sid: int, fl: Flight, tag: str) -> None:
    from mavsdk.asyncio.plugins.action import ActionAsync

    action = ActionAsync(system)
    await action.set_takeoff_altitude(TAKEOFF_ALT)
    for _ in range(20):  # PX4 may refuse the very first arm while its checks settle
        try:
            fl.ev[f"{tag}arm"] = time.monotonic()
            await action.arm()
            break
        except Exception:
            await asyncio.sleep(0.5)
    await action.takeoff()
    # takeoff is done when PX4 switches from Takeoff to Hold (within NAV_MC_ALT_RAD of the
    # target); heartbeats come at 1 Hz, so the Hold of before the takeoff may still be reported
    t_tko = await wait_until(
        lambda: mon.first_mode(sid, fl.ev[f"{tag}arm"], lambda m, a: m == TAKEOFF),
        10,
        "Takeoff mode",
    )
    fl.ev[f"{tag}takeoff_hold"] = await wait_until(
        lambda: mon.first_mode(sid, t_tko, lambda m, a: m == HOLD), 40, "Hold after takeoff"
    )


async def _hold_for(system: Any, seconds: float) -> None:
    await asyncio.sleep(seconds)


#: The velocity steps of the scripted flight: (name, axis, NED vector, seconds on, seconds after)
VELOCITY_STEPS: list[tuple[str, str, tuple[float, float, float], float, float]] = [
    ("N2", "n", (2.0, 0.0, 0.0), 5.0, 4.0),
    ("N5", "n", (5.0, 0.0, 0.0), 6.0, 6.0),
    ("U2", "u", (0.0, 0.0, -2.0), 3.0, 4.0),
    ("U5", "u", (0.0, 0.0, -5.0), 3.0, 4.0),
]


async def single_flight(
    ap: Autopilot, mon: Monitor, hover_s: float, fl: Flight, wait_s: float = 0.0
) -> None:
    """The scripted flight of vehicle 0, `wait_s` after the vehicle is ready: PX4 SIH draws
    its sensor noise from rand() never seeded, the same sequence at every boot, so only
    flying at another time after boot shows another draw of its estimator's error."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw

    sid = mon.sysids[0]
    async with mavsdk_client(ap.api_url()) as system:
        await asyncio.wait_for(_healthy(system), 60)
        fl.ev["ready"] = time.monotonic()
        await asyncio.sleep(wait_s)
        await _takeoff(system, mon, sid, fl, "")
        fl.ev["hover_start"] = time.monotonic()
        await asyncio.sleep(hover_s)
        fl.ev["hover_end"] = time.monotonic()
        off = OffboardAsync(system)
        action = ActionAsync(system)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await asyncio.sleep(3.0)
        # 90 deg yaw steps (there and back)
        for a, b in ((0.0, 90.0), (90.0, 0.0)):
            t = time.monotonic()
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, b))
            await asyncio.sleep(5.0)
            fl.yaw_steps.append((a, b, t, time.monotonic()))
            progress(f"yaw step {a:.0f} -> {b:.0f} done")
        for name, axis, vec, on_s, after_s in VELOCITY_STEPS:
            t_cmd = time.monotonic()
            await off.set_velocity_ned(VelocityNedYaw(*vec, 0.0))
            await asyncio.sleep(on_s)
            t_zero = time.monotonic()
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(after_s)
            fl.steps.append((name, axis, abs(sum(vec)), t_cmd, t_zero, time.monotonic()))
            progress(f"velocity step {name} done")
        await off.stop()
        await asyncio.sleep(2.0)
        # goto 20 m east of where it is, same altitude
        import pymap3d

        here = mon.latest(sid, "GLOBAL_POSITION_INT")
        assert here is not None  # 20 m east, 20 m above home (here[7]: height above home)
        lat, lon, alt = pymap3d.ned2geodetic(0.0, 20.0, 0.0, here[1], here[2], here[3])
        alt = here[3] - here[7] + 20.0
        fl.ev["goto"] = time.monotonic()
        await action.goto_location(lat, lon, alt, 90.0)

        def arrived() -> bool:
            p = mon.latest(sid, "GLOBAL_POSITION_INT")
            if p is None:
                return False
            n, e, d = pymap3d.geodetic2ned(p[1], p[2], p[3], lat, lon, alt)
            return math.hypot(n, e) < 1.0 and abs(d) < 0.5

        fl.ev["goto_arrived"] = await wait_until(lambda: arrived() and time.monotonic(), 60, "goto")
        await asyncio.sleep(3.0)
        fl.ev["rtl"] = time.monotonic()
        await action.return_to_launch()
        fl.ev["rtl_landed"] = await wait_until(
            lambda: mon.first_landed(sid, fl.ev["rtl"] + 1), 180, "RTL landing"
        )
        fl.ev["rtl_disarmed"] = await wait_until(
            lambda: mon.first_mode(sid, fl.ev["rtl"] + 1, lambda m, a: not a), 30, "RTL disarm"
        )
        await asyncio.sleep(2.0)
        # second flight: offboard, then the client goes away
        await _takeoff(system, mon, sid, fl, "2_")
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await wait_until(
            lambda: mon.first_mode(sid, time.monotonic() - 0.5, lambda m, a: m == OFFBOARD),
            10,
            "OFFBOARD",
        )
        await asyncio.sleep(2.0)
    fl.ev["setpoints_stop"] = time.monotonic()  # the client (and its 20 Hz setpoints) is gone
    t = fl.ev["setpoints_stop"]
    fl.ev["failsafe"] = await wait_until(
        lambda: mon.first_text(sid, "ailsafe", t), 10, "failsafe text"
    )
    fl.ev["fallback_mode"] = await wait_until(
        lambda: mon.first_mode(sid, t, lambda m, a: m != OFFBOARD), 10, "leaving OFFBOARD"
    )
    fl.ev["loss_landed"] = await wait_until(lambda: mon.first_landed(sid, t), 60, "landing")
    fl.ev["loss_disarmed"] = await wait_until(
        lambda: mon.first_mode(sid, t, lambda m, a: not a), 30, "disarm"
    )


# ------------------------------------------------------------------------------- analysis


def _cross(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches `level` (linear interpolation), nan if never."""
    idx = np.nonzero(y >= level)[0]
    if not len(idx):
        return math.nan
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def _ne_m(lat: np.ndarray, lon: np.ndarray, ref: tuple[float, float]) -> np.ndarray:
    n = np.radians(lat - ref[0]) * EARTH_R
    e = np.radians(lon - ref[1]) * EARTH_R * math.cos(math.radians(ref[0]))
    return np.stack([n, e], axis=1)


def single_metrics(ap: Autopilot, mon: Monitor, fl: Flight) -> dict[str, float]:
    sid = mon.sysids[0]
    ev = fl.ev
    lp = mon.series(sid, "LOCAL_POSITION_NED", ev["arm"] - 1.0, ev["arm"] + 40.0)
    ground = float(np.interp(ev["arm"], lp[:, 0], -lp[:, 3]))  # altitude estimate at arming
    m: dict[str, float] = {
        "boot_to_ready_s": ev["ready"] - ap.t_launch,
        "arm_to_takeoff_alt_s": _cross(lp[:, 0], -lp[:, 3] - ground, 0.95 * TAKEOFF_ALT)
        - ev["arm"],
    }
    for name, axis, _value, t_cmd, t_zero, t_end in fl.steps:
        a = mon.series(sid, "LOCAL_POSITION_NED", t_cmd - 0.5, t_end)
        t = a[:, 0] - t_cmd
        v = a[:, 4] if axis == "n" else -a[:, 6]
        p = a[:, 1] if axis == "n" else -a[:, 3]
        on = (t >= 0) & (t <= t_zero - t_cmd)
        plateau = float(np.mean(v[on & (t >= t_zero - t_cmd - 1.0)]))
        t10 = _cross(t[on], v[on], 0.1 * plateau)
        t90 = _cross(t[on], v[on], 0.9 * plateau)
        m[f"{name}_rise_s"] = t90 - t10
        m[f"{name}_overshoot_pct"] = max(0.0, (float(np.max(v[on])) - plateau) / plateau * 100)
        p0 = float(np.interp(0.0, t, p))
        m[f"{name}_displacement_m"] = float(p[-1]) - p0
        if name == "N5":
            after = t >= t_zero - t_cmd
            pz = float(np.interp(t_zero - t_cmd, t, p))
            # braked: below 20 % of the step (the rest, ~0.5 m/s, is the integrator unwinding
            # over many seconds: the stopping distance includes it, to the end of the window)
            still = np.nonzero(after & (np.abs(v) < 0.2 * plateau))[0]
            t_stop = t[still[0]] if len(still) else math.nan
            m["stop_from_5_distance_m"] = float(np.max(p[after])) - pz
            m["stop_from_5_time_s"] = float(t_stop - (t_zero - t_cmd))
    for k, (a_deg, b_deg, t_cmd, t_end) in enumerate(fl.yaw_steps):
        att = mon.series(sid, "ATTITUDE", t_cmd - 0.5, t_end)
        t = att[:, 0] - t_cmd
        yaw = np.degrees(np.unwrap(att[:, 3]))
        frac = (yaw - a_deg) / (b_deg - a_deg)
        on = t >= 0
        t10 = _cross(t[on], frac[on], 0.1)
        t90 = _cross(t[on], frac[on], 0.9)
        if k == 0:
            m["yaw90_rise_s"] = t90 - t10
            m["yaw90_overshoot_deg"] = max(0.0, float(np.max(frac[on]) - 1.0) * abs(b_deg - a_deg))
    m["goto_20m_s"] = ev["goto_arrived"] - ev["goto"]
    m["rtl_to_landed_s"] = ev["rtl_landed"] - ev["rtl"]
    m["rtl_to_disarmed_s"] = ev["rtl_disarmed"] - ev["rtl"]
    t0 = ev["setpoints_stop"]
    m["loss_to_failsafe_s"] = ev["failsafe"] - t0
    m["loss_to_fallback_mode_s"] = ev["fallback_mode"] - t0
    m["loss_to_landed_s"] = ev["loss_landed"] - t0
    m["loss_to_disarmed_s"] = ev["loss_disarmed"] - t0
    m.update(noise_metrics(mon, sid, ev["hover_start"] + 2.0, ev["hover_end"]))
    return m


def noise_metrics(mon: Monitor, sid: int, t0: float, t1: float) -> dict[str, float]:
    """Estimate (GLOBAL_POSITION_INT) against truth (HIL_STATE_QUATERNION) over a hover."""
    est = mon.series(sid, "GLOBAL_POSITION_INT", t0, t1)
    tru = mon.series(sid, "HIL_STATE_QUATERNION", t0 - 0.5, t1 + 0.5)
    if len(est) < 10 or len(tru) < 10:
        return {}
    ref = (float(tru[0, 1]), float(tru[0, 2]))
    e_ne = _ne_m(est[:, 1], est[:, 2], ref)
    t_ne = _ne_m(tru[:, 1], tru[:, 2], ref)
    tn = np.stack([np.interp(est[:, 0], tru[:, 0], t_ne[:, k]) for k in range(2)], axis=1)
    err = e_ne - tn
    d_alt = est[:, 3] - np.interp(est[:, 0], tru[:, 0], tru[:, 3])
    d_vel = est[:, 4:6] - np.stack(
        [np.interp(est[:, 0], tru[:, 0], tru[:, k]) for k in (4, 5)], axis=1
    )
    t = est[:, 0] - est[0, 0]
    first, last = t <= 10.0, t >= t[-1] - 10.0
    hp = err - err.mean(axis=0)
    # the hovering vehicle itself: how much the truth wanders about its mean (what a swarm sees)
    wander = tn - tn.mean(axis=0)
    # c = d(estimated position)/dt - estimated velocity: what the velocity estimate misses
    tg = np.arange(est[0, 0], est[-1, 0], 0.05)
    k = 5  # derivative over 0.5 s
    c = []
    for ax in range(2):
        pe = np.interp(tg, est[:, 0], e_ne[:, ax])
        ve = np.interp(tg, est[:, 0], est[:, 4 + ax])
        c.append((pe[2 * k :] - pe[: -2 * k]) / (2 * k * 0.05) - ve[k:-k])
    cc = np.stack(c, axis=1)
    return {
        "est_vel_inconsistency_rms_mps": float(
            np.sqrt(np.mean(np.sum((cc - cc.mean(0)) ** 2, axis=1)))
        ),
        "est_pos_err_rms_m": float(np.sqrt(np.mean(np.sum(hp**2, axis=1)))),
        "est_pos_drift_60s_m": float(np.linalg.norm(err[last].mean(0) - err[first].mean(0))),
        "est_alt_err_rms_m": float(np.sqrt(np.mean((d_alt - d_alt.mean()) ** 2))),
        "est_vel_err_rms_mps": float(np.sqrt(np.mean(np.sum((d_vel - d_vel.mean(0)) ** 2, 1)))),
        "hover_truth_wander_rms_m": float(np.sqrt(np.mean(np.sum(wander**2, axis=1)))),
    }


# ----------------------------------------------------------------------- formation hold


FORMATION_MISSION = """name: fidelity-hold
description: Take off, form a line, hold it, land (bench/fidelity.py).
on_failure: land
steps:
  - takeoff: {altitude: 10, timeout_s: 90}
  - hover: {seconds: 3}
  - set_formation: {shape: line, heading_deg: 0}
  - wait_formed: {tolerance: 0.5, hold_s: %(hold)d, timeout_s: 120}
  - land: {timeout_s: 120}
"""


def formation_hold(
    kind: str, px4_bin: Path | None, ports: Ports, work: Path, hold_s: float, extra: list[str]
) -> dict[str, float]:
    """3 vehicles, 3 agents (CVPF), the headless mission runner; e_F from the agents' logs."""
    from duss.stack import first_exited, mission_argv, start_agents, swarm_ports
    from swarmconfig import FormationConfig, dump_swarm, sitl_swarm

    run_dir = work / f"formation-{kind}"
    run_dir.mkdir(parents=True)
    cfg = sitl_swarm(
        3,
        name="fidelity-3",
        **swarm_ports(ports),
        formation=FormationConfig(shape="line", spacing=8.0),
    )
    cfg_path = dump_swarm(cfg, run_dir / "swarm.yaml")
    mission = run_dir / "mission.yaml"
    mission.write_text(FORMATION_MISSION % {"hold": round(hold_s)})
    epoch = time.time()
    with ProcessGroup(log_dir=run_dir / "processes") as group:
        if kind == "sitl":
            ap = start_sitl(group, ports, 3, extra)
        else:
            assert px4_bin is not None
            ap = start_px4(group, px4_bin, ports, 3, run_dir)
        agents = list(
            start_agents(
                group, cfg_path, run_dir, cfg.vehicle_ids, epoch, connect_timeout=60
            ).values()
        )
        runner = group.start("mission", mission_argv(mission, cfg_path, run_dir, epoch))
        progress(f"formation ({kind}): 3 vehicles, agents and mission runner started")
        deadline = time.monotonic() + 420
        last = time.monotonic()
        while runner.alive():
            if time.monotonic() - last >= 30.0:
                last = time.monotonic()
                progress(f"formation ({kind}): mission running")
            bad = first_exited(agents)
            if bad is not None or time.monotonic() > deadline:
                raise RuntimeError(
                    f"formation flight failed ({bad.name if bad else 'timeout'}); see {run_dir}"
                )
            time.sleep(0.5)
        for a in agents:
            group.stop(a)
        ap.stop()
    return _formation_metrics(run_dir)


def _formation_metrics(run_dir: Path) -> dict[str, float]:
    from report import score_run

    metrics = score_run(run_dir)
    steady = metrics.steady_formation_error_m
    out = {"formation_steady_eF_m": float(steady) if steady is not None else math.nan}
    out.update(_eF_spectrum(run_dir, metrics))
    return out


def _eF_spectrum(run_dir: Path, metrics: Any) -> dict[str, float]:
    """Spectrum of e_F(t) (report's translation-aligned e_F) over the settled hold: report's
    dominant component, and the share of the power below 0.2 Hz and from 0.2 to 1 Hz."""
    from flightlog import read_flight
    from report import formation_error

    out: dict[str, float] = {}
    if metrics.oscillation_freq_hz is not None:
        out["formation_eF_peak_hz"] = float(metrics.oscillation_freq_hz)
        out["formation_eF_peak_amp_m"] = float(metrics.oscillation_amp_m)
    hz = 10.0
    r = read_flight(run_dir).resample(hz=hz, columns=("x", "y", "offset_x", "offset_y", "state"))
    mask = r["state"] == "formation"
    e, _ = formation_error(r["x"], r["y"], r["offset_x"], r["offset_y"], mask)
    phases = [p for p in metrics.phases if p.settling_time_s is not None]
    if not phases:
        return out
    ph = max(phases, key=lambda p: p.end_s - p.start_s - (p.settling_time_s or 0.0))
    t = r.t
    seg = e[(t >= ph.start_s + (ph.settling_time_s or 0.0)) & (t <= ph.end_s)]
    seg = seg[np.isfinite(seg)]
    if len(seg) < 64:
        return out
    d = seg - seg.mean()
    spec = np.abs(np.fft.rfft(d * np.hanning(len(d)))) ** 2
    f = np.fft.rfftfreq(len(d), 1 / hz)
    tot = float(spec[1:].sum()) or 1.0
    out["formation_eF_std_m"] = float(np.std(seg))
    out["formation_eF_power_below_0.2Hz_pct"] = float(spec[(f > 0) & (f < 0.2)].sum() / tot * 100)
    out["formation_eF_power_0.2_1Hz_pct"] = float(spec[(f >= 0.2) & (f < 1.0)].sum() / tot * 100)
    return out


# --------------------------------------------------------------------------------- driver


ROWS: list[tuple[str, str]] = [
    ("boot_to_ready_s", "boot to ready (health ok), s"),
    ("arm_to_takeoff_alt_s", "arm -> 95 % of the 5 m takeoff (estimate), s"),
    ("N2_rise_s", "2 m/s north: rise 10-90 %, s"),
    ("N2_overshoot_pct", "2 m/s north: overshoot, %"),
    ("N2_displacement_m", "2 m/s north 5 s, then 0 for 4 s: displacement, m"),
    ("N5_rise_s", "5 m/s north: rise 10-90 %, s"),
    ("N5_overshoot_pct", "5 m/s north: overshoot, %"),
    ("N5_displacement_m", "5 m/s north 6 s, then 0 for 6 s: displacement, m"),
    ("stop_from_5_distance_m", "stop from 5 m/s: distance in the 6 s after, m"),
    ("stop_from_5_time_s", "stop from 5 m/s: time to < 1 m/s, s"),
    ("U2_rise_s", "2 m/s up: rise 10-90 %, s"),
    ("U2_overshoot_pct", "2 m/s up: overshoot, %"),
    ("U2_displacement_m", "2 m/s up 3 s, then 0 for 4 s: climb, m"),
    ("U5_rise_s", "5 m/s up (MPC_Z_VEL_MAX_UP): rise 10-90 %, s"),
    ("U5_overshoot_pct", "5 m/s up: overshoot, %"),
    ("U5_displacement_m", "5 m/s up 3 s, then 0 for 4 s: climb, m"),
    ("yaw90_rise_s", "90 deg yaw step (offboard): rise 10-90 %, s"),
    ("yaw90_overshoot_deg", "90 deg yaw step: overshoot, deg"),
    ("goto_20m_s", "goto_location 20 m east, to 20 m up: within 1 m, s"),
    ("rtl_to_landed_s", "RTL from ~45 m away, 20 m up: landed, s"),
    ("rtl_to_disarmed_s", "RTL: disarmed, s"),
    ("loss_to_failsafe_s", "offboard setpoints stop -> failsafe, s"),
    ("loss_to_fallback_mode_s", "offboard setpoints stop -> mode reported, s"),
    ("loss_to_landed_s", "offboard loss (from 5 m) -> landed, s"),
    ("loss_to_disarmed_s", "offboard loss -> disarmed, s"),
    ("est_pos_err_rms_m", "hover 60 s: horizontal estimate error RMS, m"),
    ("est_pos_drift_60s_m", "hover 60 s: horizontal estimate drift, m"),
    ("est_alt_err_rms_m", "hover 60 s: altitude estimate error RMS, m"),
    ("est_vel_err_rms_mps", "hover 60 s: velocity estimate error RMS, m/s"),
    ("est_vel_inconsistency_rms_mps", "hover 60 s: c = dp/dt - v of the estimate, RMS, m/s"),
    ("hover_truth_wander_rms_m", "hover 60 s: true position wander RMS, m"),
    ("formation_steady_eF_m", "3-vehicle CVPF line hold: steady e_F, m"),
    ("formation_eF_std_m", "formation hold: e_F standard deviation, m"),
    ("formation_eF_peak_hz", "formation hold: e_F spectrum peak, Hz"),
    ("formation_eF_peak_amp_m", "formation hold: e_F spectrum peak amplitude, m"),
    ("formation_eF_power_below_0.2Hz_pct", "formation hold: e_F power below 0.2 Hz, %"),
    ("formation_eF_power_0.2_1Hz_pct", "formation hold: e_F power 0.2-1 Hz, %"),
]
TOLERANCE = {"formation_steady_eF_m": 0.30}


def judge(key: str, ours: list[float], px4: list[float]) -> str:
    """ok: sitl/'s mean within 10 % (30 % for e_F) of PX4's mean; where a row's run-to-run
    spread is wider than that, inside it: sitl/'s mean inside PX4's min..max ("PX4 spread"),
    or PX4's mean inside the min..max of at least three sitl/ runs, each its own draw of the
    estimator's error ("sitl spread"). PX4 SIH never seeds its noise: every boot replays the
    same draw, so PX4's spread is only that of flying at other times after boot
    (--stagger-s), and a row driven by the estimator's error needs sitl/'s draws too."""
    if not px4 or not ours:
        return "-"
    mine, mean = float(np.mean(ours)), float(np.mean(px4))
    tol = TOLERANCE.get(key, 0.10)
    if abs(mine - mean) <= tol * abs(mean):
        return "ok (10 %)" if tol == 0.10 else f"ok ({tol * 100:.0f} %)"
    if len(px4) > 1 and min(px4) <= mine <= max(px4):
        return "ok (PX4 spread)"
    if len(ours) >= 3 and min(ours) <= mean <= max(ours):
        return "ok (sitl spread)"
    return "MISS"


def table(ours: list[dict[str, float]], px4: list[dict[str, float]]) -> str:
    lines = [
        "| row | sitl/ (mean) | sitl/ min..max | PX4 v1.16 SIH (mean) | PX4 min..max | ratio "
        "| verdict |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for key, label in ROWS:
        o = [r[key] for r in ours if key in r and math.isfinite(r[key])]
        p = [r[key] for r in px4 if key in r and math.isfinite(r[key])]
        if not o and not p:
            continue
        ov = float(np.mean(o)) if o else math.nan
        pv = float(np.mean(p)) if p else math.nan
        o_spread = f"{min(o):.2f}..{max(o):.2f}" if len(o) > 1 else "-"
        p_spread = f"{min(p):.2f}..{max(p):.2f}" if len(p) > 1 else "-"
        ratio = f"{ov / pv:.2f}" if p and o and abs(pv) > 1e-9 else "-"
        lines.append(
            f"| {label} | {ov:.2f} | {o_spread} | {pv:.2f} | {p_spread} | {ratio} "
            f"| {judge(key, o, p)} |"
        )
    return "\n".join(lines)


def run_single(
    kind: str,
    px4_bin: Path | None,
    ports: Ports,
    work: Path,
    hover_s: float,
    extra: list[str],
    wait_s: float = 0.0,
) -> tuple[dict[str, float], dict[str, Any]]:
    with ProcessGroup(log_dir=work / "processes") as group:
        if kind == "sitl":
            ap = start_sitl(group, ports, 1, extra)
            sysids = [1]
        else:
            assert px4_bin is not None
            ap = start_px4(group, px4_bin, ports, 1, work)
            sysids = [1]
        with Monitor(ports.gcs_remote, sysids) as mon:
            fl = Flight()
            try:
                asyncio.run(single_flight(ap, mon, hover_s, fl, wait_s))
            finally:
                raw = {
                    "events": fl.ev,
                    "steps": fl.steps,
                    "yaw_steps": fl.yaw_steps,
                    "t_launch": ap.t_launch,
                    "series": {
                        typ: mon.series(sysids[0], typ).tolist()
                        for typ in (
                            "LOCAL_POSITION_NED",
                            "GLOBAL_POSITION_INT",
                            "HIL_STATE_QUATERNION",
                            "ATTITUDE",
                            "EXTENDED_SYS_STATE",
                        )
                    },
                    "modes": mon.modes,
                    "texts": mon.texts,
                }
                (work / "raw.json").write_text(json.dumps(raw))
            metrics = single_metrics(ap, mon, fl)
        ap.stop()
    return metrics, raw


def reanalyse(work: Path) -> dict[str, list[dict[str, float]]]:
    """The table's metrics again from a kept work directory (its raw.json and formation logs)."""

    results: dict[str, list[dict[str, float]]] = {"sitl": [], "px4": []}
    for kind in ("sitl", "px4"):
        found = {d.name.removesuffix("-formation") for d in work.glob(f"{kind}-*")}
        for k in sorted(int(n.split("-")[1]) for n in found if n.split("-")[1].isdigit()):
            res: dict[str, float] = {}
            raw_path = work / f"{kind}-{k}" / "raw.json"
            if raw_path.exists():
                raw = json.loads(raw_path.read_text())
                fl = Flight()
                fl.ev.update(raw["events"])
                fl.steps = [tuple(x) for x in raw["steps"]]  # type: ignore[misc]
                fl.yaw_steps = [tuple(x) for x in raw["yaw_steps"]]  # type: ignore[misc]
                ap = Autopilot(kind, Ports(), 1, raw["t_launch"], lambda: None)
                with contextlib.suppress(KeyError, IndexError, ValueError):
                    res.update(single_metrics(ap, Monitor.replay(raw, 1), fl))
            fdir = work / f"{kind}-{k}-formation" / f"formation-{kind}"
            if fdir.exists():
                with contextlib.suppress(Exception):
                    res.update(_formation_metrics(fdir))
            results[kind].append(res)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--px4", type=Path, default=None, help="real PX4 SITL binary (bin/px4)")
    ap.add_argument("--px4-runs", type=int, default=3, help="PX4 repetitions (run-to-run spread)")
    ap.add_argument("--sitl-runs", type=int, default=1)
    ap.add_argument(
        "--first-run",
        type=int,
        default=0,
        help="index k of the first run of each backend (its --seed and its k x --stagger-s "
        "wait): fly runs K.. in pieces into separate --save directories, pool with --reanalyse",
    )
    ap.add_argument(
        "--port-base",
        type=int,
        default=int(os.environ.get("DUSS_TEST_PORT_BASE", "36000")),
        help="first port of a private block of 400 (sitl) + 400 (PX4)",
    )
    ap.add_argument("--hover-s", type=float, default=60.0)
    ap.add_argument(
        "--stagger-s",
        type=float,
        default=30.0,
        help="run k of a backend waits k times this long after boot before it takes off: "
        "PX4 SIH repeats the same sensor noise at every boot, so runs at the same time after "
        "boot would see the same draw of its estimator's error",
    )
    ap.add_argument("--formation-hold-s", type=float, default=60.0)
    ap.add_argument("--skip-single", action="store_true")
    ap.add_argument("--skip-formation", action="store_true")
    ap.add_argument("--only", choices=("sitl", "px4"), default=None)
    ap.add_argument("--sim-args", default="", help="extra `duss sitl` flags, e.g. '--ideal'")
    ap.add_argument("--save", type=Path, default=None, help="write raw traces and metrics here")
    ap.add_argument(
        "--load",
        type=Path,
        action="append",
        default=[],
        help="add the runs of an earlier --save directory to the table (repeatable)",
    )
    ap.add_argument(
        "--doc",
        type=Path,
        default=None,
        help="replace the table between the fidelity markers of this Markdown file",
    )
    ap.add_argument(
        "--reanalyse",
        type=Path,
        action="append",
        default=[],
        help="recompute the runs of a kept work directory (printed at the end of a "
        "--save run) instead of flying (repeatable)",
    )
    a = ap.parse_args()
    first = a.first_run
    if not 0 <= first < 100 or first + max(a.sitl_runs, a.px4_runs) > 100:
        # run k waits (k % 100) x --stagger-s: k + 100 marks a reused --save directory
        ap.error(
            f"--first-run {first} with {max(a.sitl_runs, a.px4_runs)} runs: runs are numbered 0..99"
        )
    results: dict[str, list[dict[str, float]]] = {"sitl": [], "px4": []}
    runs = [("sitl", k) for k in range(first, first + a.sitl_runs)]
    if a.px4 is not None:
        runs += [("px4", k) for k in range(first, first + a.px4_runs)]
    if a.only:
        runs = [r for r in runs if r[0] == a.only]
    if a.reanalyse:
        runs = []  # nothing is flown: the table comes from the recordings
    for d in a.reanalyse:
        got = reanalyse(d)
        for kind in ("sitl", "px4"):
            results[kind].extend(got[kind])
    if a.save:
        a.save.mkdir(parents=True, exist_ok=True)
        work = a.save / "work"
        work.mkdir(exist_ok=True)
    else:
        work = Path(tempfile.mkdtemp(prefix="duss-fidelity-"))
    extra = a.sim_args.split()
    try:
        for kind, k in runs:
            progress(f"{kind} run {k + 1} starts")
            ports = Ports.block(a.port_base + (400 if kind == "px4" else 0))
            res: dict[str, float] = {}
            while (work / f"{kind}-{k}").exists() or (work / f"{kind}-{k}-formation").exists():
                k += 100  # a --save directory used again: add, never overwrite
            # each sitl/ run its own draw of the estimator's error (PX4's differ run to run)
            sim = extra if "--seed" in extra else [*extra, "--seed", str(k)]
            if not a.skip_single:
                wd = work / f"{kind}-{k}"
                wd.mkdir()
                t = time.monotonic()
                wait = (k % 100) * a.stagger_s
                m, _ = run_single(kind, a.px4, ports, wd, a.hover_s, sim, wait)
                res.update(m)
                print(
                    f"{kind} run {k + 1}: single-vehicle flight in {time.monotonic() - t:.0f} s",
                    flush=True,
                )
            if not a.skip_formation:
                wd = work / f"{kind}-{k}-formation"
                wd.mkdir()
                res.update(formation_hold(kind, a.px4, ports, wd, a.formation_hold_s, sim))
                print(
                    f"{kind} run {k + 1}: formation e_F {res.get('formation_steady_eF_m')}",
                    flush=True,
                )
            results[kind].append(res)
            if a.save:
                (a.save / "metrics.json").write_text(json.dumps(results, indent=1))
    finally:
        if a.save is None:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"recordings kept in {work} (--reanalyse {work})", file=sys.stderr)
    for d in a.load:
        old = json.loads((d / "metrics.json").read_text())
        for kind in ("sitl", "px4"):
            results[kind].extend(old.get(kind, []))
    out = table(results["sitl"], results["px4"])
    print(f"\nsitl/ runs: {len(results['sitl'])}, PX4 runs: {len(results['px4'])}\n")
    print(out)
    if a.doc is not None:
        text = a.doc.read_text()
        start, end = "<!-- fidelity-table -->", "<!-- /fidelity-table -->"
        if start in text and end in text:
            head, rest = text.split(start, 1)
            _, tail = rest.split(end, 1)
            a.doc.write_text(f"{head}{start}\n{out}\n{end}{tail}")
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    sys.exit(main())
