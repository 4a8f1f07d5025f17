"""An estimate partitioned over aircraft: each share of the aircraft segmented on its own.

Segments are per aircraft, so the straight segments of a share are exactly those the whole
stream would give, provided everything that is not per aircraft is still decided on the whole
stream. A ShareEstimator therefore takes *every* plot through the estimator's front (plot
validation, the time-jump guard, the newest plot time that drives expiry) and feeds only its
share's aircraft to the segmenter, with the whole stream's clock (Segmenter.add(clock=)), so
releases, late-plot rejections and idle closes happen at the same plot times as in one process.

The one coupling between aircraft is the linearisation point: the live estimator de-rotates
new runs by the running λ̂, which depends on every aircraft's earlier segments. A share cannot
know it, so a partitioned run uses a fixed linearisation point λ_ref (derotate off, the
segmenter's reference_bias): see commands/estimate_jobs.py for how λ_ref is chosen.

Shares: an aircraft's share is crc32(target_id) mod jobs (stable across processes and runs).
Segments of all shares are summed exactly (InformationWindow.resum: correctly rounded sums),
so the result does not depend on the number of shares nor on the order segments arrive in.
"""

from __future__ import annotations

import zlib
from collections import Counter
from dataclasses import replace

import numpy as np

from .estimator import EstimatorSettings, OnlineEstimator, PLOT_REJECTIONS
from .network import Network
from .plots import PlotBatch
from .segmenter import ClosedSegment


def share_of(targets: np.ndarray, jobs: int, cache: dict | None = None) -> np.ndarray:
    """(N,) share index in [0, jobs) of each target id: crc32 of its UTF-8 bytes mod jobs."""
    uniq, inverse = np.unique(np.asarray(targets), return_inverse=True)
    cache = {} if cache is None else cache
    out = np.empty(len(uniq), np.int64)
    for i, t in enumerate(uniq.tolist()):
        s = cache.get(t)
        if s is None:
            s = cache[t] = zlib.crc32(str(t).encode("utf-8")) % jobs
        out[i] = s
    return out[inverse.reshape(-1)]


def fixed_settings(settings: EstimatorSettings) -> EstimatorSettings:
    """settings with de-rotation off: the estimator does not move the linearisation point."""
    return replace(settings, derotate=False)


def linearisation_point(estimator: OnlineEstimator) -> dict:
    """The fixed linearisation of a partitioned pass from an estimator's current solution:
    Segmenter.add keyword arguments (λ_ref: λ̂ where observable, else 0)."""
    sol = estimator.solve()
    return {"reference_bias": np.where(sol.observable, sol.azimuth_bias, 0.0)}


class _ShareSegmenter:
    """A Segmenter seen through a filter: add() passes on only the share's aircraft, with the
    whole batch's clock and the fixed linearisation point; everything else is the segmenter's."""

    def __init__(self, segmenter, share: int, jobs: int, fixed: dict) -> None:
        self._segmenter, self._share, self._jobs, self._fixed = segmenter, share, jobs, dict(fixed)
        self._shares: dict = {}

    def add(self, plots: PlotBatch, *args, **kwargs) -> list[ClosedSegment]:
        clock = float(np.max(plots.time)) if len(plots) else None
        if self._jobs > 1 and len(plots):
            plots = plots[share_of(plots.target, self._jobs, self._shares) == self._share]
        kwargs.update({k: v for k, v in self._fixed.items()})
        return self._segmenter.add(plots, *args, clock=clock, **kwargs)

    def __getattr__(self, name: str):
        return getattr(self._segmenter, name)


class ShareEstimator(OnlineEstimator):
    """OnlineEstimator whose segmenter sees only the aircraft of share `share` of `jobs`,
    linearised about `fixed` (linearisation_point(); {} = the segmenter's reference_bias).

    Everything before the segmenter (validation, time-jump guard, newest time, accepted and
    rejected counts) is the whole stream's, the same in every share.
    """

    def __init__(self, network: Network, settings: EstimatorSettings, share: int, jobs: int,
                 fixed: dict | None = None) -> None:
        if settings.derotate:
            raise ValueError("a share of a partitioned estimate needs a fixed linearisation point (derotate off)")
        if not 0 <= share < jobs:
            raise ValueError(f"share {share} not in [0, {jobs})")
        super().__init__(network, settings)
        self.segmenter = _ShareSegmenter(self.segmenter, share, jobs, fixed or {})

    def share_result(self) -> dict:
        """What the combination needs (picklable): segments in the window, counters, clock."""
        return {"segments": list(self.window.segments), "segmenter": Counter(self.segmenter.stats),
                "closed": Counter(self.closed), "rejected": Counter(self.rejected), "accepted": self.accepted,
                "newest_time": self.newest_time, "open_segments": self.segmenter.open_count}


def combine(network: Network, settings: EstimatorSettings, shares: list[dict]) -> tuple[OnlineEstimator, dict]:
    """An estimator holding the shares' segments together (its window summed exactly), and the
    statistics of OnlineEstimator.statistics() for the whole stream."""
    est = OnlineEstimator(network, fixed_settings(settings))
    for part in shares:
        for seg in part["segments"]:
            est.window.add(seg)
    newest = max((p["newest_time"] for p in shares if p["newest_time"] is not None), default=None)
    est.newest_time = newest
    est.expire()
    est.window.resum()  # correctly rounded: independent of the shares' number and order
    seg = sum((p["segmenter"] for p in shares), Counter())
    rejected = shares[0]["rejected"] + Counter({k: seg[k] for k in PLOT_REJECTIONS if seg.get(k)})
    accepted = shares[0]["accepted"] - sum(seg.get(k, 0) for k in PLOT_REJECTIONS)
    stats = {"accepted": accepted, "rejected": rejected,
             "open_segments": sum(p["open_segments"] for p in shares),
             "segments": Counter({"accepted": seg.get("accepted", 0), "too_short": seg.get("too_short", 0),
                                  "manoeuvre": seg.get("manoeuvre", 0)})}
    est.closed = sum((p["closed"] for p in shares), Counter())
    return est, stats
