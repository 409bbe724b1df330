"""Local NED <-> geodetic (WGS-84) for many vehicles at once, exact and cheap.

pymap3d's ecef2geodetic iterates and costs about 250 us per call, which at 50 Hz is the largest
single cost of a small swarm. Here the ECEF origin and rotation of every vehicle are computed once,
and ECEF -> geodetic uses Heikkinen's closed form (exact to well under a millimetre near the
surface). tests/sitl/test_units.py checks it against pymap3d.
"""

from __future__ import annotations

import numpy as np

A = 6378137.0
F = 1.0 / 298.257223563
B = A * (1.0 - F)
E2 = F * (2.0 - F)
EP2 = (A * A - B * B) / (B * B)


class LocalFrames:
    """The local NED frames of N vehicles, each about its own origin (lat, lon, alt AMSL)."""

    def __init__(self, origins: np.ndarray) -> None:
        o = np.asarray(origins, dtype=float).reshape(-1, 3)
        lat, lon, h = np.radians(o[:, 0]), np.radians(o[:, 1]), o[:, 2]
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        nrad = A / np.sqrt(1.0 - E2 * sl * sl)
        self.origin_ecef = np.stack(
            [(nrad + h) * cl * co, (nrad + h) * cl * so, (nrad * (1.0 - E2) + h) * sl], axis=1
        )
        # columns: ECEF direction of local north, east, down
        north = np.stack([-sl * co, -sl * so, cl], axis=1)
        east = np.stack([-so, co, np.zeros_like(so)], axis=1)
        down = -np.stack([cl * co, cl * so, sl], axis=1)
        self.rot = np.stack([north, east, down], axis=2)  # (N, 3 ecef, 3 ned)

    def ned_to_geodetic(self, ned: np.ndarray) -> np.ndarray:
        """(N, 3) NED metres -> (N, 3) latitude deg, longitude deg, altitude m."""
        ecef = self.origin_ecef + (self.rot * ned[:, None, :]).sum(axis=2)
        return ecef_to_geodetic(ecef)


def ecef_to_geodetic(ecef: np.ndarray) -> np.ndarray:
    """Heikkinen's closed-form ECEF -> geodetic, vectorised over rows."""
    x, y, z = ecef[:, 0], ecef[:, 1], ecef[:, 2]
    p2 = x * x + y * y
    p = np.sqrt(p2)
    z2 = z * z
    f = 54.0 * B * B * z2
    g = p2 + (1.0 - E2) * z2 - E2 * (A * A - B * B)
    c = E2 * E2 * f * p2 / (g * g * g)
    s = np.cbrt(1.0 + c + np.sqrt(c * c + 2.0 * c))
    k = s + 1.0 + 1.0 / s
    pp = f / (3.0 * k * k * g * g)
    q = np.sqrt(1.0 + 2.0 * E2 * E2 * pp)
    r0 = -(pp * E2 * p) / (1.0 + q) + np.sqrt(
        0.5 * A * A * (1.0 + 1.0 / q) - pp * (1.0 - E2) * z2 / (q * (1.0 + q)) - 0.5 * pp * p2
    )
    t = p - E2 * r0
    u = np.sqrt(t * t + z2)
    v = np.sqrt(t * t + (1.0 - E2) * z2)
    z0 = B * B * z / (A * v)
    h = u * (1.0 - B * B / (A * v))
    lat = np.arctan((z + EP2 * z0) / p)
    lon = np.arctan2(y, x)
    return np.stack([np.degrees(lat), np.degrees(lon), h], axis=1)
