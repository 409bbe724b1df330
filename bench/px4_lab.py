"""Shared helpers of the real-PX4 measurement benches (px4_response.py, px4_error_budget.py).

- `Px4Instance`: one PX4 SITL SIH quadrotor in its own temporary working directory (never the
  build folder), with only the API link we ask for (our own px4-rc.mavlink earlier in PATH
  replaces PX4's default links, so nothing is sent to anybody else's ports).
- ULog readers for the estimate, the SIH ground truth and the setpoints (PX4 boot clock, s).
- Signal tools: Welch spectra, band RMS, sine fits, cross-correlation lag.
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pyulog import ULog

#: Frequency bands (Hz) of the error budget: drift, the issue's 0.04-0.13 Hz wander, the
#: formation loop's own band, and fast noise.
BANDS: tuple[tuple[float, float], ...] = ((0.0, 0.04), (0.04, 0.13), (0.13, 0.5), (0.5, 5.0))

_RC_MAVLINK = """#!/bin/sh
# Written by bench/px4_lab.py: one API link only (PX4's defaults would use shared ports).
mavlink start -x -u {local} -r 4000000 -f -m onboard -o {remote}
"""


@dataclass
class Px4Instance:
    """A running PX4 SITL SIH instance; `stop()` ends it and keeps its ULog files."""

    binary: Path
    instance: int
    api_local: int
    api_remote: int
    home: tuple[float, float, float]
    workdir: Path
    popen: subprocess.Popen[bytes] | None = None

    @classmethod
    def start(
        cls,
        binary: Path,
        instance: int,
        api_local: int,
        api_remote: int,
        home: tuple[float, float, float],
        params: dict[str, float] | None = None,
    ) -> Px4Instance:
        """Boot PX4 in a fresh temporary directory; `params` are set before the rcS runs on."""
        binary = binary.resolve()
        etc = binary.parent.parent / "etc"
        wd = Path(tempfile.mkdtemp(prefix=f"px4lab-{instance}-"))
        # A private bin/: the px4 binary and its px4-<module> client links (a copied build may
        # have lost them), and our px4-rc.mavlink, which rcS sources from PATH before its own.
        bin_dir = wd / "bin"
        bin_dir.mkdir()
        (bin_dir / "px4").symlink_to(binary)
        for f in binary.parent.iterdir():
            if f.name.startswith("px4-") and f.name != "px4-alias.sh":
                (bin_dir / f.name).symlink_to(binary)
        shutil.copy(binary.parent / "px4-alias.sh", bin_dir / "px4-alias.sh")
        rc = bin_dir / "px4-rc.mavlink"
        rc.write_text(_RC_MAVLINK.format(local=api_local, remote=api_remote))
        rc.chmod(0o755)
        env = dict(
            os.environ,
            PX4_SYS_AUTOSTART="10040",
            PX4_SIM_MODEL="sihsim_quadx",
            PX4_SIMULATOR="sihsim",
            PX4_HOME_LAT=f"{home[0]:.8f}",
            PX4_HOME_LON=f"{home[1]:.8f}",
            PX4_HOME_ALT=f"{home[2]:.2f}",
            PATH=f"{bin_dir}:{os.environ.get('PATH', '')}",
        )
        for k, v in (params or {}).items():
            env[f"PX4_PARAM_{k}"] = f"{v:g}"
        log = open(wd / "out.log", "wb")  # noqa: SIM115 - lives as long as the child
        popen = subprocess.Popen(
            [str(bin_dir / "px4"), "-i", str(instance), "-d", str(etc)],
            cwd=wd,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        return cls(binary, instance, api_local, api_remote, home, wd, popen)

    def param_set(self, name: str, value: float) -> None:
        """`param set` through PX4's client command (the px4-param link may be missing)."""
        subprocess.run(
            [
                str(self.workdir / "bin" / "px4-param"),
                "--instance",
                str(self.instance),
                "set",
                name,
                f"{value:g}",
            ],
            capture_output=True,
            timeout=10,
            check=False,
        )

    def stop(self) -> None:
        p = self.popen
        if p is None or p.poll() is not None:
            return
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=5)

    def ulogs(self) -> list[Path]:
        return sorted((self.workdir / "log").rglob("*.ulg"))

    def keep_ulogs(self, dest: Path) -> list[Path]:
        dest.mkdir(parents=True, exist_ok=True)
        out = []
        for f in self.ulogs():
            target = dest / f"px4_{self.instance}_{f.parent.name}_{f.name}"
            shutil.copy2(f, target)
            out.append(target)
        return out

    def cleanup(self) -> None:
        shutil.rmtree(self.workdir, ignore_errors=True)


async def wait_armable(ap: Any, timeout_s: float = 60.0) -> None:
    """Until the agent.autopilot.Autopilot `ap` reports health ok and armable."""
    end = time.monotonic() + timeout_s
    while not (ap.snapshot().health_ok and ap.snapshot().armable):
        if time.monotonic() > end:
            raise TimeoutError("PX4 never became armable")
        await asyncio.sleep(0.5)


async def take_off(ap: Any, alt: float, timeout_s: float = 60.0) -> None:
    """Arm and take off to `alt` m (MIS_TAKEOFF_ALT), until within 0.5 m of it."""
    await ap.set_takeoff_altitude(alt)
    await ap.arm()
    await ap.takeoff()
    end = time.monotonic() + timeout_s
    while ap.snapshot().rel_alt < alt - 0.5:
        if time.monotonic() > end:
            raise TimeoutError("the takeoff did not reach its altitude")
        await asyncio.sleep(0.2)


# ----------------------------------------------------------------------------- ULog
@dataclass(frozen=True)
class UlogTrack:
    """Estimate, ground truth and setpoints of one ULog, NED metres, PX4 boot clock (s)."""

    est_t: np.ndarray
    est: np.ndarray  # (n, 4) x, y, vx, vy (NED: x north, y east)
    est_ref: tuple[float, float] | None  # EKF origin lat, lon
    gt_t: np.ndarray
    gt: np.ndarray  # (m, 4) x, y, vx, vy in SIH's frame about its home
    gt_ref: tuple[float, float] | None
    sp_t: np.ndarray
    sp: np.ndarray  # (k, 2) vx, vy setpoint (NaN where not velocity-controlled)
    gnss_t: np.ndarray
    gnss_innov: np.ndarray  # (j, 2) GNSS position innovation (obs - pred), north, east
    armed_t: np.ndarray
    armed: np.ndarray


def dataset(ulog: ULog, name: str) -> dict[str, np.ndarray] | None:
    """A ULog topic's first instance as arrays, None if the log lacks it."""
    try:
        return dict(ulog.get_dataset(name).data)
    except (KeyError, IndexError, ValueError):
        return None


def read_track(path: Path) -> UlogTrack:
    """The topics the error budget needs; raises ValueError if the log lacks them."""
    u = ULog(
        str(path),
        [
            "vehicle_local_position",
            "vehicle_local_position_groundtruth",
            "trajectory_setpoint",
            "estimator_aid_src_gnss_pos",
            "actuator_armed",
        ],
    )
    lp = dataset(u, "vehicle_local_position")
    gt = dataset(u, "vehicle_local_position_groundtruth")
    if lp is None or gt is None:
        raise ValueError(f"{path}: no vehicle_local_position(_groundtruth) in the log")

    def ref(d: dict[str, np.ndarray]) -> tuple[float, float] | None:
        if "ref_lat" not in d:
            return None
        ok = np.isfinite(d["ref_lat"]) & (d["ref_lat"] != 0)
        return (float(d["ref_lat"][ok][-1]), float(d["ref_lon"][ok][-1])) if ok.any() else None

    def xyv(d: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([d["x"], d["y"], d["vx"], d["vy"]], axis=1).astype(float)

    sp = dataset(u, "trajectory_setpoint")
    if sp is not None and "velocity[0]" in sp:
        sp_t, spv = sp["timestamp"] / 1e6, np.stack([sp["velocity[0]"], sp["velocity[1]"]], 1)
    else:
        sp_t, spv = np.zeros(0), np.zeros((0, 2))
    gn = dataset(u, "estimator_aid_src_gnss_pos")
    if gn is not None and "innovation[0]" in gn:
        g_t, g_i = gn["timestamp"] / 1e6, np.stack([gn["innovation[0]"], gn["innovation[1]"]], 1)
    else:
        g_t, g_i = np.zeros(0), np.zeros((0, 2))
    ar = dataset(u, "actuator_armed")
    a_t = ar["timestamp"] / 1e6 if ar is not None else np.zeros(0)
    a_v = ar["armed"].astype(bool) if ar is not None else np.zeros(0, dtype=bool)
    return UlogTrack(
        lp["timestamp"] / 1e6,
        xyv(lp),
        ref(lp),
        gt["timestamp"] / 1e6,
        xyv(gt),
        ref(gt),
        sp_t,
        spv.astype(float),
        g_t,
        g_i.astype(float),
        a_t,
        a_v,
    )


def ned_offset(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    """North, east metres of origin b relative to origin a (flat earth, fine over 100 m)."""
    r = 6371000.0
    return np.array(
        [np.radians(b[0] - a[0]) * r, np.radians(b[1] - a[1]) * r * np.cos(np.radians(a[0]))]
    )


def estimate_error(
    tr: UlogTrack, t0: float, t1: float, hz: float = 20.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, est - truth (n, 4), truth (n, 4)) on a uniform grid over [t0, t1], frames aligned
    through the two origins; the mean position offset is kept (it is the estimator's bias)."""
    t = np.arange(t0, t1, 1.0 / hz)
    est = np.stack([np.interp(t, tr.est_t, tr.est[:, k]) for k in range(4)], 1)
    gt = np.stack([np.interp(t, tr.gt_t, tr.gt[:, k]) for k in range(4)], 1)
    if tr.est_ref is not None and tr.gt_ref is not None:
        shift = ned_offset(tr.gt_ref, tr.est_ref)  # est frame origin in the truth frame
        est[:, 0:2] = est[:, 0:2] + shift
    return t, est - gt, gt


# ----------------------------------------------------------------------------- run phases
@dataclass(frozen=True)
class PhaseData:
    """One formation phase of a scored run, as the replay needs it (agents' clock, ENU)."""

    start: float  # formation command
    settled: float | None  # scored settling instant
    end: float
    threshold: float  # settling threshold of metrics.md
    t: np.ndarray  # report grid over [start, end]
    p0: np.ndarray  # (n, 2) positions at the command
    v0: np.ndarray
    offsets: np.ndarray  # (n, 2)
    target: np.ndarray  # (2,)
    c: np.ndarray  # (T, n, 2) measured c = dp/dt - v on t
    e_f: np.ndarray  # measured (scored) e_F on t


def held(t: np.ndarray, ts: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Zero-order hold of a logged column onto the grid t."""
    k = np.searchsorted(ts, t, side="right") - 1
    return np.where(k >= 0, np.asarray(v, float)[np.clip(k, 0, len(v) - 1)], np.nan)


def disturbance(x: np.ndarray, vx: np.ndarray, hz: float, win_s: float = 1.0) -> np.ndarray:
    """c = (p(t + w/2) - p(t - w/2)) / w - mean v over the window, on a uniform grid."""
    n = max(2, round(win_s * hz))
    out = np.full(len(x), np.nan)
    dp = (x[n:] - x[:-n]) * hz / n
    mv = np.convolve(vx, np.ones(n + 1) / (n + 1), "valid")[: len(dp)]
    out[n // 2 : n // 2 + len(dp)] = dp - mv
    return out


def load_phases(an: object) -> list[PhaseData]:
    """Every formation phase of a report Analysis (report.api.analyse) with its inputs."""
    m, s, fl = an.metrics, an.series, an.flight  # type: ignore[attr-defined]
    t = s.t
    hz = 1.0 / float(np.median(np.diff(t)))
    ids = list(s.ids)
    ox = np.where(
        s.in_formation, np.vstack([held(t, fl[v]["t"], fl[v]["offset_x"]) for v in ids]), np.nan
    )
    oy = np.where(
        s.in_formation, np.vstack([held(t, fl[v]["t"], fl[v]["offset_y"]) for v in ids]), np.nan
    )
    tx = np.vstack([held(t, fl[v]["t"], fl[v]["target_x"]) for v in ids])
    ty = np.vstack([held(t, fl[v]["t"], fl[v]["target_y"]) for v in ids])
    c = np.stack(
        [
            np.stack(
                [
                    disturbance(np.nan_to_num(s.x[i]), np.nan_to_num(s.vx[i]), hz),
                    disturbance(np.nan_to_num(s.y[i]), np.nan_to_num(s.vy[i]), hz),
                ],
                1,
            )
            for i in range(len(ids))
        ],
        1,
    )
    out = []
    for ph in m.phases:
        k0 = int(np.searchsorted(t, ph.start_s))
        k1 = int(np.searchsorted(t, ph.end_s, side="right"))
        k_off = min(k0 + 5, k1 - 1)
        off = np.stack([ox[:, k_off], oy[:, k_off]], 1)
        tgt = np.array([np.nanmean(tx[:, k_off]), np.nanmean(ty[:, k_off])])
        if not (np.isfinite(off).all() and np.isfinite(tgt).all()) or ph.threshold_m is None:
            continue
        out.append(
            PhaseData(
                ph.start_s,
                None if ph.settling_time_s is None else ph.start_s + ph.settling_time_s,
                ph.end_s,
                ph.threshold_m,
                t[k0:k1],
                np.stack([s.x[:, k0], s.y[:, k0]], 1),
                np.stack([s.vx[:, k0], s.vy[:, k0]], 1),
                off,
                tgt,
                c[k0:k1],
                s.e_f[k0:k1],
            )
        )
    return out


def settle_and_steady(
    t: np.ndarray, e: np.ndarray, thr: float, hold_s: float = 5.0
) -> tuple[float | None, float | None]:
    """metrics.md settling time (from t[0]) and the steady RMS after it, for one phase."""
    below = np.isfinite(e) & (e < thr)
    k = 0
    while k < len(t):
        if below[k]:
            j = k
            while j < len(t) and below[j]:
                j += 1
            if t[j - 1] - t[k] >= hold_s - 1e-6:
                tail = e[k:]
                return float(t[k] - t[0]), float(np.sqrt(np.nanmean(tail * tail)))
            k = j
        else:
            k += 1
    return None, None


# ----------------------------------------------------------------------------- replay
@dataclass(frozen=True)
class Px4Plant:
    """PX4's horizontal velocity loop on the SIH quadrotor, reduced to what the formation sees.

    acc_sp = kp (v_sp - v) + ki int(v_sp - v) (MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC defaults),
    reached `dead` s later (attitude loop, thrust lag, sampling), against a linear drag
    (SIH_KDV / SIH_MASS): v' = acc - drag v. Identified on real PX4 by px4_response.py:
    |v/v_sp| 0.76, 0.70, 0.65, 0.46, 0.33 at 0.05, 0.1, 0.2, 0.4, 0.8 Hz (model 0.75, 0.68,
    0.62, 0.50, 0.34)."""

    kp: float = 1.8
    ki: float = 0.4
    drag: float = 1.0
    dead: float = 0.18
    acc_max: float = 9.8  # tilt limit 45 deg

    def describe(self) -> str:
        return (
            f"PX4 velocity PI {self.kp:g}/{self.ki:g}, drag {self.drag:g}/s, "
            f"dead time {self.dead:g} s"
        )


def replay(
    t: np.ndarray,
    p0: np.ndarray,
    v0: np.ndarray,
    offsets: np.ndarray,
    target: np.ndarray,
    params: object,
    plant: Px4Plant,
    c: np.ndarray | None = None,
    observer: float | None = None,
    dt: float = 0.05,
    nbr_delay: float = 0.0,
    msg_hz: float = 10.0,
) -> tuple[np.ndarray, float]:
    """e_F(t) of the CVPF law (cvpf.swarm_step at 1/dt Hz) flying vehicles with `plant`'s
    velocity loop whose positions also move at c(t) ((T, n, 2) on the grid t: the part of the
    motion the velocity estimate misses), and the minimum pair distance. Neighbour states are
    broadcast at msg_hz and arrive nbr_delay s later (extrapolated by the law). With `observer`
    (rad/s) the agent's velocity-bias observer runs as in agent/tick.py."""
    from agent.velocity_bias import VelocityBiasObserver
    from cvpf import swarm_step

    n = len(p0)
    p, v = p0.astype(float).copy(), v0.astype(float).copy()
    integ = np.zeros_like(v)
    prev = v.copy()
    k_dead = max(0, round(plant.dead / dt))
    acc_hist: list[np.ndarray] = []
    tt = np.arange(t[0], t[-1], dt)
    e = np.empty(len(tt))
    cg = (
        None
        if c is None
        else np.stack(
            [
                np.stack([np.interp(tt, t, np.nan_to_num(c[:, i, k])) for k in (0, 1)], 1)
                for i in range(n)
            ],
            1,
        )
    )
    obs = [VelocityBiasObserver(observer, 1.0) for _ in range(n)] if observer else None
    sent: list[tuple[float, np.ndarray, np.ndarray]] = []
    dmin = math.inf
    for k in range(len(tt)):
        bias = np.zeros_like(v)
        if obs is not None:
            for i, o in enumerate(obs):
                o.update(
                    float(tt[k]), float(p[i, 0]), float(p[i, 1]), float(v[i, 0]), float(v[i, 1])
                )
                bias[i] = o.bias
        vu = v + bias
        if k % max(1, round(1.0 / (msg_hz * dt))) == 0:
            sent.append((float(tt[k]), p.copy(), vu.copy()))
        while len(sent) > 1 and sent[1][0] <= tt[k] - nbr_delay + 1e-9:
            sent.pop(0)
        t_msg, mp, mv = sent[0]
        age = np.full(n, max(0.0, float(tt[k]) - t_msg))
        cmd = swarm_step(
            p,
            vu,
            offsets,
            target,
            prev,
            dt,
            params,
            age,  # type: ignore[arg-type]
            nbr_p=mp,
            nbr_v=mv,
        )
        dmin = min(dmin, _min_pair(p))
        prev = cmd
        sp = cmd - bias
        err = sp - v
        integ += err * dt
        acc = plant.kp * err + plant.ki * integ
        nrm = np.hypot(acc[:, 0], acc[:, 1])[:, None]
        acc = np.where(nrm > plant.acc_max, acc * plant.acc_max / np.maximum(nrm, 1e-9), acc)
        acc_hist.append(acc)
        a_now = acc_hist[-1 - k_dead] if len(acc_hist) > k_dead else np.zeros_like(acc)
        v = v + (a_now - plant.drag * v) * dt
        dp = v * dt
        if cg is not None:
            dp = dp + cg[k] * dt
        p = p + dp
        dx = (p[:, 0] - p[:, 0].mean()) - (offsets[:, 0] - offsets[:, 0].mean())
        dy = (p[:, 1] - p[:, 1].mean()) - (offsets[:, 1] - offsets[:, 1].mean())
        e[k] = float(np.sqrt(np.mean(dx * dx + dy * dy)))
    return np.interp(t, tt, e), dmin


def _min_pair(p: np.ndarray) -> float:
    d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    d[np.diag_indices(len(p))] = np.inf
    return float(d.min())


# ----------------------------------------------------------------------------- signals
def welch(x: np.ndarray, hz: float, seg_s: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (unit^2/Hz) by Welch's method, Hann windows, 50 % overlap, detrended."""
    x = np.asarray(x, float) - np.mean(x)
    n = min(len(x), int(seg_s * hz))
    if n < 8:
        return np.zeros(0), np.zeros(0)
    step = max(1, n // 2)
    w = np.hanning(n)
    scale = 1.0 / (hz * (w * w).sum())
    acc = np.zeros(n // 2 + 1)
    k = 0
    for s in range(0, len(x) - n + 1, step):
        seg = x[s : s + n]
        seg = seg - np.polyval(np.polyfit(np.arange(n), seg, 1), np.arange(n))
        acc += np.abs(np.fft.rfft(seg * w)) ** 2
        k += 1
    psd = acc * scale / max(k, 1)
    psd[1:-1] *= 2.0
    return np.fft.rfftfreq(n, 1.0 / hz), psd


def band_rms(f: np.ndarray, psd: np.ndarray, lo: float, hi: float) -> float:
    """RMS of the part of the signal between lo and hi Hz (integral of the PSD)."""
    if len(f) < 2:
        return float("nan")
    m = (f >= lo) & (f < hi)
    return float(np.sqrt(np.sum(psd[m]) * (f[1] - f[0])))


def sine_fit(t: np.ndarray, x: np.ndarray, f: float) -> complex:
    """Complex amplitude a of x(t) ~ Re(a e^{i 2 pi f t}) + c + d t (least squares)."""
    w = 2 * np.pi * f
    m = np.stack([np.cos(w * t), -np.sin(w * t), np.ones_like(t), t - t.mean()], 1)
    c, *_ = np.linalg.lstsq(m, x, rcond=None)
    return complex(c[0], c[1])


def xcorr_lag(
    t_a: np.ndarray,
    a: np.ndarray,
    t_b: np.ndarray,
    b: np.ndarray,
    max_lag: float,
    hz: float = 200.0,
) -> float:
    """Lag (s) that b trails a by: b(t) ~ a(t - lag), from the normalised cross-correlation
    peak over |lag| <= max_lag (each lag scored on the part where both signals exist)."""
    best, best_c = 0.0, -np.inf
    for k in range(-int(max_lag * hz), int(max_lag * hz) + 1):
        lag = k / hz
        t0, t1 = max(t_a[0], t_b[0] - lag), min(t_a[-1], t_b[-1] - lag)
        if t1 - t0 < 10.0:
            continue
        t = np.arange(t0, t1, 0.05)
        aa = np.interp(t, t_a, a)
        bb = np.interp(t + lag, t_b, b)
        aa, bb = aa - aa.mean(), bb - bb.mean()
        c = float(np.dot(aa, bb) / (np.linalg.norm(aa) * np.linalg.norm(bb) + 1e-12))
        if c > best_c:
            best, best_c = lag, c
    return best
