"""Straight-segment detection: cuts each aircraft's plot stream into straight uniform-motion legs.

Plots of all radars are associated by target_id. Per aircraft the stream is cut in two stages:

1. *Runs* (on arrival, vectorised across aircraft): a run closes when it stops being small
   (paper: relative range change |r − r_start|/r_start > ε, or a change of e1, e2 — i.e. of
   azimuth — > δ, per radar against that radar's first plot in the run), when it lasts longer
   than max_duration, or when no plot came for max_gap seconds.
2. *Segments* (when a run closes, vectorised over the run's plots): the run is split where the
   straight-line GLS (eq. 5, λ free) stops fitting. Per-plot normal equations are summed
   cumulatively, so every prefix [a, e) is fitted in one batched solve. Two χ² tests:
   - window test (window_significance): the χ² increment of the last manoeuvre_window seconds
     of plots; it reacts to a turn's onset within seconds. The segment then ends *before* that
     window, so the onset is not taken as straight;
   - segment test (significance): the χ² of the whole prefix, for slow curvature; the segment
     is the longest prefix passing it before the first failing window.
   The plot that breaks the fit is an *outlier* (dropped, counted) if its own χ² increment
   exceeds the outlier gate (χ²₂ quantile at 1 − outlier_gate) and the fit passes without it
   over the next outlier_lookahead plots. Otherwise a manoeuvre starts there: the good part
   before it is kept, and the next segment starts at the failing window (or plot).
   A segment about to be accepted has its first manoeuvre_window seconds tested against the
   rest (a turn's end) and trimmed if they do not fit.
   Pieces left inside a turn are short: they fail min_duration or the radar/plot count.

A segment counts only when at least min_radars radars have min_plots_per_radar plots in it and
it lasts min_duration. Duplicates (same target, radar, time) and plots older than their
aircraft's last processed plot are rejected and counted. Plots wait `reorder_window` seconds
(behind the newest plot seen) so that batches of different radars may interleave; they are
processed in steps of `release_step` seconds on a fixed time grid, so the same batch sequence
always gives the same segments (and so does any batching of the same plots, when none is late).

With more biases estimated than λ (model.BiasModel), the reference is the full θ_ref (b, g, τ
beside λ, from the running estimate): a run latches it and its plots are corrected by it
(range ρ − b − g·ρ, time t − τ, azimuth de-rotated by λ). A run's rows are built when it closes,
so it takes the reference of that moment (the paper's model keeps the one it opened with, as
before): a plot de-rotated by a λ_ref off by δλ has its range row short by r·δλ²/2, an
apparent range gain of δλ²/2 (1.4·10⁻⁵ for 0.3°, a σ of g), which the first segments carried. Once the reference holds a trusted
value of every bias (`settled`, from the estimator) the χ² tests are the paper's (λ free) on the
corrected plots, with the paper's power against manoeuvres. Until then they fit λ, b and τ per
segment (the τ column about a local velocity of each radar's own plots, a straight-line fit
over ±LOCAL_SPAN antenna turns), but not g, which a segment determines so poorly that, left
free, it absorbs heading changes; b and τ free cost power too (on turning traffic 9.8 % of
the accepted plots were flown in turns, against 2.8 % for the paper's tests). Measured on 40 aircraft over 25 min of 4 radars with
b, g, τ biases (λ known), accepted segments spanning two legs: g free 166 of 571; λ, b, τ
free 73 of 539; λ free, b, τ only corrected by the reference 13 of 191, but straight legs
were cut until the reference converged (σ 1.45× the true legs') and the legs that passed
with an uncorrected τ biased τ̂ by 8σ (selection by the test). The paper's model on
bias-free plots: 47 of 531. An accepted segment's information is rebuilt with the full
model about θ_ref and about leave-one-radar-out tracks (gls.linearised_normal_equations).

Modules: this one holds Segmenter (input, reordering, stage 1); segmenter_config the parameters
and ClosedSegment; split_batch and run_splitter stage 2; segment_rows the rows about θ_ref
(corrected plots, local velocities, build_information); run_store the open runs' plots;
chi2_threshold the tests' quantiles. Their names are re-exported here.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .chi2_threshold import _Chi2Threshold, gate_threshold
from .gls import MOTION, fit_chi2
from .model import BiasModel
from .network import Network
from .plots import PlotBatch
from .run_splitter import PREFIX, _RunSplitter  # noqa: F401 (re-exported: the segmenter's parts keep their old home)
from .run_store import _RunStore
from .segment_rows import LOCAL_SPAN, _corrected, _local_velocity, build_information  # noqa: F401
from .segmenter_config import ClosedSegment, SegmenterConfig
from .split_batch import _SplitBatch
from .validation import plot_faults

__all__ = ["LOCAL_SPAN", "REASONS", "ClosedSegment", "Segmenter", "SegmenterConfig", "build_information"]

TWO_PI = 2.0 * np.pi
REASONS = ("gap", "duration", "range_change", "direction_change")  # run-closing reasons, by priority
SPLIT_BATCH_PLOTS = 4096  # plots of closing runs split together (at most this plus one run): bounds memory


class Segmenter:
    """Online straight-segment detector over a stream of PlotBatch (see module docstring).

    add(plots, reference_bias=None) -> accepted ClosedSegments; flush() closes everything.
    reference_bias (M,) [rad]: plots of runs opened from now on are de-rotated by it (a run keeps
    the reference it opened with, so its normal equations stay consistent).
    stats (Counter): plots — plots (received), invalid (NaN/inf, range <= 0, bad radar index),
    duplicate, out_of_order, outlier, trimmed, used (in accepted segments); run closes — gap,
    duration, range_change, direction_change, flush; segments — manoeuvre (cut by a χ² test),
    accepted, too_short (too few radars/plots or shorter than min_duration).
    open_count: aircraft with an open run; pending_count: plots held for reordering.

    Per aircraft slot the state is kept in arrays; the plots of all open runs live in one
    _RunStore. Runs that close during one release step are split together (_split_runs).
    """

    def __init__(self, network: Network, config: SegmenterConfig | None = None,
                 model: BiasModel | None = None) -> None:
        self.network, self.config = network, config or SegmenterConfig()
        self.m = len(network)
        self.model = BiasModel(self.m) if model is None else model
        self.free_model = BiasModel(self.m, tuple(k for k in self.model.kinds if k != "range_gain"))
        self.settled = False  # the reference holds every bias: the tests fix them there (λ free only)
        self._use_test_model(self.free_model)
        self.reference = self._checked_reference(self.config.reference_bias)
        self.stats: Counter = Counter()
        self._pending: list[PlotBatch] = []
        self._newest, self._released = -np.inf, -np.inf
        self._slots: dict[str, int] = {}
        self._target_of: dict[int, str] = {}
        self._free: list[int] = []
        self._grow(64)
        self._store = _RunStore()
        self._next_run = 0
        self._closing: list[tuple[int, str, str, np.ndarray | None]] = []  # (run, target, reason, ref)
        self._threshold = _Chi2Threshold(self.config.significance)
        self._window_threshold = _Chi2Threshold(self.config.window_significance)
        self._gate = gate_threshold(self.config.outlier_gate)

    # ----------------------------------------------------------------------------- state
    def _grow(self, size: int) -> None:
        old = getattr(self, "_t_last", np.empty(0)).shape[0]

        def ext(name, fill, shape=(), dtype=float):
            arr = np.full((size,) + shape, fill, dtype=dtype)
            if old:
                arr[:old] = getattr(self, name)
            setattr(self, name, arr)
        ext("_t_last", -np.inf)
        ext("_t_start", np.nan)
        ext("_ref_range", np.nan, (self.m,))
        ext("_ref_azimuth", np.nan, (self.m,))
        ext("_t_radar", -np.inf, (self.m,))
        ext("_run", -1, dtype=np.int64)  # id of the slot's open run, -1: none
        self._run_ref = getattr(self, "_run_ref", {})  # slot -> reference its open run latched
        self._free.extend(range(size - 1, old - 1, -1))

    def _slot(self, target: str) -> int:
        s = self._slots.get(target)
        if s is None:
            if not self._free:
                self._grow(2 * self._t_last.shape[0])
            s = self._free.pop()
            self._slots[target] = s
            self._target_of[s] = target
        return s

    def _forget(self, s: int) -> None:
        del self._slots[self._target_of.pop(s)]
        self._t_last[s] = -np.inf
        self._t_radar[s] = -np.inf
        self._free.append(s)

    def _checked_reference(self, ref) -> np.ndarray | None:
        """None, or λ_ref (M,) for the paper's model, θ_ref (P,) otherwise (λ_ref expanded)."""
        if ref is None:
            return None
        ref = np.asarray(ref, dtype=float).reshape(-1)
        if ref.shape not in ((self.m,), (self.model.size,)) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference_bias must be {self.m} (λ) or {self.model.size} (θ) finite values")
        return ref if ref.shape == (self.model.size,) else self.model.expand(ref)

    def _use_test_model(self, model: BiasModel) -> None:
        self.test_model = model
        self.d = MOTION + model.size  # unknowns of the χ² tests' GLS

    @property
    def open_count(self) -> int:
        """Aircraft with an open (not yet closed) run."""
        return int(np.count_nonzero(self._run >= 0))

    @property
    def pending_count(self) -> int:
        """Plots held in the reorder window."""
        return int(sum(len(p) for p in self._pending))

    # ----------------------------------------------------------------------------- input
    def add(self, plots: PlotBatch, reference_bias=None, settled: bool | None = None,
            clock: float | None = None) -> list[ClosedSegment]:
        """Take a batch of plots (any radars and aircraft); returns the segments it closed.

        settled: the reference holds a trustworthy value of every bias (module docstring).
        clock [s]: the newest plot time of the whole stream, when this segmenter is fed only
        some aircraft of it (core.partition): releases then follow the stream, not the share."""
        if reference_bias is not None:
            self.reference = self._checked_reference(reference_bias)
        if settled is not None:
            self.settled = bool(settled)
        plots = self._valid(plots)
        if len(plots):
            self._pending.append(plots)
            self._newest = max(self._newest, float(plots.time.max()))
        if clock is not None:
            self._newest = max(self._newest, float(clock))
        step = self.config.release_step
        boundary = np.floor((self._newest - self.config.reorder_window) / step) * step
        if not boundary > self._released:
            return []
        self._release(boundary)
        return self._split_runs()

    def flush(self) -> list[ClosedSegment]:
        """Process every held plot and close every open run (end of a stream or log).

        The segmenter then starts afresh (aircraft forgotten, counters kept).
        """
        self._release(np.inf, idle=False)
        for s in sorted(np.flatnonzero(self._run >= 0), key=lambda s: self._target_of[s]):
            self._close(int(s), "flush")
        for s in list(self._target_of):
            self._forget(s)
        self._newest, self._released = -np.inf, -np.inf
        return self._split_runs()

    def _valid(self, plots: PlotBatch) -> PlotBatch:
        n = len(plots)
        self.stats["plots"] += n
        if n == 0:
            return plots
        faults = plot_faults(plots.time, np.asarray(plots.radar), plots.range, plots.azimuth, self.m)
        if faults:
            ok = ~np.logical_or.reduce(list(faults.values()))
            self.stats["invalid"] += int(n - ok.sum())
            plots = plots[ok]
        target = np.asarray(plots.target)
        return PlotBatch(np.asarray(plots.time, float), np.asarray(plots.radar, np.int64),
                         target if target.dtype.kind == "U" else target.astype(str),
                         np.asarray(plots.range, float), np.asarray(plots.azimuth, float))

    # ----------------------------------------------------------------------------- release
    def _release(self, boundary: float, idle: bool = True) -> None:
        """Process the held plots older than boundary [s]; close runs idle for max_gap."""
        self._released = boundary
        if self._pending:
            held = PlotBatch.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
            now = held.time < boundary
            self._pending = [held[~now]] if not now.all() else []
            plots = held[now]
            if len(plots):
                uniq, inverse = np.unique(plots.target, return_inverse=True)
                kept = self._limit_aircraft(plots, uniq)
                if kept is not plots:  # aircraft refused: their plots gone
                    plots = kept
                    uniq, inverse = np.unique(plots.target, return_inverse=True)
                slot = self._slots_of(uniq, inverse)
                order = np.lexsort((plots.radar, plots.time, slot))
                self._process(plots[order], slot[order])
        if idle:
            self._close_idle(boundary)

    def _limit_aircraft(self, plots: PlotBatch, uniq: np.ndarray) -> PlotBatch:
        """Keep at most max_aircraft aircraft: evict those heard longest ago (plot time) to make
        room for the new ones of this step; reject the plots of new ones beyond that.
        uniq: the sorted distinct targets of plots. Returns plots itself when none is rejected."""
        cap = self.config.max_aircraft
        if len(self._slots) + len(uniq) <= cap:  # the usual case: nothing to count
            return plots
        new = [t for t in uniq.tolist() if t not in self._slots]
        excess = len(self._slots) + len(new) - cap
        if excess <= 0:
            return plots
        seen = set(uniq.tolist())
        old = [s for s, t in self._target_of.items() if t not in seen]
        old.sort(key=lambda s: (self._t_last[s], self._target_of[s]))
        for s in old[:excess]:
            if self._run[s] >= 0:
                self._close(s, "evicted")
            else:
                self.stats["evicted"] += 1
            self._forget(s)
        room = cap - len(self._slots)
        if room >= len(new):
            return plots
        refused = np.isin(plots.target, np.array(new[room:], dtype=plots.target.dtype))
        self.stats["aircraft_limit"] += int(refused.sum())
        return plots[~refused]

    def _slots_of(self, uniq: np.ndarray, inverse: np.ndarray) -> np.ndarray:
        """Slot of each plot, from its targets' np.unique (uniq, inverse); new aircraft get one."""
        return np.array([self._slot(t) for t in uniq.tolist()], dtype=np.int64)[inverse.reshape(-1)]

    def _process(self, p: PlotBatch, slot: np.ndarray) -> None:
        """Plots sorted by (aircraft, time, radar): reject late ones, then cut runs in rounds.

        Each round appends every aircraft's plots up to its first run-breaking plot, closes
        those runs, and goes on with the breaking plots and what follows them.
        """
        keep = self._reject_late(p, slot)
        if not keep.all():
            p, slot = p[keep], slot[keep]
        while len(p):
            after, first, reason = self._breaks(p, slot)
            if not after.any():
                self._extend(p, slot)
                return
            self._extend(p[~after], slot[~after])
            for s, why in zip(slot[first].tolist(), reason.tolist()):
                if self._run[s] >= 0:
                    self._close(s, REASONS[why])
            p, slot = p[after], slot[after]

    def _reject_late(self, p: PlotBatch, slot: np.ndarray) -> np.ndarray:
        """Mask of plots to keep: drop duplicates and plots older than their aircraft's last one."""
        same = np.zeros(len(p), dtype=bool)
        same[1:] = (slot[1:] == slot[:-1]) & (p.radar[1:] == p.radar[:-1]) & (p.time[1:] == p.time[:-1])
        dup = same | (p.time == self._t_radar[slot, p.radar])
        late = ~dup & (p.time < self._t_last[slot])
        self.stats["duplicate"] += int(dup.sum())
        self.stats["out_of_order"] += int(late.sum())
        return ~(dup | late)

    def _breaks(self, p: PlotBatch, slot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each aircraft's run breaks (gap, max_duration, ε, δ).

        Returns after (N,) bool: the plot is at or after its aircraft's first breaking plot;
        first: indices of those breaking plots; reason: index into REASONS of each.
        """
        cfg, n = self.config, len(p)
        head = np.r_[True, slot[1:] != slot[:-1]]
        heads = np.flatnonzero(head)
        group = np.cumsum(head) - 1
        open_run = self._run[slot[heads]] >= 0
        t_start = np.where(open_run, self._t_start[slot[heads]], p.time[heads])[group]
        t_prev = np.where(open_run, self._t_last[slot[heads]], p.time[heads])
        prev = np.r_[0.0, p.time[:-1]]
        prev[heads] = t_prev
        r0, a0 = self._references(p, slot)
        flags = np.stack([p.time - prev > cfg.max_gap,
                          p.time - t_start > cfg.max_duration,
                          np.abs(p.range - r0) > cfg.epsilon * r0,
                          np.abs(np.mod(p.azimuth - a0 + np.pi, TWO_PI) - np.pi) > cfg.delta])
        bad = flags.any(axis=0)
        if not bad.any():
            return bad, np.empty(0, np.int64), np.empty(0, np.int64)
        first_bad = np.minimum.reduceat(np.where(bad, np.arange(n), n), heads)
        after = np.arange(n) >= first_bad[group]
        first = first_bad[first_bad < n]
        return after, first, np.argmax(flags[:, first], axis=0)

    def _references(self, p: PlotBatch, slot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Range and azimuth of each plot's radar at the start of its run (its first plot there)."""
        r0 = self._ref_range[slot, p.radar]
        a0 = self._ref_azimuth[slot, p.radar]
        unset = np.isnan(r0)
        if unset.any():
            _, first, inverse = np.unique(slot * self.m + p.radar, return_index=True, return_inverse=True)
            r0 = np.where(unset, p.range[first][inverse], r0)
            a0 = np.where(unset, p.azimuth[first][inverse], a0)
        return r0, a0

    def _extend(self, p: PlotBatch, slot: np.ndarray) -> None:
        """Append plots (sorted by aircraft, time) to their aircraft's runs; update the run state."""
        if not len(p):
            return
        bounds = np.flatnonzero(np.r_[True, slot[1:] != slot[:-1], True])
        heads = bounds[:-1]
        fresh = self._run[slot[heads]] < 0
        if fresh.any():  # open runs: ids, start time, the reference they latch
            new = slot[heads[fresh]]
            self._run[new] = self._next_run + np.arange(new.size)
            self._next_run += int(new.size)
            self._t_start[new] = p.time[heads[fresh]]
            for s in new.tolist():
                self._run_ref[s] = self.reference
        self._store.append(p, self._run[slot])
        key = slot * self.m + p.radar
        _, first = np.unique(key, return_index=True)
        unset = np.isnan(self._ref_range[slot[first], p.radar[first]])
        f = first[unset]
        self._ref_range[slot[f], p.radar[f]] = p.range[f]
        self._ref_azimuth[slot[f], p.radar[f]] = p.azimuth[f]
        last = bounds[1:] - 1
        self._t_last[slot[last]] = p.time[last]
        np.maximum.at(self._t_radar, (slot, p.radar), p.time)

    def _close_idle(self, boundary: float) -> None:
        """Close runs silent for max_gap before the processed boundary; forget those aircraft."""
        limit = boundary - self.config.max_gap
        silent = self._t_last < limit
        idle = sorted(np.flatnonzero(silent & (self._run >= 0)).tolist(), key=lambda s: self._target_of[s])
        for s in idle:
            self._close(s, "gap")
        for s in np.flatnonzero(silent).tolist():
            if s in self._target_of:
                self._forget(s)

    # ----------------------------------------------------------------------------- segments
    def _close(self, s: int, reason: str) -> None:
        """End slot s's run; it is split with the other runs closed in this step (_split_runs)."""
        ref = self._run_ref.pop(s, None)
        if not self.model.is_paper:  # the newest reference: the rows are built only now (see module doc)
            ref = self.reference
        self._closing.append((int(self._run[s]), self._target_of[s], reason, ref))
        self._run[s] = -1
        self._ref_range[s] = np.nan
        self._ref_azimuth[s] = np.nan
        self.stats[reason] += 1

    def _split_runs(self) -> list[ClosedSegment]:
        """Split every run closed since the last call into straight segments, all runs together."""
        if not self._closing:
            return []
        self._use_test_model(BiasModel(self.m) if self.settled or self.model.is_paper else self.free_model)
        closing, self._closing = self._closing, []
        cols, bounds = self._store.take([c[0] for c in closing])
        # consecutive runs in batches of about SPLIT_BATCH_PLOTS plots: a batch's arrays are
        # ~10 kB per plot with every kind, and a flush (or a whole fleet's max_duration) closes all
        cut = np.flatnonzero(np.diff(bounds[:-1] // SPLIT_BATCH_PLOTS)) + 1
        out: list[ClosedSegment] = []
        for lo, hi in zip([0, *cut.tolist()], [*cut.tolist(), len(closing)]):
            a, b = int(bounds[lo]), int(bounds[hi])
            part = {k: v[a:b] for k, v in cols.items()}
            out += _SplitBatch(self, closing[lo:hi], part, bounds[lo:hi + 1] - a).segments()
        return out

    def rebuild(self, closed: list[ClosedSegment], reference) -> list[ClosedSegment]:
        """The closed segments (of this segmenter, with sources) rebuilt about θ_ref (P,)."""
        ref = self._checked_reference(reference)
        if not closed or self.model.is_paper or ref is None:
            return closed
        infos = build_information(self.network, self.model, [c.source for c in closed],
                                  np.repeat(ref[None], len(closed), axis=0))
        return [ClosedSegment(c.target_id, info, c.reason, c.source, ref) for c, info in zip(closed, infos)]

    def _fits(self, sums: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """χ² (k,), dof (k,) and χ²-test outcome (k,) of k plot sets given as packed sums (k, K)."""
        d = self.d
        dd = d * d
        chi2, dof = fit_chi2(sums[:, :dd].reshape(-1, d, d), sums[:, dd:dd + d], sums[:, dd + d],
                             sums[:, dd + d + 1:], None if self.test_model.is_paper else self.test_model,
                             self.config.min_plots_per_radar)
        return chi2, dof, (dof <= 0) | (chi2 <= self._threshold(dof))

    def _window_ok(self, increment: np.ndarray, dof: np.ndarray) -> np.ndarray:
        """χ² increment of a window of plots (dof = its dof increase) passes window_significance."""
        return (dof <= 0) | (increment <= self._window_threshold(dof))
