"""Formation geometry on one time grid: e_F (translation- and Kabsch-aligned), e_v, distances.

Arrays are (N, T) per coordinate with NaN where a vehicle is not in formation, so every mean is
over the vehicles present at that instant.
"""

from __future__ import annotations

import numpy as np


def _centered(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """a (N, T) minus its mean over the vehicles in `mask` at each t; NaN outside mask."""
    am = np.where(mask, a, np.nan)
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(np.where(mask.any(axis=0), am, 0.0), axis=0)
    return am - mean


def present_count(mask: np.ndarray) -> np.ndarray:
    return mask.sum(axis=0)


def formation_error(x: np.ndarray, y: np.ndarray, ox: np.ndarray, oy: np.ndarray,
                    mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e_F(t) translation-aligned and rotation-aligned (Kabsch, proper rotation), both (T,).

    NaN where fewer than two vehicles are in formation. The Kabsch angle in the plane is
    atan2(sum q x c, sum q . c) for q the centred positions and c the centred offsets.
    """
    m = mask & np.isfinite(x) & np.isfinite(y) & np.isfinite(ox) & np.isfinite(oy)
    n = present_count(m)
    qx, qy = _centered(x, m), _centered(y, m)
    cx, cy = _centered(ox, m), _centered(oy, m)
    with np.errstate(invalid="ignore"):
        e2 = np.nansum((qx - cx) ** 2 + (qy - cy) ** 2, axis=0) / np.maximum(n, 1)
        cross = np.nansum(qx * cy - qy * cx, axis=0)
        dot = np.nansum(qx * cx + qy * cy, axis=0)
    th = np.arctan2(cross, dot)
    c, s = np.cos(th), np.sin(th)
    rx, ry = c * qx - s * qy, s * qx + c * qy
    with np.errstate(invalid="ignore"):
        r2 = np.nansum((rx - cx) ** 2 + (ry - cy) ** 2, axis=0) / np.maximum(n, 1)
    ok = n >= 2
    return np.where(ok, np.sqrt(e2), np.nan), np.where(ok, np.sqrt(r2), np.nan)


def velocity_consensus_error(vx: np.ndarray, vy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """e_v(t) = sqrt(mean_i |v_i - v_bar|^2), horizontal, NaN with fewer than two vehicles."""
    m = mask & np.isfinite(vx) & np.isfinite(vy)
    n = present_count(m)
    ux, uy = _centered(vx, m), _centered(vy, m)
    with np.errstate(invalid="ignore"):
        e2 = np.nansum(ux**2 + uy**2, axis=0) / np.maximum(n, 1)
    return np.where(n >= 2, np.sqrt(e2), np.nan)


def pair_distances(x: np.ndarray, y: np.ndarray, z: np.ndarray | None
                   ) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Index pairs (i<j) and their distances (P, T); 3-D when z is given, else horizontal."""
    n = x.shape[0]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if not pairs:
        return pairs, np.zeros((0, x.shape[1]))
    ii = np.array([p[0] for p in pairs])
    jj = np.array([p[1] for p in pairs])
    d2 = (x[ii] - x[jj]) ** 2 + (y[ii] - y[jj]) ** 2
    if z is not None:
        d2 = d2 + (z[ii] - z[jj]) ** 2
    return pairs, np.sqrt(d2)


def formation_diameter(ox: np.ndarray, oy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Largest slot-to-slot distance of the formation at each t (T,), NaN if under two slots."""
    m = mask & np.isfinite(ox) & np.isfinite(oy)
    _, d = pair_distances(np.where(m, ox, np.nan), np.where(m, oy, np.nan), None)
    if d.shape[0] == 0:
        return np.full(ox.shape[1], np.nan)
    with np.errstate(invalid="ignore"):
        dd = np.where(np.isfinite(d), d, -np.inf).max(axis=0)
    return np.where(np.isfinite(dd) & (present_count(m) >= 2), dd, np.nan)


def dominant_frequency(e: np.ndarray, hz: float) -> tuple[float, float] | None:
    """Dominant frequency (Hz) and amplitude (m) of e(t) after removing its mean.

    Hann window, amplitude corrected by the window's coherent gain so a pure sinusoid of
    amplitude A reads A. None when fewer than 16 samples or the signal is constant.
    """
    e = np.asarray(e, dtype=float)
    if len(e) < 16 or not np.isfinite(e).all():
        return None
    w = np.hanning(len(e))
    spec = np.fft.rfft((e - e.mean()) * w)
    amp = 2.0 * np.abs(spec) / w.sum()
    freqs = np.fft.rfftfreq(len(e), d=1.0 / hz)
    k = 1 + int(np.argmax(amp[1:]))
    if amp[k] < 1e-9:  # a constant signal has no frequency
        return None
    return float(freqs[k]), float(amp[k])
