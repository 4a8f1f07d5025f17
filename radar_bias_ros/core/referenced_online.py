"""The online estimator with reference reports (ADS-B): OnlineEstimator plus referenced segments.

Plots of an aircraft that has sent reference reports within the last `max_gap` seconds are held
for its referenced segments (core.referenced); every other plot goes through the plot segmenter
as before, so each plot is used once. Legs of an aircraft's reference track are final when a
later leg has started (or its reports stopped for max_gap) and the plots up to the leg's end
have had `hold` seconds to arrive; the leg's plots and reports then become one segment in the
same sliding window. Everything is driven by message time (plots and reports), never the wall
clock, so a replay gives what the live run gave.

Per aircraft the referenced segments in the window are also kept apart, for the consistency
test of core.referenced (an aircraft whose reference positions are steadily wrong is set aside:
its segments leave the solution, its reports are counted ``reference_inconsistent``).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .gls import SegmentInformation
from .information import BiasSolution, solve_information
from .network import Network
from .plots import PlotBatch
from .reference import ReferenceBatch, SourceHealth, validate_references
from .referenced import LegFinder, ReferenceLegSettings, inconsistent_targets, referenced_segment
from .estimator import EstimatorSettings, OnlineEstimator, trusted_vector
from .segmenter_config import ClosedSegment


class ReferencedEstimator(OnlineEstimator):
    """OnlineEstimator that also takes reference reports: add_references(_columns)().

    add(), flush() and add_references() return every segment that entered the window in the
    call, in the order it entered: the plot segmenter's, then the referenced ones (ClosedSegment
    with reason "referenced"), so a caller publishes or writes an estimate after each call that
    returned any."""

    def __init__(self, network: Network, settings: EstimatorSettings | None = None, reference_ids=("ADSB",),
                 legs: ReferenceLegSettings | None = None, hold: float = 15.0) -> None:
        super().__init__(network, settings)
        self.model = self.window.model
        self.reference_ids = list(reference_ids)
        self.legs = legs or ReferenceLegSettings()
        self.hold = float(hold)
        self.health = SourceHealth(self.reference_ids)
        self.reference_counts: Counter = Counter()
        self._refs: dict[str, ReferenceBatch] = {}
        self._plots: dict[str, PlotBatch] = {}
        self._last_report: dict[str, float] = {}
        self._finders: dict[str, LegFinder] = {}  # per aircraft: the leg search over its held reports
        self._by_target: dict[str, list[SegmentInformation]] = {}
        self.set_aside: dict[str, float] = {}
        self.newest_reference: float | None = None

    # -- input ------------------------------------------------------------------------------
    def add_reference_columns(self, time, source_id, target, x, y, sigma) -> list[ClosedSegment]:
        """Reports as columns (interfaces.md ReferencePlot fields); bad ones counted by reason."""
        batch, rejected = validate_references(self.reference_ids, time, source_id, target, x, y, sigma)
        self.reference_counts.update(rejected)
        return self.add_references(batch)

    def add_references(self, batch: ReferenceBatch) -> list[ClosedSegment]:
        """Validated reports; returns the referenced segments that entered the window."""
        if len(batch):
            self.reference_counts["received"] += len(batch)
            newest = float(np.max(batch.time))
            self.newest_reference = newest if self.newest_reference is None else max(self.newest_reference, newest)
            order = np.argsort(batch.target, kind="stable")
            targets, starts = np.unique(batch.target[order], return_index=True)
            for tid, idx in zip(targets.tolist(), np.split(order, starts[1:])):
                part = batch[idx]
                held = self._refs.get(tid)
                if held is not None and float(part.time.min()) < float(held.time[-1]):
                    self._finders.pop(tid, None)  # a late report: search this aircraft's legs again
                merged = part if held is None else ReferenceBatch.concatenate([held, part])
                self._refs[tid] = merged[np.argsort(merged.time, kind="stable")]
                self._last_report[tid] = max(self._last_report.get(tid, -np.inf), float(part.time.max()))
        return self._release()

    def add(self, plots: PlotBatch) -> list[ClosedSegment]:
        """Plots: those of aircraft with recent reports are held for their legs, the rest go on.
        Returns the segments closed by the plots, then the referenced ones they made final."""
        if len(plots) and self._last_report:
            recent = np.array([tid for tid, t in self._last_report.items()
                               if self.newest_reference is None or t >= self.newest_reference - self.legs.max_gap])
            mine = np.isin(plots.target, recent) if len(recent) else np.zeros(len(plots), bool)
            if mine.any():
                self._hold_plots(plots[mine])
                plots = plots[~mine]
        closed = super().add(plots)
        return closed + self._release()

    def _hold_plots(self, plots: PlotBatch) -> None:
        self.accepted += len(plots)
        newest = float(np.max(plots.time))
        self.newest_time = newest if self.newest_time is None else max(self.newest_time, newest)
        np.maximum.at(self.last_plot_time, plots.radar, plots.time)
        order = np.argsort(plots.target, kind="stable")
        targets, starts = np.unique(plots.target[order], return_index=True)
        for tid, idx in zip(targets.tolist(), np.split(order, starts[1:])):
            part = plots[idx]
            held = self._plots.get(tid)
            self._plots[tid] = part if held is None else PlotBatch.concatenate([held, part])

    def flush(self) -> list[ClosedSegment]:
        """End of a log: every leg is final. Returns the closed segments, then the referenced ones."""
        closed = super().flush()
        return closed + self._release(final=True)

    # -- legs -------------------------------------------------------------------------------
    def _release(self, final: bool = False) -> list[ClosedSegment]:
        """Let the final legs into the window; the segments they gave, in the order they entered."""
        out: list[ClosedSegment] = []
        plot_time = -np.inf if self.newest_time is None else self.newest_time
        ref_time = -np.inf if self.newest_reference is None else self.newest_reference
        for tid in list(self._refs):
            refs = self._refs[tid]
            finder = self._finders.setdefault(tid, LegFinder(self.legs))
            stopped = ref_time - float(refs.time[-1]) > self.legs.max_gap
            legs = finder.run(refs, final=final or stopped)
            done = [leg for leg in legs if final or leg.t_last <= plot_time - self.hold]
            if not done:
                if (stopped or final) and not legs:
                    self._consume(tid, refs, len(refs), [], finder.rejected)
                elif not legs and finder.leg and finder.leg[0] > 0:
                    # reports before the open leg belong to no leg (a turn): forget them now, so an
                    # aircraft that keeps turning does not pile up reports
                    self._consume(tid, refs, finder.leg[0], [], finder.rejected)
                continue
            for leg in done:
                out.append(ClosedSegment(tid, self._segment(tid, leg, refs), "referenced"))
            # the next pass starts where the next leg starts, so it finds the same legs again
            if len(done) < len(legs):
                end = int(legs[len(done)].index[0])
            elif final or stopped:
                end = len(refs)
            else:
                end = finder.leg[0] if finder.leg else finder.i
            self._consume(tid, refs, end, done, finder.rejected)
        if out:
            self._changed()
        return out

    def _segment(self, tid: str, leg, refs: ReferenceBatch) -> SegmentInformation:
        plots = self._plots.get(tid, PlotBatch.empty())
        inside = (plots.time >= leg.t_first) & (plots.time <= leg.t_last)
        m = len(self.network)
        ref, ref_sd = None, None
        if self.settings.derotate:  # the window's λ̂ and how well it knows it
            sol = self.solve()
            ref = np.where(sol.observable, np.nan_to_num(sol.azimuth_bias), self.reference[:m])
            ref_sd = np.where(sol.observable, np.sqrt(np.abs(np.diag(sol.covariance))), np.inf)
        seg = referenced_segment(self.network, self.model, leg, refs, plots[inside], ref, ref_sd,
                                 counts=self.reference_counts)
        self.window.add(seg)
        self._by_target.setdefault(tid, []).append(seg)
        self.closed["referenced"] += 1
        self.reference_counts["used"] += len(leg.index)
        return seg

    def _consume(self, tid: str, refs: ReferenceBatch, end: int, legs, rejected: list[int]) -> None:
        """Forget reports [0, end) of an aircraft (and its plots before the last), recording outcomes."""
        used = np.zeros(len(refs), bool)
        for leg in legs:
            used[leg.index] = True
        gated = np.zeros(len(refs), bool)
        gated[[j for j in rejected if j < end]] = True
        self.reference_counts["reference_gate"] += int(gated.sum())
        self.reference_counts["unused"] += int(end - used[:end].sum() - gated[:end].sum())
        judged = used[:end] | gated[:end]
        self.health.record(refs.source[:end][judged], used[:end][judged])
        self._finders.pop(tid, None)  # indices shift: the next pass starts afresh at `end`
        if end >= len(refs):
            del self._refs[tid]
        else:
            self._refs[tid] = refs[np.arange(end, len(refs))]
        plots = self._plots.get(tid)
        if plots is not None:
            # an aircraft whose reports are all used up keeps no plots (it is the plot segmenter's
            # again once its reports are max_gap old); plots outside every leg are counted
            cut = float(refs.time[end - 1]) if end and tid in self._refs else np.inf
            keep = plots.time > cut
            inside = np.zeros(len(plots), bool)
            for leg in legs:
                inside |= (plots.time >= leg.t_first) & (plots.time <= leg.t_last)
            self.reference_counts["plots_outside_legs"] += int(np.count_nonzero(~keep & ~inside))
            if keep.any():
                self._plots[tid] = plots[keep]
            else:
                del self._plots[tid]

    # -- window -----------------------------------------------------------------------------
    def _changed(self) -> None:
        self.expire()
        horizon = -np.inf if self.newest_time is None else self.newest_time - self.window.length
        for tid in list(self._by_target):
            kept = [s for s in self._by_target[tid] if s.t_end >= horizon]
            if kept:
                self._by_target[tid] = kept
            else:
                del self._by_target[tid]
        per_target = {t: (sum(s.information for s in v), sum(s.vector for s in v)) for t, v in self._by_target.items()}
        self.set_aside = inconsistent_targets(per_target, self.legs.consistency)
        self._solution = None
        if self.settings.derotate:
            theta = trusted_vector(self.solve(), self.model, self.network)
            self.reference = np.where(np.isfinite(theta), theta, self.reference)

    def solve(self) -> BiasSolution:
        if self._solution is None:
            if not self.set_aside:
                self._solution = self.window.solve()
            else:
                aside = [s for t in self.set_aside for s in self._by_target.get(t, [])]
                info = self.window.information - sum(s.information for s in aside)
                vec = self.window.vector - sum(s.vector for s in aside)
                plots = self.window.plot_count - int(sum(s.plot_count.sum() for s in aside))
                self._solution = solve_information(info, vec, self.network.radar_ids,
                                                   self.window.segment_count - len(aside), plots,
                                                   self.model.kinds, self.window.time_bias_prior)
        return self._solution

    def statistics(self) -> dict:
        stats = super().statistics()
        stats["segments"]["referenced"] = self.closed["referenced"]  # led by reference reports
        counts = Counter(self.reference_counts)
        if self.set_aside:
            counts["reference_inconsistent"] = sum(1 for _ in self.set_aside)
        stats["references"] = counts
        stats["failing_sources"] = self.health.failing()
        stats["set_aside"] = dict(self.set_aside)
        return stats
