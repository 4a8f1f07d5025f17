"""Plot validation: every plot is either accepted or rejected with a counted reason.

The same function guards the live node and the offline tools, so both see the same plots.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from .network import Network
from .plots import PlotBatch

TWO_PI = 2.0 * np.pi
MAX_PLOT_RANGE = 2e6  # [m]: beyond any surveillance radar (and r² of 1e12 m overflows the fit)


def validate_plots(network: Network, time: np.ndarray, radar_id: np.ndarray, target: np.ndarray,
                   range_: np.ndarray, azimuth: np.ndarray) -> tuple[PlotBatch, Counter]:
    """Map radar ids to indices and drop malformed plots.

    time [s], range [m], azimuth [rad] are (N,) floats; radar_id and target (N,) strings.
    Rejection reasons: ``unknown_radar``, ``non_finite`` (NaN/inf in time, range or azimuth),
    ``bad_range`` (range <= 0 or above MAX_PLOT_RANGE), ``bad_azimuth`` (outside [0, 2π)), ``no_target`` (empty target_id).
    Returns the accepted plots (input order kept) and a Counter of rejections by reason.
    """
    time, range_, azimuth = (np.asarray(a, dtype=float) for a in (time, range_, azimuth))
    radar = network.indices(radar_id)
    target = np.asarray(target)
    with np.errstate(invalid="ignore"):  # the usual message is clean: one pass decides it
        clean = ((radar >= 0) & np.isfinite(time) & (range_ > 0) & (range_ <= MAX_PLOT_RANGE) & (azimuth >= 0)
                 & (azimuth < TWO_PI)
                 & (target != "")).all() if target.size else True
    if clean:
        return PlotBatch(time, radar, target, range_, azimuth), Counter()
    checks = {
        "unknown_radar": radar < 0,
        "non_finite": ~(np.isfinite(time) & np.isfinite(range_) & np.isfinite(azimuth)),
        "no_target": target == "" if target.size else np.zeros(0, bool),
    }
    with np.errstate(invalid="ignore"):
        checks["bad_range"] = ~checks["non_finite"] & ~((range_ > 0) & (range_ <= MAX_PLOT_RANGE))
        checks["bad_azimuth"] = ~checks["non_finite"] & ~((azimuth >= 0) & (azimuth < TWO_PI))
    rejected = Counter()
    bad = np.zeros(time.shape, dtype=bool)
    for reason, mask in checks.items():  # first failing reason wins, so each plot counts once
        mask = mask & ~bad
        if mask.any():
            rejected[reason] = int(mask.sum())
        bad |= mask
    keep = ~bad
    return PlotBatch(time[keep], radar[keep], target[keep], range_[keep], azimuth[keep]), rejected


def checked_number(name: str, value, kind: type, minimum: float | None = None, maximum: float | None = None):
    """`value` as `kind` (int or float), or a ValueError naming the parameter: not a number,
    not finite, not whole (for int), not above `minimum` or above `maximum`. At start-up and at
    run time alike."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"parameter {name} must be a number, got {str(value)[:40]!r}")
    if isinstance(value, int) and abs(value) >= 2 ** 63:
        raise ValueError(f"parameter {name} is out of range, got {str(value)[:20]}...")
    if not math.isfinite(value):
        raise ValueError(f"parameter {name} must be finite, got {value!r}")
    if kind is int and float(value) != int(value):
        raise ValueError(f"parameter {name} must be a whole number, got {value!r}")
    value = kind(value)
    if minimum is not None and not value > minimum:
        raise ValueError(f"parameter {name} must be greater than {minimum:g}, got {value!r}")
    if maximum is not None and not value <= maximum:
        raise ValueError(f"parameter {name} must be at most {maximum:g}, got {value:g}")
    return value
