"""Time stamps: builtin_interfaces/Time (int32 sec, uint32 nanosec) ↔ int64 ns ↔ float64 s.

Whole seconds are split off first in every conversion, so float seconds keep sub-µs precision
at epoch values (1.7e9 s).
"""

from __future__ import annotations

import numpy as np

INVALID_STAMP = np.iinfo(np.int64).min  # a decoded stamp whose nanosec is not in [0, 1e9)
NS_PER_S = 1_000_000_000


def stamp_from_parts(sec, nsec):
    """sec, nanosec of builtin_interfaces/Time → int64 ns; INVALID_STAMP when nanosec ≥ 1e9."""
    sec, nsec = np.asarray(sec, np.int64), np.asarray(nsec, np.int64)
    return np.where(nsec < NS_PER_S, sec * NS_PER_S + nsec, INVALID_STAMP)


def split_ns(stamp_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int64 ns → (int32 sec, uint32 nanosec) as builtin_interfaces/Time."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    sec, nsec = np.divmod(stamp_ns, NS_PER_S)
    if np.any(sec > np.iinfo(np.int32).max) or np.any(sec < np.iinfo(np.int32).min):
        raise ValueError("stamp outside the int32 seconds range of builtin_interfaces/Time")
    return sec.astype("<i4"), nsec.astype("<u4")


def ns_to_seconds(stamp_ns: np.ndarray) -> np.ndarray:
    """int64 ns → float64 s, splitting whole seconds first to keep sub-µs precision.

    INVALID_STAMP becomes NaN, so plot validation rejects it (counted as non_finite).
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    sec = np.floor_divide(stamp_ns, NS_PER_S)
    t = sec.astype(np.float64) + (stamp_ns - sec * NS_PER_S).astype(np.float64) * 1e-9
    return np.where(stamp_ns == INVALID_STAMP, np.nan, t)


def seconds_to_ns(t: np.ndarray) -> np.ndarray:
    """float64 s → int64 ns (nearest), splitting whole seconds first."""
    t = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError("plot times must be finite")
    sec = np.floor(t)
    return sec.astype(np.int64) * NS_PER_S + np.rint((t - sec) * 1e9).astype(np.int64)
