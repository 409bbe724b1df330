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

BOUNDARY_MERGE_S = 2.0  # formation commands reach vehicles up to ~0.6 s apart: one boundary
SLOT_JUMP_M = 0.5  # a centred slot moving more than this between two samples is a new formation
GOTO_MIN_DISTANCE_M = 1.0  # a constant target counts as a goto if the formation had to move
GOTO_MIN_DURATION_S = 1.0  # ... and was held long enough (not a blend of two commands)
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


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs [a, b) where mask is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _airborne(flight: Flight, rs: Any) -> np.ndarray:
    """Per vehicle: in_air if logged, else armed if logged, else always (where data exists)."""
    out = np.zeros_like(rs.valid)
    for n, vid in enumerate(rs.ids):
        log = flight[vid]
        if log.has("in_air"):
            a = rs["in_air"][n] > 0.5
        elif log.has("armed"):
            a = rs["armed"][n] > 0.5
        else:
            a = np.ones(len(rs.t), dtype=bool)
        out[n] = a & rs.valid[n]
    return out


def _in_formation(
    flight: Flight, rs: Any, airborne: np.ndarray, ox: np.ndarray, oy: np.ndarray
) -> np.ndarray:
    out = np.zeros_like(rs.valid)
    for n, vid in enumerate(rs.ids):
        log = flight[vid]
        if log.has("state"):
            st = np.array([str(s).strip().lower() for s in rs["state"][n]], dtype=object)
            m = st == "formation"
        else:
            form = np.array([bool(str(s).strip()) for s in rs["formation"][n]])
            m = form & airborne[n]
        ok = np.isfinite(rs["x"][n]) & np.isfinite(rs["y"][n])
        ok &= np.isfinite(ox[n]) & np.isfinite(oy[n])
        out[n] = m & ok & rs.valid[n]
    return out


def _consistent(inf: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle set a phase or goto is scored over, and its samples among `idx`.

    The set is the one in formation at most of the samples (ties: the larger set, then the
    earlier); only the samples where exactly that set is in formation count. So a metric never
    mixes vehicle sets: at a goto's end, a vehicle that already switched to landing would move
    the centroid of the other two by its slot offset (2.3 m on a default demo run, issue 13).
    Returns (members mask over vehicles, the kept sample indexes).
    """
    sets = inf[:, idx].T  # one row per sample
    uniq, first, counts = np.unique(sets, axis=0, return_index=True, return_counts=True)
    best = max(range(len(uniq)), key=lambda u: (counts[u], int(uniq[u].sum()), -first[u]))
    members = uniq[best]
    return members, idx[(sets == members).all(axis=1)]


def _majority(values: np.ndarray, mask: np.ndarray) -> str:
    vals = [str(v) for v, m in zip(values, mask, strict=True) if m and str(v)]
    if not vals:
        return ""
    uniq, counts = np.unique(vals, return_counts=True)
    return str(uniq[int(np.argmax(counts))])


def _is_formation_event(kind: str, detail: str) -> bool:
    d = detail.strip().lower()
    return (
        kind == "formation" or (kind == "command" and d.startswith(("set_formation", "formation")))
    ) and "reject" not in d


def _boundaries(
    flight: Flight, rs: Any, inf: np.ndarray, ox_all: np.ndarray, oy_all: np.ndarray
) -> list[float]:
    """Times of formation commands: events.csv `formation` events, the start of formation
    flight, and changes in shape, spacing or centred slot offsets seen in the logs."""
    t = rs.t
    times: list[float] = []
    for e in flight.events:
        if _is_formation_event(e.kind, e.detail):
            times.append(e.t)
    active = inf.sum(axis=0) >= 2
    for a, _ in _runs(active):
        times.append(float(t[a]))
    spacing = rs["spacing"]
    shape_sig = []
    for k in range(len(t)):
        m = inf[:, k]
        sp = spacing[m, k]
        sp = sp[np.isfinite(sp)]
        shape_sig.append(
            (
                _majority(rs["formation"][:, k], m),
                round(float(np.median(sp)), 1) if len(sp) else None,
            )
        )
    ox, oy = ox_all, oy_all
    for k in range(1, len(t)):
        both = inf[:, k] & inf[:, k - 1]
        if not (active[k] and active[k - 1]):
            continue
        if shape_sig[k] != shape_sig[k - 1]:
            times.append(float(t[k]))
            continue
        if both.sum() >= 2:
            c0 = np.stack(
                [ox[both, k - 1] - ox[both, k - 1].mean(), oy[both, k - 1] - oy[both, k - 1].mean()]
            )
            c1 = np.stack([ox[both, k] - ox[both, k].mean(), oy[both, k] - oy[both, k].mean()])
            if np.max(np.hypot(*(c1 - c0))) > SLOT_JUMP_M:
                times.append(float(t[k]))
    merged: list[float] = []
    for x in sorted(times):
        if not merged or x - merged[-1] > BOUNDARY_MERGE_S:
            merged.append(x)
    return merged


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


def _is_goto_event(kind: str, detail: str) -> bool:
    d = detail.strip().lower()
    return (kind == "goto" or (kind == "command" and d.startswith("goto"))) and "reject" not in d


def _gotos(
    flight: Flight,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    inf: np.ndarray,
    airborne: np.ndarray,
    active: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
) -> tuple[list[GotoResult], str]:
    """Target error at the end of each goto.

    The commanded target is the median of the in-formation vehicles' target columns; a goto is
    a run of constant target held for at least GOTO_MIN_DURATION_S. Which runs are gotos: those
    starting within 3 s after a goto command in events.csv when there are any; otherwise those
    whose target moved more than GOTO_MIN_DISTANCE_M from the previous run's target (the first
    run: from the centroid of the airborne vehicles). The error is |centroid - target| at the
    run's last sample, the centroid over the run's vehicle set (_consistent: only samples where
    that same set is in formation count, so one vehicle switching to landing first cannot move
    the centroid).
    """
    tgt = np.full((2, len(t)), np.nan)
    for kk in np.flatnonzero(active):
        m = inf[:, kk] & np.isfinite(tx[:, kk]) & np.isfinite(ty[:, kk])
        if m.any():
            tgt[:, kk] = np.median(tx[m, kk]), np.median(ty[m, kk])
    goto_events = [e.t for e in flight.events if _is_goto_event(e.kind, e.detail)]

    def centroid(k: int, mask: np.ndarray) -> np.ndarray:
        sel = mask[:, k] & np.isfinite(x[:, k]) & np.isfinite(y[:, k])
        return np.array([x[sel, k].mean(), y[sel, k].mean()]) if sel.any() else np.full(2, np.nan)

    runs: list[tuple[int, int]] = []
    for a, b in _runs(np.isfinite(tgt[0])):
        start = a
        for k in range(a + 1, b + 1):
            if k == b or np.hypot(*(tgt[:, k] - tgt[:, k - 1])) > 0.05:
                if t[k - 1] - t[start] >= GOTO_MIN_DURATION_S:
                    runs.append((start, k - 1))
                start = k
    out: list[GotoResult] = []
    prev: np.ndarray | None = None
    for ka, kb in runs:
        here = tgt[:, kb]
        if goto_events:
            is_goto = any(ev - 0.5 <= t[ka] <= ev + 3.0 for ev in goto_events)
        else:
            ref = prev if prev is not None else centroid(ka, airborne)
            is_goto = bool(np.hypot(*(here - ref)) > GOTO_MIN_DISTANCE_M)
        prev = here
        if not is_goto:
            continue
        members, kept = _consistent(inf, np.arange(ka, kb + 1))
        ka, kb = int(kept[0]), int(kept[-1])
        here = tgt[:, kb]
        only = np.zeros_like(inf)
        only[members] = True
        c0, c1 = centroid(ka, only), centroid(kb, only)
        out.append(
            GotoResult(
                start_s=float(t[ka]),
                end_s=float(t[kb]),
                target=(float(here[0]), float(here[1])),
                start_distance_m=float(np.hypot(*(c0 - here))),
                error_m=float(np.hypot(*(c1 - here))),
            )
        )
    rule = "goto commands in events.csv" if goto_events else "target changes in the logs"
    return out, rule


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
        member_mask, idx = _consistent(inf, np.flatnonzero(in_phase))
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
            runs = _runs(settled)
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
                formation=_majority(rs["formation"][:, idx].ravel(), inf[:, idx].ravel()),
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
            for a, b in _runs(close):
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
    gotos, goto_rule = _gotos(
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
    airborne = _airborne(flight, rs)
    inf = _in_formation(flight, rs, airborne, ox, oy)
    e_f, e_rot = formation_error(x, y, ox, oy, inf)
    e_v = velocity_consensus_error(rs["vx"], rs["vy"], inf)
    diam = formation_diameter(ox, oy, inf)
    bounds = _boundaries(flight, rs, inf, ox, oy)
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
