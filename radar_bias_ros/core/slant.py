"""Slant range → ground range of a radar plot, on a spherical earth (numpy only).

A surveillance radar measures the slant range ρ along the (refracted) ray to the aircraft.
Plane Π holds ground positions, so the bridge first turns ρ into the ground distance d
between the radar's foot and the aircraft's foot, using the aircraft altitude h_t (from
its flight level) and the antenna height h_a.

Earth model (chosen): the standard-atmosphere *4/3 effective earth*. Refraction bends rays
towards the ground with a radius ≈ 4 R; replacing the earth radius R by R_e = k R, k = 4/3,
makes rays straight while keeping heights and ground distances. In the triangle
(earth centre, antenna, aircraft) with sides a = R_e + h_a, b = R_e + h_t and ρ, the
central angle γ_e is (law of cosines, written without cancellation)

    sin²(γ_e/2) = (ρ² − (b − a)²) / (4 a b),        d = R_e γ_e.               (S1)

The geometry exists only for ρ ≥ |h_t − h_a|; other plots are rejected (mask), never NaN.

For geodesy the true straight line (chord) from antenna to aircraft is rebuilt on the
true sphere R (local Gaussian radius): γ = d / R, a = R + h_a, b = R + h_t,

    c² = (b − a)² + 4 a b sin²(γ/2),    sin ε = (b cos γ − a) / c,                 (S2)

where c is the chord length and ε its elevation above the antenna's local horizontal;
(azimuth, ε, c) from the antenna give the aircraft position with pymap3d.aer2geodetic.

Altitude from flight level: h_t = FL · 100 ft · 0.3048 m/ft. That is *pressure* altitude
(ISA, 1013.25 hPa) taken as height above the ellipsoid. Real atmospheres put the aircraft
typically 100–500 m off that, and the geoid (≈ 45 m around the Adriatic) is ignored.
The resulting ground-range error is ∂d/∂h_t · Δh ≈ −(h_t − h_a)/d · Δh: about 0.2 Δh
at d = 50 km, h_t = 10 km, and 0.05 Δh at 200 km. It is radial only: it adds to the
range noise of the plot and does not turn plots, so it does not bias λ directly.

Other residuals: the 4/3 model vs the day's refraction (a few metres at 200–300 km);
sphere vs ellipsoid in (S1, S2) (below 1 m in the ground distance for ρ ≤ 400 km).
"""

from __future__ import annotations

import numpy as np

from .geometry import plane_to_polar as plane_polar  # noqa: F401  (asterix imports it from here)

FOOT = 0.3048
"""International foot [m]."""

NAUTICAL_MILE = 1852.0
"""[m]."""

WGS84_A = 6378137.0
"""WGS-84 semi-major axis [m]."""

WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""

EFFECTIVE_EARTH_FACTOR = 4.0 / 3.0
"""k of the standard-refraction effective earth, R_e = k R."""


def flight_level_to_altitude(flight_level: np.ndarray) -> np.ndarray:
    """Pressure altitude [m] of flight levels (FL = hundreds of feet): h = 30.48 m · FL."""
    return np.asarray(flight_level, dtype=float) * 100.0 * FOOT


def gaussian_radius(latitude: np.ndarray) -> np.ndarray:
    """Gaussian mean radius of curvature √(M N) of WGS-84 at geodetic latitude [rad] → [m]."""
    e2 = WGS84_F * (2.0 - WGS84_F)
    s2 = np.sin(np.asarray(latitude, dtype=float)) ** 2
    return WGS84_A * np.sqrt(1.0 - e2) / (1.0 - e2 * s2)


def ground_range(slant_range: np.ndarray, antenna_height: np.ndarray, target_height: np.ndarray,
                 earth_radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground distance d [m] between antenna foot and aircraft foot, eq. (S1).

    slant_range ρ, antenna_height h_a, target_height h_t [m] and earth_radius (the
    *effective* radius R_e = k R) broadcast to one shape (N,). Returns (d, valid): valid is
    False where ρ < |h_t − h_a| or an input is not finite; d is 0 there (mask, not NaN).
    """
    rho, h_a, h_t, r_e = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                               (slant_range, antenna_height, target_height, earth_radius)))
    a = r_e + h_a
    b = r_e + h_t
    s2 = (rho * rho - (b - a) ** 2) / (4.0 * a * b)
    valid = np.isfinite(s2) & (s2 >= 0.0) & (s2 <= 1.0) & (rho > 0.0)
    gamma = 2.0 * np.arcsin(np.sqrt(np.where(valid, s2, 0.0)))
    return np.where(valid, r_e * gamma, 0.0), valid


def chord_and_elevation(ground: np.ndarray, antenna_height: np.ndarray, target_height: np.ndarray,
                        earth_radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight antenna→aircraft line on the true sphere R, eq. (S2).

    ground d, antenna_height h_a, target_height h_t, earth_radius R [m], shapes (N,).
    Returns (c [m], ε [rad]): chord length and elevation above the antenna's horizontal.
    """
    d, h_a, h_t, r = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                           (ground, antenna_height, target_height, earth_radius)))
    gamma = d / r
    a = r + h_a
    b = r + h_t
    chord = np.sqrt((b - a) ** 2 + 4.0 * a * b * np.sin(0.5 * gamma) ** 2)
    safe = np.where(chord > 0.0, chord, 1.0)
    sin_el = np.clip((b * np.cos(gamma) - a) / safe, -1.0, 1.0)
    return chord, np.where(chord > 0.0, np.arcsin(sin_el), 0.0)
