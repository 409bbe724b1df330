"""Where the formation error of a `duss demo --px4` run comes from, measured from its own logs.

Reads a run directory (the agents' CSVs and the ULog of every PX4 instance under px4/) and
prints, over the settled part of every formation phase (metrics.md):
  1. the scored numbers (steady e_F from the agents' estimates) and e_F of the SIH ground truth;
  2. e_F by frequency band (the issue's 0.04-0.13 Hz wander is the second band);
  3. per vehicle: c = dp/dt - v, the motion the autopilot's velocity estimate does not show
     (agent log), EKF2 position and velocity error against the SIH ground truth (ULog);
  4. telemetry timing: control period, neighbour information age, own-sample repeats;
  5. lag: delay from commanded to reported velocity (agent log cross-correlation);
  6. a replay of the law (cvpf.swarm_step, the run's parameters) on a plant identified on
     real PX4 (bench/px4_response.py), driven by the measured c of each vehicle: e_F from c
     alone and from the settling transient alone, i.e. each candidate's share of the steady e_F.
Usage: python bench/px4_error_budget.py RUN_DIR [--tau 0.6 --dead 0.15]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pymap3d
from px4_lab import (
    BANDS,
    Px4Plant,
    band_rms,
    disturbance,
    held,
    load_phases,
    read_track,
    replay,
    welch,
    xcorr_lag,
)

from cvpf import CvpfParams
from report.api import analyse

HZ = 10.0  # the report's grid


def settled_windows(an: object) -> list[tuple[float, float, float]]:
    """(phase start, settled from, phase end) of every phase that settled."""
    out = []
    for ph in an.metrics.phases:  # type: ignore[attr-defined]
        if ph.settling_time_s is not None:
            out.append((ph.start_s, ph.start_s + ph.settling_time_s, ph.end_s))
    return out


def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a * a))) if len(a) else math.nan


def e_f_of(x: np.ndarray, y: np.ndarray, ox: np.ndarray, oy: np.ndarray) -> np.ndarray:
    """metrics.md e_F for (n, T) positions and offsets (all vehicles present)."""
    dx = (x - x.mean(0)) - (ox - ox.mean(0))
    dy = (y - y.mean(0)) - (oy - oy.mean(0))
    return np.sqrt(np.mean(dx * dx + dy * dy, axis=0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument(
        "--observer",
        type=float,
        default=None,
        help="replay with the velocity-bias observer at this bandwidth (rad/s)",
    )
    a = ap.parse_args(argv)
    an = analyse(a.run_dir)
    m, s, fl = an.metrics, an.series, an.flight
    t = s.t
    ids = list(s.ids)
    wins = settled_windows(an)
    if not wins:
        print("no settled phase: nothing to budget")
        return 1
    settled = np.zeros(len(t), bool)
    for _, a0, b0 in wins:
        settled |= (t >= a0 - 1e-9) & (t <= b0 + 1e-9) & np.isfinite(s.e_f)
    cond = m.conditions
    print(
        f"run {a.run_dir}: {len(ids)} vehicles, {cond.get('simulator')}, link delay "
        f"{cond.get('link_delay')}, loss {cond.get('link_loss')}"
    )
    print(
        f"scored: steady e_F {m.steady_formation_error_m:.3f} m, settling "
        + ", ".join(
            f"{p.settling_time_s:.1f}" if p.settling_time_s is not None else "-" for p in m.phases
        )
        + f" s, d_min {m.min_separation_m:.2f} m"
    )
    # Offsets on the grid (held from the last row), per vehicle; NaN outside formation.
    ox = np.vstack([held(t, fl[v]["t"], fl[v]["offset_x"]) for v in ids])
    oy = np.vstack([held(t, fl[v]["t"], fl[v]["offset_y"]) for v in ids])
    ox = np.where(s.in_formation, ox, np.nan)
    oy = np.where(s.in_formation, oy, np.nan)
    e_est = s.e_f  # the scored series

    # --- ULogs: ground truth in the swarm frame, on the agents' clock.
    origin = _origin(a.run_dir)
    tracks = {}
    for v in ids:
        ulgs = sorted(
            (a.run_dir / "px4" / f"vehicle-{v}").rglob("*.ulg"), key=lambda p: p.stat().st_size
        )
        if ulgs:
            tracks[v] = read_track(ulgs[-1])
    gt_x = np.full_like(s.x, np.nan)
    gt_y = np.full_like(s.y, np.nan)
    est_err: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for n, v in enumerate(ids):
        tr = tracks.get(v)
        if tr is None or tr.gt_ref is None or origin is None:
            continue
        e0, n0, _ = pymap3d.geodetic2enu(tr.gt_ref[0], tr.gt_ref[1], 0.0, *origin)
        # PX4 boot clock -> log clock: line the ULog estimate (east) up with the agent's x.
        fx = fl[v]
        ok = np.isfinite(fx["x"])
        ex0, _, _ = pymap3d.geodetic2enu(*tr.est_ref, 0.0, *origin) if tr.est_ref else (e0, 0, 0)
        est_e = tr.est[:, 1] + ex0
        guess = float(np.median(fx["t"][ok])) - float(np.median(tr.est_t))
        off = guess + xcorr_lag(tr.est_t + guess, est_e, fx["t"][ok], fx["x"][ok], 60.0, 2.0)
        off = off + xcorr_lag(tr.est_t + off, est_e, fx["t"][ok], fx["x"][ok], 1.0, 50.0)
        tt = tr.gt_t + off
        gt_x[n] = np.interp(t, tt, tr.gt[:, 1] + e0, left=np.nan, right=np.nan)
        gt_y[n] = np.interp(t, tt, tr.gt[:, 0] + n0, left=np.nan, right=np.nan)
        te = tr.est_t + off
        est_n = np.interp(t, te, tr.est[:, 0]) - np.interp(t, tt, tr.gt[:, 0])
        est_e2 = np.interp(t, te, tr.est[:, 1]) - np.interp(t, tt, tr.gt[:, 1])
        vel_n = np.interp(t, te, tr.est[:, 2]) - np.interp(t, tt, tr.gt[:, 2])
        vel_e = np.interp(t, te, tr.est[:, 3]) - np.interp(t, tt, tr.gt[:, 3])
        est_err[v] = (np.stack([est_e2, est_n]), np.stack([vel_e, vel_n]))
    e_true = e_f_of(gt_x, gt_y, ox, oy) if tracks else np.full(len(t), np.nan)

    print("\n1. steady e_F over the settled parts (RMS, m)")
    print(
        f"   from the agents' estimates (scored) {_rms(e_est[settled]):.3f}, "
        f"from SIH ground truth {_rms(e_true[settled]):.3f}"
    )
    print("\n2. by frequency band (RMS, m or m/s; settled parts, each phase separately)")
    print(f"{'signal':<30}{'total':>8}" + "".join(f"{f'{lo:g}-{hi:g} Hz':>11}" for lo, hi in BANDS))

    def per_window(sig: np.ndarray) -> list[np.ndarray]:
        return [sig[(t >= a0) & (t <= b0)] for _, a0, b0 in wins]

    def bands_over(label: str, sigs: list[np.ndarray]) -> None:
        # Average the band powers over windows, weighted by window length.
        tot = np.zeros(len(BANDS) + 1)
        wsum = 0.0
        for w in sigs:
            w = w[np.isfinite(w)]
            if len(w) < 40:
                continue
            row = [band_rms(*welch(w, HZ, 30.0), lo, hi) ** 2 for lo, hi in BANDS]
            tot += len(w) * np.array([float(np.mean(w * w)), *row])
            wsum += len(w)
        if wsum:
            tot = np.sqrt(tot / wsum)
            print(f"{label:<30}{tot[0]:>8.3f}" + "".join(f"{v:>11.3f}" for v in tot[1:]))

    bands_over("e_F estimate (scored)", per_window(e_est))
    if tracks:
        bands_over("e_F ground truth", per_window(e_true))
    print("\n3. per vehicle, settled parts")
    for n, v in enumerate(ids):
        cx = disturbance(np.nan_to_num(s.x[n]), np.nan_to_num(s.vx[n]), HZ)
        cy = disturbance(np.nan_to_num(s.y[n]), np.nan_to_num(s.vy[n]), HZ)
        bands_over(f"vehicle {v}: c east (m/s)", per_window(np.nan_to_num(cx)))
        bands_over("            c north (m/s)", per_window(np.nan_to_num(cy)))
        if v in est_err:
            pe, ve = est_err[v]
            bands_over("            EKF pos err east (m)", per_window(pe[0]))
            bands_over("            EKF vel err east (m/s)", per_window(ve[0]))
    print("\n4. telemetry timing (whole formation flight)")
    for v in ids:
        f = fl[v]
        inf = np.asarray(f["state"]) == "formation"
        per = f["loop_period"][inf]
        age = f["nbr_age_max"][inf]
        ratio = _speed_ratio(f)
        print(
            f"   vehicle {v}: control period p50 {np.nanpercentile(per, 50) * 1e3:.1f} ms "
            f"p99 {np.nanpercentile(per, 99) * 1e3:.1f} ms; neighbour age p50 "
            f"{np.nanpercentile(age, 50) * 1e3:.0f} ms p99 {np.nanpercentile(age, 99) * 1e3:.0f}"
            f" ms; moving faster than 1.8 m/s, the position moves at {ratio:.3f} x the reported"
            " velocity (below 1: the simulator ran slower than real time)"
        )
    print("\n5. lag from commanded to reported velocity (agent log, formation flight)")
    for v in ids:
        f = fl[v]
        inf = (np.asarray(f["state"]) == "formation") & np.isfinite(f["cmd_vx"])
        tt = f["t"][inf]
        lags = [
            xcorr_lag(tt, f[c][inf], tt, f[r][inf], 2.0, 50.0)
            for c, r in (("cmd_vx", "vx"), ("cmd_vy", "vy"))
        ]
        print(f"   vehicle {v}: east {lags[0]:.2f} s, north {lags[1]:.2f} s")
    plant = Px4Plant()
    print(f"\n6. replay: the law on a PX4-like plant ({plant.describe()}), per phase")
    params = (
        CvpfParams.from_mapping(cond["cvpf"])
        if isinstance(cond.get("cvpf"), dict)
        else CvpfParams()
    )
    rows = []
    for ph in load_phases(an):
        if ph.settled is None:
            continue
        res = {}
        for name, use_c in (("transient", False), ("transient + c", True)):
            e, _ = replay(
                ph.t,
                ph.p0,
                ph.v0,
                ph.offsets,
                ph.target,
                params,
                plant,
                ph.c if use_c else None,
                a.observer,
            )
            res[name] = _rms(e[ph.t >= ph.settled])
        sel = (t >= ph.settled) & (t <= ph.end)
        rows.append(
            (ph.start, res["transient"], res["transient + c"], _rms(e_est[sel]), _rms(e_true[sel]))
        )
    print(f"   {'phase at (s)':<14}{'transient':>10}{'+ c':>8}{'measured':>10}{'truth':>8}")
    for r in rows:
        print(f"   {r[0]:<14.1f}{r[1]:>10.3f}{r[2]:>8.3f}{r[3]:>10.3f}{r[4]:>8.3f}")
    tot = [math.sqrt(np.mean([r[k] ** 2 for r in rows])) for k in (1, 2, 3, 4)]
    print(f"   {'all (RMS)':<14}{tot[0]:>10.3f}{tot[1]:>8.3f}{tot[2]:>10.3f}{tot[3]:>8.3f}")
    share_c = max(0.0, tot[1] ** 2 - tot[0] ** 2)
    print(
        f"   share of the measured e_F^2: transient {100 * tot[0] ** 2 / tot[2] ** 2:.0f} %, "
        f"c {100 * share_c / tot[2] ** 2:.0f} %, unexplained "
        f"{100 * max(0.0, tot[2] ** 2 - tot[1] ** 2) / tot[2] ** 2:.0f} %"
    )
    return 0


def _speed_ratio(f: object) -> float:
    """Median |dp/dt| / |v| over 1 s windows at speed > 1.8 m/s (NaN if never that fast)."""
    t, x, y = f["t"], f["x"], f["y"]  # type: ignore[index]
    sp = np.hypot(f["vx"], f["vy"])  # type: ignore[index]
    out = []
    for k in np.flatnonzero(sp > 1.8)[::10]:
        j = int(np.searchsorted(t, t[k] + 1.0))
        if j < len(t) and np.nanmin(sp[k:j]) > 1.8:
            out.append(np.hypot(x[j] - x[k], y[j] - y[k]) / (t[j] - t[k]) / np.nanmean(sp[k:j]))
    return float(np.median(out)) if out else math.nan


def _origin(run_dir: Path) -> tuple[float, float, float] | None:
    """Swarm origin (lat, lon, alt) from the run's config."""
    import yaml

    for p in sorted(run_dir.glob("*.yaml")):
        try:
            d = yaml.safe_load(p.read_text())
        except yaml.YAMLError:
            continue
        if isinstance(d, dict) and isinstance(d.get("origin"), dict):
            o = d["origin"]
            return float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0))
    return None


if __name__ == "__main__":
    raise SystemExit(main())
