"""When things happen in a flight: who is airborne and in formation at each sample, where the
formation phases begin, and which runs of a constant target are gotos.

report/metrics.py scores the stretches these functions delimit (docs/metrics.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flightlog import Flight
from report.results import GotoResult

BOUNDARY_MERGE_S = 2.0  # formation commands reach vehicles up to ~0.6 s apart: one boundary
SLOT_JUMP_M = 0.5  # a centred slot moving more than this between two samples is a new formation
GOTO_MIN_DISTANCE_M = 1.0  # a constant target counts as a goto if the formation had to move
GOTO_MIN_DURATION_S = 1.0  # ... and was held long enough (not a blend of two commands)


def index_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs [a, b) where mask is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def airborne_mask(flight: Flight, rs: Any) -> np.ndarray:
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


def formation_mask(
    flight: Flight, rs: Any, airborne: np.ndarray, ox: np.ndarray, oy: np.ndarray
) -> np.ndarray:
    """Per vehicle: in formation by its `state` column (else: a formation set while airborne),
    with a finite position and slot offset."""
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


def consistent_set(inf: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def majority(values: np.ndarray, mask: np.ndarray) -> str:
    """The most common non-empty value among the masked ones ("" if none)."""
    vals = [str(v) for v, m in zip(values, mask, strict=True) if m and str(v)]
    if not vals:
        return ""
    uniq, counts = np.unique(vals, return_counts=True)
    return str(uniq[int(np.argmax(counts))])


def is_formation_event(kind: str, detail: str) -> bool:
    """An events.csv row that commanded a formation (a rejected command did not)."""
    d = detail.strip().lower()
    return (
        kind == "formation" or (kind == "command" and d.startswith(("set_formation", "formation")))
    ) and "reject" not in d


def formation_boundaries(
    flight: Flight, rs: Any, inf: np.ndarray, ox_all: np.ndarray, oy_all: np.ndarray
) -> list[float]:
    """Times of formation commands: events.csv `formation` events, the start of formation
    flight, and changes in shape, spacing or centred slot offsets seen in the logs."""
    t = rs.t
    times: list[float] = []
    for e in flight.events:
        if is_formation_event(e.kind, e.detail):
            times.append(e.t)
    active = inf.sum(axis=0) >= 2
    for a, _ in index_runs(active):
        times.append(float(t[a]))
    spacing = rs["spacing"]
    shape_sig = []
    for k in range(len(t)):
        m = inf[:, k]
        sp = spacing[m, k]
        sp = sp[np.isfinite(sp)]
        shape_sig.append(
            (
                majority(rs["formation"][:, k], m),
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


def is_goto_event(kind: str, detail: str) -> bool:
    """An events.csv row that commanded a goto (a rejected command did not)."""
    d = detail.strip().lower()
    return (kind == "goto" or (kind == "command" and d.startswith("goto"))) and "reject" not in d


def find_gotos(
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
    run's last sample, the centroid over the run's vehicle set (consistent_set: only samples where
    that same set is in formation count, so one vehicle switching to landing first cannot move
    the centroid).
    """
    tgt = np.full((2, len(t)), np.nan)
    for kk in np.flatnonzero(active):
        m = inf[:, kk] & np.isfinite(tx[:, kk]) & np.isfinite(ty[:, kk])
        if m.any():
            tgt[:, kk] = np.median(tx[m, kk]), np.median(ty[m, kk])
    goto_events = [e.t for e in flight.events if is_goto_event(e.kind, e.detail)]

    def centroid(k: int, mask: np.ndarray) -> np.ndarray:
        sel = mask[:, k] & np.isfinite(x[:, k]) & np.isfinite(y[:, k])
        return np.array([x[sel, k].mean(), y[sel, k].mean()]) if sel.any() else np.full(2, np.nan)

    runs: list[tuple[int, int]] = []
    for a, b in index_runs(np.isfinite(tgt[0])):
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
        members, kept = consistent_set(inf, np.arange(ka, kb + 1))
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
