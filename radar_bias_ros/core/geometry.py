"""Polar ↔ plane geometry of a radar plot and the local directions e1, e2 (paper eq. 1).

Conventions (interfaces.md): plane Π, x east, y north [m]; azimuth [rad] clockwise from
north in [0, 2π); a plot lies at site + range·(sin az, cos az);
e1 = (sin az, cos az) points from the radar to the target, e2 = (cos az, −sin az) is e1
turned 90° clockwise, the direction of growing azimuth. A positive bias λ moves a plot
by ≈ r λ e2.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def unit_vectors(azimuth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e1 = (sin az, cos az), e2 = (cos az, −sin az), each (..., 2), from azimuth (...) [rad]."""
    s, c = np.sin(azimuth), np.cos(azimuth)
    return np.stack((s, c), axis=-1), np.stack((c, -s), axis=-1)


def polar_to_plane(site: np.ndarray, range: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """Plane position site + range·(sin az, cos az) [m], shape (..., 2).

    site (..., 2) [m], range (...) [m], azimuth (...) [rad]; all broadcast together.
    """
    site = np.asarray(site, dtype=float)
    rng = np.asarray(range, dtype=float)
    e1, _ = unit_vectors(np.asarray(azimuth, dtype=float))
    return site + rng[..., None] * e1


def plane_range(site: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Range [m] (...) of points (..., 2) seen from site (..., 2), both in Π [m]."""
    d = np.asarray(points, dtype=float) - np.asarray(site, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])


def plane_to_polar(site: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(range [m], azimuth [rad] in [0, 2π)) of points (..., 2) seen from site (..., 2)."""
    d = np.asarray(points, dtype=float) - np.asarray(site, dtype=float)
    rng = plane_range(site, points)
    az = np.mod(np.arctan2(d[..., 0], d[..., 1]), TWO_PI)
    az = np.where(az >= TWO_PI, 0.0, az)  # mod can round a tiny negative angle up to 2π
    return rng, az


def directions(site: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, e1, e2) of points (..., 2) seen from site (..., 2): r (...) [m], e1, e2 (..., 2).

    e1 = (points − site)/r, e2 = (e1_y, −e1_x) = (cos az, −sin az). Where r = 0 the
    directions are undefined and returned as NaN; callers treat such points as not observable.
    """
    d = np.asarray(points, dtype=float) - np.asarray(site, dtype=float)
    r = plane_range(site, points)
    with np.errstate(invalid="ignore", divide="ignore"):
        e1 = d / r[..., None]
    e1 = np.where((r > 0)[..., None], e1, np.nan)
    e2 = np.stack((e1[..., 1], -e1[..., 0]), axis=-1)
    return r, e1, e2
