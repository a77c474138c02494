"""NED about a geodetic origin <-> WGS84 geodetic (lat, lon, height above the ellipsoid).

Closed forms in floats: geodetic -> ECEF directly, ECEF -> geodetic by Heikkinen's exact closed
form (Zhu 1993), ECEF <-> NED by the rotation at the origin. This is the hot path of every GNSS
sample and of the vehicle's position telemetry, and pymap3d (the reference these are tested
against, to 1e-9 m) spends 90 us per call on numpy 0-d arrays. NED -> geodetic is compiled
(`quadmodel.jit`, plain Python under NUMBA_DISABLE_JIT), a third of its Python's time (0.82 us
against 2.3-2.6 us; 1.7-1.8 against 4.1-4.2 in a slow spell; alternately, 2026-12-25); near the
earth's centre, where the closed form has no answer, it gives NaN. Geodetic -> NED stays plain
Python: compiled, it took as long (0.9 us; 1.7 in the slow spell).
"""
from __future__ import annotations

import math

from .jit import njit
from .params import SEED_WORLD

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
_EP2 = WGS84_A_M ** 2 / WGS84_B_M ** 2 - 1.0


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    slat, clat = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * slat * slat)
    return ((n + alt_m) * clat * math.cos(lon), (n + alt_m) * clat * math.sin(lon),
            (n * (1.0 - WGS84_E2) + alt_m) * slat)


@njit
def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Heikkinen's closed form; exact to floating point away from the earth's centre."""
    a, b, e2 = WGS84_A_M, WGS84_B_M, WGS84_E2
    p2 = x * x + y * y
    p = math.sqrt(p2)
    z2 = z * z
    f = 54.0 * b * b * z2
    g = p2 + (1.0 - e2) * z2 - e2 * (a * a - b * b)
    c = e2 * e2 * f * p2 / (g * g * g)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    pp = f / (3.0 * k * k * g * g)
    q = math.sqrt(1.0 + 2.0 * e2 * e2 * pp)
    r2 = 0.5 * a * a * (1.0 + 1.0 / q) - pp * (1.0 - e2) * z2 / (q * (1.0 + q)) - 0.5 * pp * p2
    r0 = -pp * e2 * p / (1.0 + q) + math.sqrt(r2 if r2 > 0.0 else 0.0)
    t = p - e2 * r0
    u = math.sqrt(t * t + z2)
    v = math.sqrt(t * t + (1.0 - e2) * z2)
    z0 = b * b * z / (a * v)
    alt = u * (1.0 - b * b / (a * v))
    lat = math.atan2(z + _EP2 * z0, p)
    lon = math.atan2(y, x)
    return math.degrees(lat), math.degrees(lon), alt


class LocalFrame:
    """A NED tangent frame anchored at a geodetic origin (deg, deg, m above the ellipsoid)."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float) -> None:
        for name, v in (("lat0_deg", lat0_deg), ("lon0_deg", lon0_deg), ("alt0_m", alt0_m)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if not -90.0 <= lat0_deg <= 90.0:
            raise ValueError(f"lat0_deg must be in [-90, 90], got {lat0_deg}")
        self.lat0_deg, self.lon0_deg, self.alt0_m = float(lat0_deg), float(lon0_deg), float(alt0_m)
        self._ecef0 = geodetic_to_ecef(self.lat0_deg, self.lon0_deg, self.alt0_m)
        lat, lon = math.radians(self.lat0_deg), math.radians(self.lon0_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # Rows: north, east, down unit vectors expressed in ECEF (R_ned_ecef).
        self._r = ((-sl * co, -sl * so, cl), (-so, co, 0.0), (-cl * co, -cl * so, -sl))
        self._kernel_frame = self._r[0] + self._r[1] + self._r[2] + self._ecef0  # 12 floats, as the kernels read it

    @classmethod
    def seed(cls) -> "LocalFrame":
        return cls(SEED_WORLD.origin_lat_deg, SEED_WORLD.origin_lon_deg, SEED_WORLD.origin_alt_m)

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a NED point."""
        return _ned_to_geodetic(self._kernel_frame, float(north_m), float(east_m), float(down_m))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(north_m, east_m, down_m) of a geodetic point (ValueError for an infinite latitude or
        longitude, which has no sine)."""
        if math.isinf(lat_deg) or math.isinf(lon_deg):
            raise ValueError(f"to_ned: latitude and longitude must be finite degrees, got {lat_deg}, {lon_deg}")
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        x0, y0, z0 = self._ecef0
        dx, dy, dz = x - x0, y - y0, z - z0
        (a, b, c), (d, e, f), (g, h, i) = self._r
        return a * dx + b * dy + c * dz, d * dx + e * dy + f * dz, g * dx + h * dy + i * dz

    def __repr__(self) -> str:
        return f"LocalFrame({self.lat0_deg:.7f}, {self.lon0_deg:.7f}, {self.alt0_m:.3f})"


@njit
def _ned_to_geodetic(fr, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """`LocalFrame.to_geodetic` of the frame fr (its rows of R_ned_ecef, then its origin's ECEF)."""
    a, b, c, d, e, f, g, h, i, x0, y0, z0 = fr[0], fr[1], fr[2], fr[3], fr[4], fr[5], fr[6], fr[7], fr[8], fr[9], \
        fr[10], fr[11]
    return ecef_to_geodetic(x0 + a * north_m + d * east_m + g * down_m,
                            y0 + b * north_m + e * east_m + h * down_m,
                            z0 + c * north_m + f * east_m + i * down_m)

