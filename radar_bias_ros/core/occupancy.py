"""J of an accuracy map as nav_msgs/OccupancyGrid levels (0..100, −1 unknown) for display."""

from __future__ import annotations

import math

import numpy as np


def occupancy_levels(accuracy: np.ndarray, percentile: float = 99.0) -> tuple[np.ndarray, float, float]:
    """Map J [rad²] to OccupancyGrid levels: int8 0..100 linear in log10 √J, −1 where not observable.

    0 is the best √J of the grid, 100 the ``percentile`` of √J over the observable nodes (worse
    nodes, e.g. next to a site, clip at 100). Returns (levels, √J at 0, √J at 100) [rad].
    The percentile keeps the scale readable: √J is flat over most of a zone (near the floor
    √(Σ σφ_k²/N_k)) and blows up only near the sites.
    """
    if not (math.isfinite(percentile) and 0 < percentile <= 100):
        raise ValueError(f"percentile must be in (0, 100], got {percentile}")
    finite = np.isfinite(accuracy) & (accuracy > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        level = 0.5 * np.log10(np.where(finite, accuracy, 1.0))
    if not finite.any():
        return np.full(accuracy.shape, -1, dtype=np.int8), math.nan, math.nan
    lo = float(level[finite].min())
    hi = max(float(np.percentile(level[finite], percentile)), lo + 1e-6)
    scaled = np.clip(np.rint((level - lo) / (hi - lo) * 100.0), 0, 100)
    return np.where(finite, scaled, -1).astype(np.int8), 10.0 ** lo, 10.0 ** hi
