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


def plot_faults(time, radar, range_, azimuth, radar_count: int, target=None, bounded: bool = False
                ) -> dict[str, np.ndarray]:
    """The malformed plots by reason, masks of the shape of the columns; {} when all are good
    (one pass decides the usual clean batch). Each plot counts under its first failing reason:
    ``unknown_radar`` (index outside 0..radar_count − 1), ``non_finite`` (NaN/inf time, range or
    azimuth), ``no_target`` (empty target_id; only when targets are given), ``bad_range``
    (range <= 0, or above MAX_PLOT_RANGE when bounded), ``bad_azimuth`` (outside [0, 2π); only
    when bounded). The one plot check of the node and the offline tools (validate_plots), the
    segmenter (counted) and the GLS (raised).
    """
    with np.errstate(invalid="ignore"):  # NaN fails every comparison: one pass decides a clean batch
        ok = (radar >= 0) & (radar < radar_count) & np.isfinite(time) & (range_ > 0)
        if bounded:
            ok &= (range_ <= MAX_PLOT_RANGE) & (azimuth >= 0) & (azimuth < TWO_PI)
        else:
            ok &= (range_ < np.inf) & np.isfinite(azimuth)
        named = target is None or not np.size(target)
        if not named:
            ok &= target != ""
        if ok.all():
            return {}
        finite = np.isfinite(time) & np.isfinite(range_) & np.isfinite(azimuth)
        checks = {"unknown_radar": ~((radar >= 0) & (radar < radar_count)), "non_finite": ~finite,
                  "no_target": np.zeros(ok.shape, bool) if named else target == "",
                  "bad_range": finite & ~((range_ > 0) & (range_ <= (MAX_PLOT_RANGE if bounded else np.inf))),
                  "bad_azimuth": finite & ~((azimuth >= 0) & (azimuth < TWO_PI)) if bounded
                  else np.zeros(ok.shape, bool)}
    faults, bad = {}, np.zeros(ok.shape, dtype=bool)
    for reason, mask in checks.items():  # first failing reason wins, so each plot counts once
        mask = mask & ~bad
        if mask.any():
            faults[reason] = mask
        bad |= mask
    return faults


def validate_plots(network: Network, time: np.ndarray, radar_id: np.ndarray, target: np.ndarray,
                   range_: np.ndarray, azimuth: np.ndarray) -> tuple[PlotBatch, Counter]:
    """Map radar ids to indices and drop malformed plots (plot_faults, bounded).

    time [s], range [m], azimuth [rad] are (N,) floats; radar_id and target (N,) strings.
    Returns the accepted plots (input order kept) and a Counter of rejections by reason.
    """
    time, range_, azimuth = (np.asarray(a, dtype=float) for a in (time, range_, azimuth))
    radar = network.indices(radar_id)
    target = np.asarray(target)
    faults = plot_faults(time, radar, range_, azimuth, len(network), target, bounded=True)
    if not faults:
        return PlotBatch(time, radar, target, range_, azimuth), Counter()
    keep = ~np.logical_or.reduce(list(faults.values()))
    rejected = Counter({reason: int(mask.sum()) for reason, mask in faults.items()})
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
