"""The one place where the agent converts between frames.

The swarm works in ENU metres about the swarm origin (docs/architecture.md, Frames and units);
MAVSDK reports geodetic positions and NED velocities and takes NED velocity setpoints. Every
conversion goes through this module so that a sign or axis error can only live in one file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d
from pymap3d.ellipsoid import Ellipsoid

#: Built once: pymap3d looks the ellipsoid up by name on every call otherwise (a fifth of the
#: cost of a conversion, paid 20 times a second by every agent).
WGS84 = Ellipsoid.from_name("wgs84")


_A = WGS84.semimajor_axis
_E2 = 1.0 - (WGS84.semiminor_axis / _A) ** 2


def _ecef(lat_deg: float, lon_deg: float, alt: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    return (
        (n + alt) * cl * math.cos(lon),
        (n + alt) * cl * math.sin(lon),
        (n * (1.0 - _E2) + alt) * sl,
    )


@dataclass(frozen=True)
class SwarmFrame:
    """The swarm's shared local frame: ENU about (lat0, lon0, alt0 AMSL), WGS-84."""

    lat0: float
    lon0: float
    alt0: float

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat0 <= 90.0 and -180.0 <= self.lon0 <= 180.0):
            raise ValueError(f"origin out of range: lat {self.lat0}, lon {self.lon0}")
        if not math.isfinite(self.alt0):
            raise ValueError(f"origin altitude must be finite, got {self.alt0}")
        # The origin's ECEF point and rotation, once: geodetic_to_enu runs 20 times a second
        # per agent (100 per machine in SITL), and pymap3d's numpy path costs ~6x this.
        lat, lon = math.radians(self.lat0), math.radians(self.lon0)
        object.__setattr__(self, "_o", _ecef(self.lat0, self.lon0, self.alt0))
        object.__setattr__(self, "_r", (math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)))

    def geodetic_to_enu(
        self, lat: float, lon: float, alt_amsl: float
    ) -> tuple[float, float, float]:
        """Geodetic (deg, deg, m AMSL) -> ENU metres about the origin (pymap3d's geodetic2enu,
        the same WGS-84 formulae in plain floats)."""
        x, y, z = _ecef(lat, lon, alt_amsl)
        ox, oy, oz = self._o  # type: ignore[attr-defined]
        slat, clat, slon, clon = self._r  # type: ignore[attr-defined]
        dx, dy, dz = x - ox, y - oy, z - oz
        t = clon * dx + slon * dy
        return (-slon * dx + clon * dy, -slat * t + clat * dz, clat * t + slat * dz)

    def enu_to_geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """ENU metres about the origin -> geodetic (deg, deg, m AMSL)."""
        lat, lon, alt = pymap3d.enu2geodetic(x, y, z, self.lat0, self.lon0, self.alt0, ell=WGS84)
        return float(lat), float(lon), float(alt)


def ned_to_enu(north: float, east: float, down: float) -> tuple[float, float, float]:
    """A NED vector (velocity, offset) as ENU: x = east, y = north, z = -down."""
    return east, north, -down


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """An ENU vector as NED: north = y, east = x, down = -z (for set_velocity_ned)."""
    return y, x, -z
