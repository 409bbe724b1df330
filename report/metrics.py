"""The metrics of docs/metrics.md computed from a flight's logs alone.

Everything cross-vehicle is computed on one resampled grid (default 10 Hz, linear interpolation
inside each vehicle's own data). Formation metrics use only the samples where a vehicle is in
formation: its `state` column says `formation`, or, for logs without states, its `formation`
column is set and it is in the air.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cvpf import (
    SETTLE_HOLD_S,
    min_separation,
    pair_distances,
    settled_from,
    settling_threshold,
)
from flightlog import HOLD_COLUMNS, Flight
from report.geometry import (
    dominant_frequency,
    formation_diameter,
    formation_error,
    stack,
    velocity_consensus_error,
)
from report.results import (
    R_COLL_M,
    Analysis,
    CollisionEvent,
    GotoResult,
    PhaseMetrics,
    RunMetrics,
    Series,
)
from report.timeline import (
    airborne_mask,
    consistent_set,
    find_gotos,
    formation_boundaries,
    formation_mask,
    index_runs,
    majority,
)

USED_COLUMNS = (
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "state",
    "formation",
    "in_air",
    "armed",
    "spacing",
    "target_x",
    "target_y",
)  # resampled for cross-vehicle metrics
EDGE_FACTOR = 1.5  # formation edges: slot pairs within 1.5x the nearest slot spacing


def _f(v: float | np.floating | None) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _rms(a: np.ndarray) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if len(a) else None


def _edges(ox: np.ndarray, oy: np.ndarray) -> list[tuple[int, int, float]]:
    """Formation edges (i, j, d*) of one slot layout: pairs within EDGE_FACTOR x nearest."""
    n = len(ox)
    d = [
        (i, j, float(math.hypot(ox[i] - ox[j], oy[i] - oy[j])))
        for i in range(n)
        for j in range(i + 1, n)
    ]
    pos = [x for x in d if x[2] > 1e-6]
    if not pos:
        return []
    nearest = min(x[2] for x in pos)
    return [x for x in pos if x[2] <= EDGE_FACTOR * nearest + 1e-9]


@dataclass(frozen=True)
class _Grid:
    """The flight on the common grid compute() scores: (N, T) arrays over t, and e_F / e_v."""

    t: np.ndarray
    ids: tuple[int, ...]
    hz: float
    rs: Any  # the Resampled flight (for the columns only one section reads)
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    airborne: np.ndarray
    inf: np.ndarray  # in formation
    active: np.ndarray  # (T,) two or more vehicles in formation
    e_f: np.ndarray
    e_rot: np.ndarray
    e_v: np.ndarray


@dataclass(frozen=True)
class _Separation:
    d_min: float | None
    d_p1: float | None
    d_t: float | None
    d_pair: tuple[int, int] | None
    collisions: list[CollisionEvent]
    min_sep: np.ndarray  # (T,) smallest considered pair distance, NaN where none


def _phase_metrics(
    g: _Grid, bounds: list[float], diam: np.ndarray
) -> tuple[list[PhaseMetrics], np.ndarray, list[np.ndarray]]:
    """One PhaseMetrics per formation phase (settling, steady error, edge oscillation); also
    the samples settled in any phase and every phase's edge deviations."""
    t, ids, hz, rs = g.t, g.ids, g.hz, g.rs
    x, y, ox, oy, inf, active = g.x, g.y, g.ox, g.oy, g.inf, g.active
    e_f, e_rot, e_v = g.e_f, g.e_rot, g.e_v
    phases: list[PhaseMetrics] = []
    settled_all = np.zeros(len(t), dtype=bool)
    edge_dev_all: list[np.ndarray] = []
    edges_ends = [*bounds[1:], math.inf] if bounds else []
    for start, end in zip(bounds, edges_ends, strict=True):
        in_phase = (t >= start - 1e-9) & (t < end - 1e-9) & active
        if not in_phase.any():
            continue
        member_mask, idx = consistent_set(inf, np.flatnonzero(in_phase))
        in_phase = np.zeros(len(t), dtype=bool)
        in_phase[idx] = True
        members = tuple(vid for n, vid in enumerate(ids) if member_mask[n])
        d_med = _f(np.nanmedian(diam[idx])) if np.isfinite(diam[idx]).any() else None
        thr = settling_threshold(d_med) if d_med is not None else None
        settle_t: float | None = None
        settled = np.zeros(len(t), dtype=bool)
        if thr is not None:
            k = settled_from(
                t, in_phase & np.isfinite(e_f) & (e_f < thr), SETTLE_HOLD_S, slack=0.5 / hz
            )
            settle_t = None if k is None else float(t[k])
        if settle_t is not None:
            settled = in_phase & (t >= settle_t) & np.isfinite(e_f)
            settled_all |= settled
        sidx = np.flatnonzero(settled)
        # oscillation over formation edges and the FFT of e_F on the longest settled run
        edge_rms = None
        freq = amp = None
        if len(sidx):
            k_mid = sidx[len(sidx) // 2]
            present = [n for n in range(len(ids)) if inf[n, k_mid]]
            edges = _edges(ox[present, k_mid], oy[present, k_mid])
            devs = []
            for a_, b_, _ in edges:
                i, j = present[a_], present[b_]
                both = settled & inf[i] & inf[j]
                dij = np.hypot(x[i, both] - x[j, both], y[i, both] - y[j, both])
                dstar = np.hypot(ox[i, both] - ox[j, both], oy[i, both] - oy[j, both])
                devs.append(dij - dstar)
            if devs:
                dev = np.concatenate(devs)
                edge_dev_all.append(dev)
                edge_rms = _rms(dev)
            runs = index_runs(settled)
            a, b = max(runs, key=lambda r: r[1] - r[0])
            fa = dominant_frequency(e_f[a:b], hz)
            if fa is not None:
                freq, amp = fa
        sp = rs["spacing"][:, idx][inf[:, idx]]
        sp = sp[np.isfinite(sp)]
        phases.append(
            PhaseMetrics(
                index=len(phases),
                start_s=float(start),
                end_s=float(t[idx[-1]]),
                formation=majority(rs["formation"][:, idx].ravel(), inf[:, idx].ravel()),
                spacing_m=_f(np.median(sp)) if len(sp) else None,
                vehicles=members,
                diameter_m=d_med,
                threshold_m=thr,
                settling_time_s=None if settle_t is None else settle_t - float(start),
                steady_error_m=_rms(e_f[settled]) if len(sidx) else None,
                steady_error_rot_m=_rms(e_rot[settled]) if len(sidx) else None,
                velocity_consensus_mps=_rms(e_v[settled]) if len(sidx) else None,
                edge_rms_m=edge_rms,
                osc_freq_hz=freq,
                osc_amp_m=amp,
                max_error_m=_f(np.nanmax(e_f[idx])) if np.isfinite(e_f[idx]).any() else None,
            )
        )
    return phases, settled_all, edge_dev_all


def _separation(g: _Grid, r_coll: float, notes: list[str]) -> _Separation:
    """Minimum separation and collisions: 3-D, pairs with at least one vehicle airborne."""
    t, ids, airborne = g.t, g.ids, g.airborne
    pos = stack(g.x, g.y, g.z)
    ii, jj, dist_t = pair_distances(pos)
    dist = dist_t.T  # (P, T)
    pairs = list(zip(ii.tolist(), jj.tolist(), strict=True))
    d_min = d_p1 = d_t = None
    d_pair: tuple[int, int] | None = None
    collisions: list[CollisionEvent] = []
    min_sep = np.full(len(t), np.nan)
    if pairs:
        considered = np.isfinite(dist) & (airborne[ii] | airborne[jj])
        per_t, bi, bj = min_separation(pos, pair_mask=considered.T)
        min_sep = np.where(np.isfinite(per_t), per_t, np.nan)
        if np.isfinite(per_t).any():
            k = int(np.argmin(per_t))
            d_min, d_t = float(per_t[k]), float(t[k])
            d_pair = (ids[int(bi[k])], ids[int(bj[k])])
            d_p1 = float(np.percentile(per_t[np.isfinite(per_t)], 1))
        for p, (i, j) in enumerate(pairs):
            close = considered[p] & (dist[p] <= r_coll)
            for a, b in index_runs(close):
                collisions.append(
                    CollisionEvent(
                        t_s=float(t[a]),
                        vehicles=(ids[i], ids[j]),
                        min_distance_m=float(dist[p, a:b].min()),
                        duration_s=float(t[b - 1] - t[a]),
                    )
                )
        collisions.sort(key=lambda c: c.t_s)
    else:
        notes.append("a single vehicle: no separation metrics")
    return _Separation(d_min, d_p1, d_t, d_pair, collisions, min_sep)


def _goto_results(flight: Flight, g: _Grid, notes: list[str]) -> list[GotoResult]:
    """Gotos: runs of a constant commanded target while in formation."""
    gotos, goto_rule = find_gotos(
        flight, g.t, g.x, g.y, g.inf, g.airborne, g.active, g.rs["target_x"], g.rs["target_y"]
    )
    if gotos:
        notes.append(f"gotos found by {goto_rule}")
    return gotos


def _landed(flight: Flight, ids: tuple[int, ...], notes: list[str]) -> dict[int, bool]:
    """Landed and disarmed, from each vehicle's last row that says."""
    landed: dict[int, bool] = {}
    for vid in ids:
        log = flight[vid]
        ka, ki = np.flatnonzero(log.known("armed")), np.flatnonzero(log.known("in_air"))
        if not len(ka):
            notes.append(f"vehicle {vid}: armed never logged; not counted as landed")
            landed[vid] = False
            continue
        armed_last = bool(log["armed"][ka[-1]])
        if len(ki):
            in_air_last = bool(log["in_air"][ki[-1]])
        else:
            notes.append(f"vehicle {vid}: no in_air column; landed judged from armed only")
            in_air_last = False
        landed[vid] = (not armed_last) and (not in_air_last)
    return landed


def _control_and_link(
    flight: Flight, ids: tuple[int, ...]
) -> tuple[dict[int, dict[str, float | None]], dict[int, dict[str, float | None]]]:
    """Per-vehicle control timing and link figures, from each vehicle's own log."""
    control: dict[int, dict[str, float | None]] = {}
    link: dict[int, dict[str, float | None]] = {}
    for vid in ids:
        log = flight[vid]
        c: dict[str, float | None] = {}
        if log.has("loop_period"):
            lp = log["loop_period"][np.isfinite(log["loop_period"])]
            c.update(
                period_p50_ms=float(np.percentile(lp, 50)) * 1e3,
                period_p99_ms=float(np.percentile(lp, 99)) * 1e3,
                period_max_ms=float(lp.max()) * 1e3,
            )
        if log.has("missed_deadlines"):
            md = log["missed_deadlines"][np.isfinite(log["missed_deadlines"])]
            c["missed_deadlines"] = float(md[-1])
        if len(log) > 1:
            c["log_rate_hz"] = float((len(log) - 1) / max(log.t[-1] - log.t[0], 1e-9))
        control[vid] = c
        lk: dict[str, float | None] = {}
        if log.has("nbr_age_max"):
            age = log["nbr_age_max"][np.isfinite(log["nbr_age_max"])]
            lk.update(
                nbr_age_p50_s=float(np.percentile(age, 50)),
                nbr_age_p99_s=float(np.percentile(age, 99)),
            )
        if log.has("neighbours"):
            counts = np.array(
                [len([s for s in str(v).split(";") if s.strip()]) for v in log["neighbours"]]
            )
            air = log["in_air"] if "in_air" in log.present else np.ones(len(log), dtype=bool)
            if air.any():
                lk.update(
                    neighbours_min=float(counts[air].min()),
                    neighbours_mean=float(counts[air].mean()),
                )
        for name in ("msgs_sent", "msgs_received", "msgs_lost"):
            if log.has(name):
                col = log[name]
                lk[name] = float(col[np.isfinite(col)][-1])
        if lk.get("msgs_received") is not None and lk.get("msgs_lost") is not None:
            tot = (lk["msgs_received"] or 0.0) + (lk["msgs_lost"] or 0.0)
            lk["loss_pct"] = 100.0 * (lk["msgs_lost"] or 0.0) / tot if tot else None
        link[vid] = lk
    return control, link


def compute(
    flight: Flight,
    conditions: dict[str, Any] | None = None,
    hz: float = 10.0,
    r_coll: float = R_COLL_M,
) -> Analysis:
    """Score a flight: every metric of docs/metrics.md, per phase and overall."""
    # o_i: the slot offset. DUSS agents log it as offset_x/offset_y next to the absolute slot
    # (slot_x/slot_y = target + o_i); the centred values agree unless the vehicles' targets
    # differ (a goto reaching them at different times), so prefer the offsets when logged.
    use_offsets = all(flight[v].has("offset_x") and flight[v].has("offset_y") for v in flight.ids)
    formation_logged = any(
        flight[v].has(c) for v in flight.ids for c in ("offset_x", "slot_x", "formation")
    )
    ocols = ("offset_x", "offset_y") if use_offsets else ("slot_x", "slot_y")
    names = [*USED_COLUMNS, *ocols]
    rs = flight.resample(hz, columns=names, hold=(*HOLD_COLUMNS, *ocols))
    t, ids = rs.t, rs.ids
    notes: list[str] = list(flight.warnings)
    notes.append(f"formation offsets o_i from the {ocols[0]}/{ocols[1]} columns")
    x, y, z = rs["x"], rs["y"], rs["z"]
    ox, oy = rs[ocols[0]], rs[ocols[1]]
    airborne = airborne_mask(flight, rs)
    inf = formation_mask(flight, rs, airborne, ox, oy)
    e_f, e_rot = formation_error(x, y, ox, oy, inf)
    e_v = velocity_consensus_error(rs["vx"], rs["vy"], inf)
    diam = formation_diameter(ox, oy, inf)
    bounds = formation_boundaries(flight, rs, inf, ox, oy)
    active = inf.sum(axis=0) >= 2
    if not active.any():
        notes.append("no samples with two or more vehicles in formation: formation metrics n/a")
    g = _Grid(t, ids, hz, rs, x, y, z, ox, oy, airborne, inf, active, e_f, e_rot, e_v)
    phases, settled_all, edge_dev_all = _phase_metrics(g, bounds, diam)
    osc = [p for p in phases if p.osc_amp_m is not None]
    worst = max(osc, key=lambda p: p.osc_amp_m or 0.0) if osc else None
    sep = _separation(g, r_coll, notes)
    gotos = _goto_results(flight, g, notes)
    landed = _landed(flight, ids, notes)
    control, link = _control_and_link(flight, ids)
    settles = tuple(p.settling_time_s for p in phases)
    known = [s for s in settles if s is not None]
    edge_all = np.concatenate(edge_dev_all) if edge_dev_all else np.array([])
    t0, t1 = flight.span()
    metrics = RunMetrics(
        vehicles=ids,
        duration_s=t1 - t0,
        resample_hz=hz,
        steady_formation_error_m=_rms(e_f[settled_all]) if settled_all.any() else None,
        steady_formation_error_rot_m=_rms(e_rot[settled_all]) if settled_all.any() else None,
        settling_times_s=settles,
        max_settling_time_s=max(known) if known and len(known) == len(settles) else None,
        min_separation_m=sep.d_min,
        min_separation_p1_m=sep.d_p1,
        min_separation_t_s=sep.d_t,
        min_separation_pair=sep.d_pair,
        collisions=len(sep.collisions),
        collision_events=tuple(sep.collisions),
        velocity_consensus_error_mps=_rms(e_v[settled_all]) if settled_all.any() else None,
        oscillation_edge_rms_m=_rms(edge_all) if len(edge_all) else None,
        oscillation_freq_hz=worst.osc_freq_hz if worst else None,
        oscillation_amp_m=worst.osc_amp_m if worst else None,
        target_error_m=gotos[-1].error_m if gotos else None,
        gotos=tuple(gotos),
        all_landed_disarmed=bool(landed) and all(landed.values()),
        landed_disarmed=landed,
        phases=tuple(phases),
        control=control,
        link=link,
        conditions=dict(conditions or {}),
        notes=tuple(notes),
        formation_logged=formation_logged,
    )
    series = Series(
        t=t,
        ids=ids,
        x=x,
        y=y,
        z=z,
        vx=rs["vx"],
        vy=rs["vy"],
        in_formation=inf,
        airborne=airborne,
        e_f=e_f,
        e_f_rot=e_rot,
        e_v=e_v,
        min_sep=sep.min_sep,
        boundaries=tuple(bounds),
    )
    return Analysis(metrics=metrics, series=series, flight=flight)
