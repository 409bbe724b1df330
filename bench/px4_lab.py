"""Shared helpers of the real-PX4 measurement benches (px4_response.py, px4_error_budget.py).

- `Px4Instance`: one PX4 SITL SIH quadrotor in its own temporary working directory (never the
  build folder), with only the API link we ask for (our own px4-rc.mavlink earlier in PATH
  replaces PX4's default links, so nothing is sent to anybody else's ports).
- ULog readers for the estimate, the SIH ground truth and the setpoints (PX4 boot clock, s).
- Signal tools: Welch spectra, band RMS, sine fits, cross-correlation lag.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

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
    def start(cls, binary: Path, instance: int, api_local: int, api_remote: int,
              home: tuple[float, float, float], params: dict[str, float] | None = None
              ) -> Px4Instance:  # fmt: skip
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
        env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx",
                   PX4_SIMULATOR="sihsim", PX4_HOME_LAT=f"{home[0]:.8f}",
                   PX4_HOME_LON=f"{home[1]:.8f}", PX4_HOME_ALT=f"{home[2]:.2f}",
                   PATH=f"{bin_dir}:{os.environ.get('PATH', '')}")
        for k, v in (params or {}).items():
            env[f"PX4_PARAM_{k}"] = f"{v:g}"
        log = open(wd / "out.log", "wb")  # noqa: SIM115 - lives as long as the child
        popen = subprocess.Popen([str(bin_dir / "px4"), "-i", str(instance), "-d", str(etc)], cwd=wd,
                                 env=env, stdout=log, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
        return cls(binary, instance, api_local, api_remote, home, wd, popen)

    def param_set(self, name: str, value: float) -> None:
        """`param set` through PX4's client command (the px4-param link may be missing)."""
        subprocess.run([str(self.workdir / "bin" / "px4-param"), "--instance", str(self.instance),
                        "set", name, f"{value:g}"], capture_output=True, timeout=10,
                       check=False)  # fmt: skip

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


def _data(ulog: ULog, name: str) -> dict[str, np.ndarray] | None:
    try:
        return dict(ulog.get_dataset(name).data)
    except (KeyError, IndexError, ValueError):
        return None


def read_track(path: Path) -> UlogTrack:
    """The topics the error budget needs; raises ValueError if the log lacks them."""
    u = ULog(str(path), ["vehicle_local_position", "vehicle_local_position_groundtruth",
                         "trajectory_setpoint", "estimator_aid_src_gnss_pos",
                         "actuator_armed"])  # fmt: skip
    lp = _data(u, "vehicle_local_position")
    gt = _data(u, "vehicle_local_position_groundtruth")
    if lp is None or gt is None:
        raise ValueError(f"{path}: no vehicle_local_position(_groundtruth) in the log")

    def ref(d: dict[str, np.ndarray]) -> tuple[float, float] | None:
        if "ref_lat" not in d:
            return None
        ok = np.isfinite(d["ref_lat"]) & (d["ref_lat"] != 0)
        return (float(d["ref_lat"][ok][-1]), float(d["ref_lon"][ok][-1])) if ok.any() else None

    def xyv(d: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([d["x"], d["y"], d["vx"], d["vy"]], axis=1).astype(float)

    sp = _data(u, "trajectory_setpoint")
    if sp is not None and "velocity[0]" in sp:
        sp_t, spv = sp["timestamp"] / 1e6, np.stack([sp["velocity[0]"], sp["velocity[1]"]], 1)
    else:
        sp_t, spv = np.zeros(0), np.zeros((0, 2))
    gn = _data(u, "estimator_aid_src_gnss_pos")
    if gn is not None and "innovation[0]" in gn:
        g_t, g_i = gn["timestamp"] / 1e6, np.stack([gn["innovation[0]"], gn["innovation[1]"]], 1)
    else:
        g_t, g_i = np.zeros(0), np.zeros((0, 2))
    ar = _data(u, "actuator_armed")
    a_t = ar["timestamp"] / 1e6 if ar is not None else np.zeros(0)
    a_v = ar["armed"].astype(bool) if ar is not None else np.zeros(0, dtype=bool)
    return UlogTrack(lp["timestamp"] / 1e6, xyv(lp), ref(lp), gt["timestamp"] / 1e6, xyv(gt),
                     ref(gt), sp_t, spv.astype(float), g_t, g_i.astype(float), a_t, a_v)


def ned_offset(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    """North, east metres of origin b relative to origin a (flat earth, fine over 100 m)."""
    r = 6371000.0
    return np.array([np.radians(b[0] - a[0]) * r,
                     np.radians(b[1] - a[1]) * r * np.cos(np.radians(a[0]))])


def estimate_error(tr: UlogTrack, t0: float, t1: float, hz: float = 20.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(t, est - truth (n, 4), truth (n, 4)) on a uniform grid over [t0, t1], frames aligned
    through the two origins; the mean position offset is kept (it is the estimator's bias)."""
    t = np.arange(t0, t1, 1.0 / hz)
    est = np.stack([np.interp(t, tr.est_t, tr.est[:, k]) for k in range(4)], 1)
    gt = np.stack([np.interp(t, tr.gt_t, tr.gt[:, k]) for k in range(4)], 1)
    if tr.est_ref is not None and tr.gt_ref is not None:
        shift = ned_offset(tr.gt_ref, tr.est_ref)  # est frame origin in the truth frame
        est[:, 0:2] = est[:, 0:2] + shift
    return t, est - gt, gt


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
        seg = x[s:s + n]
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


def xcorr_lag(t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray,
              max_lag: float, hz: float = 200.0) -> float:  # fmt: skip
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
