"""Reference reports (ADS-B, multilateration): unbiased positions that join a straight segment.

A reference report j of the aircraft of a segment, at its own time t_j (GNSS time, no time
bias), position z_j in Π with σ_j per coordinate, observes the motion only:

    z_j = x0 + v0 (t_j − t0) + σ_j w,   w ~ N(0, I₂),

so it adds the whitened rows (z_j − x0 − v0 (t_j − t0))/σ_j per axis, with no bias columns.
In normal-equation form it adds H_jᵀH_j/σ_j² to the motion block of the segment's information
(H_j = [I₂, (t_j − t0) I₂]), H_jᵀ z_j/σ_j² to its vector and |z_j|²/σ_j² to Σ zᵀWz. Whatever the
bias unknowns after the motion block are, the rows are the same: the function below takes the
size of the segment's unknowns and fills the first MOTION.

Why it matters: with the motion pinned by an unbiased source, a radar seen alone informs its
own biases (its plots' rotation about the site is no longer free), and a time bias common to
all radars of a segment is no longer a mere shift of x0 along v0.

Gating of the reports against their leg: core.referenced (legs found on the reports).

A source whose reports keep failing (SourceHealth) is named on /diagnostics: over its last
`window` reports, a rejected share above `max_rejected` after `min_reports`.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from .gls import MOTION, normal_from_rows, reference_rows

@dataclass
class ReferenceBatch:
    """Reference reports as arrays: time (N,) [s]; source (N,) int index into reference_ids;
    target (N,) str; x, y (N,) [m] in Π; sigma (N,) [m] 1-σ per coordinate."""

    time: np.ndarray
    source: np.ndarray
    target: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray

    def __len__(self) -> int:
        return int(np.shape(self.time)[0])

    def __getitem__(self, idx) -> "ReferenceBatch":
        return ReferenceBatch(self.time[idx], self.source[idx], self.target[idx], self.x[idx], self.y[idx],
                              self.sigma[idx])

    @staticmethod
    def empty() -> "ReferenceBatch":
        f = np.empty(0)
        return ReferenceBatch(f, np.empty(0, np.int64), np.empty(0, dtype="<U1"), f, f.copy(), f.copy())

    @staticmethod
    def concatenate(parts: "list[ReferenceBatch]") -> "ReferenceBatch":
        if not parts:
            return ReferenceBatch.empty()
        return ReferenceBatch(*(np.concatenate([getattr(p, f) for p in parts])
                                for f in ("time", "source", "target", "x", "y", "sigma")))


def validate_references(reference_ids, time, source_id, target, x, y, sigma) -> tuple[ReferenceBatch, Counter]:
    """Columns of decoded reports → ReferenceBatch of the usable ones, and the rejections by reason:
    non_finite (time or position), bad_sigma (σ not finite and > 0: no usable accuracy),
    unknown_source (source_id not in reference_ids). Vectorised."""
    time, x, y, sigma = (np.asarray(a, dtype=float).reshape(-1) for a in (time, x, y, sigma))
    source_id = np.asarray(source_id).astype(str).reshape(-1)
    target = np.asarray(target).astype(str).reshape(-1)
    index = {rid: k for k, rid in enumerate(reference_ids)}
    uniq, inverse = np.unique(source_id, return_inverse=True)
    source = np.array([index.get(u, -1) for u in uniq.tolist()], np.int64)[inverse.reshape(-1)] \
        if len(source_id) else np.empty(0, np.int64)
    rejected: Counter = Counter()
    bad = ~(np.isfinite(time) & np.isfinite(x) & np.isfinite(y))
    rejected["non_finite"] = int(bad.sum())
    bad_sigma = ~bad & ~(np.isfinite(sigma) & (sigma > 0))
    rejected["bad_sigma"] = int(bad_sigma.sum())
    unknown = ~bad & ~bad_sigma & (source < 0)
    rejected["unknown_source"] = int(unknown.sum())
    keep = ~(bad | bad_sigma | unknown)
    rejected = Counter({k: v for k, v in rejected.items() if v})
    return ReferenceBatch(time[keep], source[keep], target[keep], x[keep], y[keep], sigma[keep]), rejected


def reference_equations(time, x, y, sigma, t0: float, size: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Σ HᵀH/σ², Σ Hᵀz/σ², Σ |z|²/σ² of reports (N,) as (size, size), (size,), scalar, in the
    layout of a segment's unknowns (motion x0, y0 [m] at t0 [s], vx, vy [m/s] first; the
    bias unknowns after them get nothing): the rows of gls.reference_rows, summed."""
    h, z = reference_rows(np.asarray(time, float), np.column_stack([np.asarray(x, float), np.asarray(y, float)]),
                          np.asarray(sigma, float), t0, size - MOTION)
    info, vec, wsq = normal_from_rows(h.reshape(-1, size), z.reshape(-1))
    return info, vec, float(wsq)



class SourceHealth:
    """Per reference source: recent outcomes (accepted / rejected) and totals, for diagnostics."""

    def __init__(self, reference_ids, window: int = 200, min_reports: int = 20, max_rejected: float = 0.2) -> None:
        self.reference_ids = list(reference_ids)
        self.window, self.min_reports, self.max_rejected = window, min_reports, max_rejected
        self._recent = [deque(maxlen=window) for _ in self.reference_ids]
        self.accepted = np.zeros(len(self.reference_ids), np.int64)
        self.rejected = np.zeros(len(self.reference_ids), np.int64)

    def record(self, source: np.ndarray, accepted: np.ndarray) -> None:
        """Outcomes of reports (N,) of sources (N,) int, in time order."""
        source, accepted = np.asarray(source, np.int64), np.asarray(accepted, bool)
        np.add.at(self.accepted, source[accepted], 1)
        np.add.at(self.rejected, source[~accepted], 1)
        for k in np.unique(source).tolist():
            self._recent[k].extend(accepted[source == k].tolist())

    def rejected_share(self) -> np.ndarray:
        """(K,) share of the recent reports rejected (NaN before any)."""
        return np.array([1.0 - np.mean(r) if r else np.nan for r in self._recent])

    def failing(self) -> list[str]:
        """Sources whose recent reports keep failing the gate."""
        share = self.rejected_share()
        return [rid for rid, r, s in zip(self.reference_ids, self._recent, share)
                if len(r) >= self.min_reports and s > self.max_rejected]
