"""Formation geometry on the report's grid: arrays (N, T) per coordinate, NaN where absent.

The figures themselves are cvpf.geometry's (one implementation for the GCS, the report and the
point-mass checks); this module only turns the report's per-coordinate (N, T) arrays into the
(T, N, 2) stacks cvpf takes, and adds the spectrum of e_F.
"""

from __future__ import annotations

import numpy as np

import cvpf as cg


def stack(x: np.ndarray, y: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """(N, T) coordinate arrays -> (T, N, D) positions."""
    return np.stack([x, y] if z is None else [x, y, z], axis=-1).swapaxes(0, 1)


def formation_error(
    x: np.ndarray, y: np.ndarray, ox: np.ndarray, oy: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """e_F(t) translation-aligned and rotation-aligned (Kabsch, proper rotation), both (T,).

    NaN where fewer than two vehicles are in formation (cvpf.geometry.formation_error).
    """
    p, o, m = stack(x, y), stack(ox, oy), mask.T
    return cg.formation_error(p, o, m), cg.formation_error(p, o, m, rotation=True)


def velocity_consensus_error(vx: np.ndarray, vy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """e_v(t) = sqrt(mean_i |v_i - v_bar|^2), horizontal, NaN with fewer than two vehicles:
    the formation error of the velocities against one common slot."""
    v = stack(vx, vy)
    return cg.formation_error(v, np.zeros_like(v), mask.T)


def formation_diameter(ox: np.ndarray, oy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Largest slot-to-slot distance of the formation at each t (T,), NaN if under two slots."""
    return cg.formation_diameter(stack(ox, oy), mask.T)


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
