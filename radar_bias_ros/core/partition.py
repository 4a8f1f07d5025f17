"""An estimate partitioned over aircraft: each share of the aircraft segmented on its own.

Segments are per aircraft, so the straight segments of a share are exactly those the whole
stream would give, provided everything that is not per aircraft is still decided on the whole
stream: plot validation, the time-jump guard and the newest plot time (which drives releases,
late-plot rejections, idle closes and expiry) are decided once, by the FrontEstimator, and
every share's segmenter gets the whole stream's clock with its aircraft (Segmenter.add(clock=)),
so everything happens at the same plot times as in one process.

The parent runs the FrontEstimator once over the stream; each share's BackEstimator (a
worker process) segments what the front hands it.

The one coupling between aircraft is the linearisation point: the live estimator corrects new
runs by the running θ̂ (λ, and b, g, τ when estimated) and re-linearises recent segments when
it moves, which depends on every aircraft's earlier segments. A share cannot know it, so a
partitioned run uses one fixed linearisation point θ_ref with its `settled` flag (derotate
off, Segmenter.add arguments): see commands/estimate_jobs.py for how it is chosen.

Not exact: the aircraft cap (segment.max_aircraft, 10 000 by default) is a share's, so it
only binds N times later; a log that reaches it is not a log this mode is for.

Shares: an aircraft's share is where crc32(target_id) falls among fixed ranges of its values
(share_cuts: equal, or share 0 smaller when its process also reads the log), stable across
processes and runs.
Segments of all shares are summed exactly (InformationWindow.resum: correctly rounded sums),
so the result depends on the number of shares only through the rounding of each segment's
information (segments closed together are computed as one batch), not on their order.
"""

from __future__ import annotations

import zlib
from collections import Counter
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from .estimator import EstimatorSettings, OnlineEstimator, trusted_vector
from .gls import SegmentInformation
from .network import Network
from .plots import PlotBatch
from .segmenter import ClosedSegment


def share_cuts(jobs: int, reader_load: float = 0.0) -> np.ndarray:
    """(jobs - 1,) upper ends in [0, 1] of shares 0 .. jobs - 2 on the crc32 scale (crc32 / 2³²).

    reader_load: the reader's CPU per plot relative to a share's segmenting of all plots, when
    share 0 is segmented by the process that also reads (commands.estimate_jobs): share 0 then
    gets that much less of the aircraft, so every process carries the same load (from N = 4 on, at
    the measured 0.40, the reader's own load exceeds a share's: share 0 is then empty and the reader
    the busiest process); 0: equal shares."""
    if jobs <= 1:
        return np.empty(0)
    first = max(0.0, (1.0 - (jobs - 1) * reader_load) / jobs)
    return first + (1.0 - first) * np.arange(jobs - 1) / (jobs - 1)


def share_of(targets: np.ndarray, jobs: int, cache: dict | None = None, cuts: np.ndarray | None = None) -> np.ndarray:
    """(N,) share index in [0, jobs) of each target id: where crc32 of its UTF-8 bytes / 2³² falls
    among the cuts (share_cuts; default equal shares)."""
    keys = np.asarray(targets).tolist()
    cache = {} if cache is None else cache
    new = list(set(keys).difference(cache))  # a dict lookup per plot: no sort of the ids per call
    if new:
        cuts = share_cuts(jobs) if cuts is None else cuts
        crc = np.array([zlib.crc32(str(t).encode("utf-8")) for t in new], float) / 2.0 ** 32
        cache.update(zip(new, np.searchsorted(cuts, crc, side="right").tolist()))
    return np.fromiter(map(cache.__getitem__, keys), np.int64, len(keys))


def fixed_settings(settings: EstimatorSettings) -> EstimatorSettings:
    """settings with de-rotation off: the estimator does not move the linearisation point."""
    return replace(settings, derotate=False)


def linearisation_point(estimator: OnlineEstimator) -> dict:
    """The fixed linearisation of a partitioned pass from an estimator's current solution, as
    Segmenter.add keyword arguments: the reference θ_ref the live estimator would correct new
    runs by (trusted_vector: λ̂ where observable for the paper's model; every bias once its σ is
    below what a plot shows otherwise; 0 where not trusted), and settled (every bias trusted:
    the χ² tests then hold the biases at θ_ref)."""
    theta = trusted_vector(estimator.solve(), estimator.model, estimator.network)
    trusted = np.isfinite(theta)
    return {"reference_bias": np.where(trusted, theta, 0.0), "settled": bool(np.all(trusted))}


class FrontEstimator(OnlineEstimator):
    """The whole stream's part of the estimator, run once (the parent of a partitioned run):
    validation, the time-jump guard, the newest time; then each share's aircraft are handed to
    send(share, plots, clock) — every share gets every call, empty or not, so its segmenter
    sees the clock advance exactly when a single process's would. Its own segmenter is unused."""

    def __init__(self, network: Network, settings: EstimatorSettings, jobs: int, send,
                 reader_load: float = 0.0) -> None:
        super().__init__(network, fixed_settings(settings))
        self.jobs, self.send = jobs, send
        self._shares: dict = {}
        self._cuts = share_cuts(jobs, reader_load)

    def add(self, plots: PlotBatch) -> list[ClosedSegment]:
        plots = self._admit(plots)
        if self.jobs == 1 or not len(plots):
            for j in range(self.jobs):
                self.send(j, plots if j == 0 else plots[:0], self.newest_time)
            return []
        share = share_of(plots.target, self.jobs, self._shares, self._cuts)
        for j in range(self.jobs):
            self.send(j, plots[share == j], self.newest_time)
        return []

    def front_result(self) -> dict:
        return {"rejected": Counter(self.rejected), "accepted": self.accepted, "newest_time": self.newest_time}


class BackEstimator(OnlineEstimator):
    """One share's segmentation and window (a worker of a partitioned run): add_share() takes
    the share's plots, already validated and guarded by the FrontEstimator, with its clock."""

    def __init__(self, network: Network, settings: EstimatorSettings, fixed: dict | None = None) -> None:
        super().__init__(network, fixed_settings(settings))
        self.fixed = dict(fixed or {})

    def add_share(self, plots: PlotBatch, clock: float | None) -> list[ClosedSegment]:
        if clock is not None:
            self.newest_time = clock if self.newest_time is None else max(self.newest_time, clock)
        self.accepted += len(plots)
        return self._take(self.segmenter.add(plots, clock=clock, **self.fixed))

    def back_result(self) -> dict:
        return {"segments": pack_segments(self.window.segments), "segmenter": Counter(self.segmenter.stats),
                "closed": Counter(self.closed), "open_segments": self.segmenter.open_count}


SEGMENT_ARRAYS = ("information", "vector", "plot_count", "t_start", "t_end", "chi2", "dof")


def pack_segments(segments: list[SegmentInformation]) -> dict:
    """A share's window as one stacked array per field: it crosses the pipe as a few buffers,
    not three arrays and an object per segment (half the parent's memory at the end of a pass)."""
    return {name: np.array([getattr(s, name) for s in segments]) for name in SEGMENT_ARRAYS}


def unpack_segments(packed: dict) -> list[SegmentInformation]:
    """The segments of pack_segments, exactly (their arrays are views of the stacked ones)."""
    return [SegmentInformation(info, vec, count, float(a), float(b), float(chi2), int(dof))
            for info, vec, count, a, b, chi2, dof in zip(*(packed[name] for name in SEGMENT_ARRAYS))]


def combine(network: Network, settings: EstimatorSettings, shares: list[dict]) -> tuple[OnlineEstimator, dict]:
    """An estimator holding the shares' segments together (its window summed exactly), and the
    statistics of OnlineEstimator.statistics() for the whole stream."""
    est = OnlineEstimator(network, fixed_settings(settings))
    est.window.extend([seg for part in shares for seg in unpack_segments(part["segments"])])
    newest = max((p["newest_time"] for p in shares if p["newest_time"] is not None), default=None)
    est.newest_time = newest
    est.expire()
    est.window.resum()  # correctly rounded: independent of the shares' number and order
    # the estimator's own statistics(), over the shares' segmenters together and the front's counts
    est.segmenter = SimpleNamespace(stats=sum((p["segmenter"] for p in shares), Counter()),
                                    open_count=sum(p["open_segments"] for p in shares))
    est.rejected, est.accepted = Counter(shares[0]["rejected"]), shares[0]["accepted"]
    stats = est.statistics()
    est.closed = sum((p["closed"] for p in shares), Counter())
    return est, stats
