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
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from . import kernels
from .geometry import unit_vectors
from .gls import (MOTION, SegmentInformation, eliminate_batch, fit_chi2,
                  linearised_normal_equations, normal_equations_batch)
from .model import BiasModel
from .network import Network
from .plots import PlotBatch

TWO_PI = 2.0 * np.pi
REASONS = ("gap", "duration", "range_change", "direction_change")  # run-closing reasons, by priority
LOCAL_SPAN = 3.0  # antenna turns either side of a plot in its local velocity (τ column of the χ² tests)


@dataclass
class SegmenterConfig:
    """Parameters of the straight-segment detector (defaults suit en-route traffic, σφ ≈ 0.08°).

    epsilon: largest relative range change |r − r_start|/r_start within a segment (paper's ε).
    delta: largest change of the direction e1/e2 (= of azimuth) within a segment [rad] (paper's δ).
    max_gap: a silence this long [s] (no plot of the aircraft from any radar) ends a segment.
    max_duration: longest segment [s].
    min_plots_per_radar, min_radars: a segment counts when min_radars radars each have at least
        min_plots_per_radar plots in it.
    min_duration: a segment counts only when it lasts at least this long [s]; pieces left
        between manoeuvre cuts inside turns are short, straight legs are long.
    significance: false-alarm probability of the χ² test of a segment's straight-line fit.
    manoeuvre_window, window_significance: the χ² increment of the last manoeuvre_window [s] of
        plots is tested at window_significance on every new plot; a failing window ends the
        segment before it (a turn's onset is not taken as straight), and a failing leading
        window is trimmed off (a turn's end).
    outlier_gate: false-alarm probability of the gate on a single plot's χ² increment (2 dof);
        a plot failing it is a gross error when the plots after it fit without it.
    outlier_lookahead: how many following plots must fit for a failing plot to be an outlier.
    reorder_window: plots are held this long [s] behind the newest plot seen, so interleaved
        batches of different radars are put in time order; later arrivals are out of order.
    release_step: held plots are processed in steps of this length [s] (fixed time grid).
    max_aircraft: most aircraft followed at once (memory bound): a new aircraft beyond it evicts
        the one heard longest ago (its run closes, reason "evicted"); when one step brings more
        new aircraft than that, the plots of the excess are rejected ("aircraft_limit").
    reference_bias: (M,) λ_ref [rad] the plots are de-rotated by (None: 0), or the full θ_ref (P,)
        of the bias model (model.BiasModel order); add() may update it.
    """

    epsilon: float = 0.3
    delta: float = 0.3
    max_gap: float = 30.0
    max_duration: float = 300.0
    min_plots_per_radar: int = 5
    min_radars: int = 2
    min_duration: float = 30.0
    significance: float = 0.01
    manoeuvre_window: float = 12.0
    window_significance: float = 1e-3
    outlier_gate: float = 1e-4
    outlier_lookahead: int = 3
    reorder_window: float = 15.0
    release_step: float = 5.0
    max_aircraft: int = 10000
    reference_bias: np.ndarray | None = None

    def __post_init__(self) -> None:
        positive = ("epsilon", "delta", "max_gap", "max_duration", "release_step")
        for name in positive:
            if not (float(getattr(self, name)) > 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"segmenter {name} must be a positive number, got {getattr(self, name)}")
        for name in ("reorder_window", "min_duration"):
            if not (float(getattr(self, name)) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"segmenter {name} must be >= 0, got {getattr(self, name)}")
        if not (float(self.manoeuvre_window) > 0 and np.isfinite(self.manoeuvre_window)):
            raise ValueError(f"segmenter manoeuvre_window must be a positive number, got {self.manoeuvre_window}")
        for name in ("significance", "window_significance", "outlier_gate"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"segmenter {name} must be in (0, 1), got {getattr(self, name)}")
        if not 1 <= self.max_aircraft <= 10_000_000:
            raise ValueError(f"segmenter max_aircraft must be in [1, 1e7], got {self.max_aircraft}")
        if self.min_plots_per_radar < 1 or self.min_radars < 1 or self.outlier_lookahead < 1:
            raise ValueError("segmenter min_plots_per_radar, min_radars, outlier_lookahead must be >= 1")


@dataclass
class ClosedSegment:
    """An accepted straight segment of one aircraft: its bias information and why it closed.

    source: with more kinds than λ, its plots as measured (time, radar, range, azimuth columns),
    so that it can be rebuilt about another reference (Segmenter.rebuild), and reference: the
    θ_ref (P,) it was built about; None for λ only.
    """

    target_id: str
    information: SegmentInformation
    reason: str
    source: dict | None = None
    reference: np.ndarray | None = None


class _Chi2Threshold:
    """χ²_dof quantile at 1 − α for integer dof (scalar or array), tabulated."""

    def __init__(self, alpha: float) -> None:
        self.alpha, self.table = alpha, np.zeros(1)

    def __call__(self, dof: np.ndarray) -> np.ndarray:
        dof = np.maximum(dof, 0)
        top = int(dof.max()) if dof.size else 0
        if top >= len(self.table):
            self.table = chdtri(np.maximum(np.arange(max(2 * top, 256)), 1), self.alpha)
        return self.table[dof]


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
        self._gate = float(chdtri(2, self.config.outlier_gate))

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
        radar = np.asarray(plots.radar)
        with np.errstate(invalid="ignore"):
            ok = (np.isfinite(plots.time) & np.isfinite(plots.range) & np.isfinite(plots.azimuth)
                  & (plots.range > 0) & (radar >= 0) & (radar < self.m))
        if not ok.all():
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
                plots = self._limit_aircraft(plots)
                slot = self._slots_of(plots.target)
                order = np.lexsort((plots.radar, plots.time, slot))
                self._process(plots[order], slot[order])
        if idle:
            self._close_idle(boundary)

    def _limit_aircraft(self, plots: PlotBatch) -> PlotBatch:
        """Keep at most max_aircraft aircraft: evict those heard longest ago (plot time) to make
        room for the new ones of this step; reject the plots of new ones beyond that."""
        cap = self.config.max_aircraft
        uniq = np.unique(plots.target)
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

    def _slots_of(self, targets: np.ndarray) -> np.ndarray:
        uniq, inverse = np.unique(targets, return_inverse=True)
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
        return _SplitBatch(self, closing, *self._store.take([c[0] for c in closing])).segments()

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


class _RunStore:
    """The plots of all open runs in growing column arrays, each tagged with its run id.

    A run's plots are appended in time order; take() removes closed runs and returns their plots.
    """

    def __init__(self, capacity: int = 4096) -> None:
        self.size = 0
        self.cols = {"time": np.empty(capacity), "radar": np.empty(capacity, np.int64),
                     "range": np.empty(capacity), "azimuth": np.empty(capacity),
                     "run": np.empty(capacity, np.int64)}

    def append(self, p: PlotBatch, run: np.ndarray) -> None:
        n = len(p)
        if self.size + n > len(self.cols["run"]):
            cap = max(2 * len(self.cols["run"]), self.size + n)
            for name, col in self.cols.items():
                grown = np.empty(cap, dtype=col.dtype)
                grown[:self.size] = col[:self.size]
                self.cols[name] = grown
        a, b = self.size, self.size + n
        c = self.cols
        c["time"][a:b], c["radar"][a:b], c["range"][a:b], c["azimuth"][a:b] = p.time, p.radar, p.range, p.azimuth
        c["run"][a:b] = run
        self.size = b

    def take(self, runs: list[int]) -> tuple[dict, np.ndarray]:
        """Remove the plots of runs (ids) from the store; returns their columns, run after run in
        the order given (each in time order), and the run bounds (len(runs) + 1,)."""
        ids = np.asarray(runs, dtype=np.int64)
        live = self.cols["run"][:self.size]
        lo = min(int(live.min()), int(ids.min()))
        where = np.full(max(int(live.max()), int(ids.max())) - lo + 1, -1, dtype=np.int64)
        where[ids - lo] = np.arange(ids.size)
        pos = where[live - lo]
        taken = pos >= 0
        sel = np.flatnonzero(taken)
        order = sel[np.argsort(pos[sel], kind="stable")]
        out = {name: col[:self.size][order] for name, col in self.cols.items() if name != "run"}
        bounds = np.concatenate(([0], np.cumsum(np.bincount(pos[sel], minlength=ids.size))))
        rest = ~taken
        n = int(rest.sum())
        for col in self.cols.values():
            col[:n] = col[:self.size][rest]
        self.size = n
        return out, bounds


PREFIX = "prefix"  # a splitter's request for the fits of the prefixes [a, lo) .. [a, hi] (see _SplitBatch)


class _SplitBatch:
    """The runs closed in one release step, split into straight segments together.

    Per-plot normal equations (gls.normal_equations_batch, all runs in one call, each about its
    own t0 = first plot time and its own reference) are packed in rows
    [Λ_i (D·D) | b_i (D) | zᵀWz_i | plot count (M)], D = 4 + M, K columns, and summed cumulatively
    per run, so the fit of any [a, e) of run r is cum[e] − cum[a]. Each run's _RunSplitter.split()
    is a generator yielding lists of requests, each (PREFIX, a, lo, hi) — the fits of the prefixes
    ending at lo..hi, answered with the index of the first failing window (or -1) while the fits
    land in the buffers chi, dof, ok (plot i of a run holds the fit of [a, a + 1 + i)) — or an
    array of packed sums (k, K), answered with their (χ², dof, test outcome). One fit_chi2 call
    per round serves every run's requests; the window tests of the prefixes run vectorised.
    """

    def __init__(self, seg: Segmenter, closing: list, cols: dict, bounds: np.ndarray) -> None:
        self.seg, m = seg, seg.m
        lengths = np.diff(bounds)
        n, runs = int(bounds[-1]), len(closing)
        refs = [c[3] for c in closing]
        ref = None  # per plot: λ_ref (N, M), or θ_ref (N, P)
        if any(r is not None for r in refs):
            size = m if seg.model.is_paper else seg.model.size
            ref = np.repeat(np.stack([np.zeros(size) if r is None else r for r in refs]), lengths, axis=0)
        self.raw = cols
        self.cols, self.ref = _corrected(seg.model, cols, ref), ref
        self.t0 = t0 = np.repeat(self.cols["time"][bounds[:-1]], lengths)
        lam_ref = None if ref is None else ref[:, :m]
        c = self.cols
        tm = seg.test_model
        velocity = _local_velocity(seg.network, c, bounds, lam_ref)[:, None, :] if tm.has("time_bias") else None
        info, vec, wsq = normal_equations_batch(seg.network, c["time"][:, None], c["radar"][:, None],
                                                c["range"][:, None], c["azimuth"][:, None], t0[:, None], lam_ref,
                                                None if tm.is_paper else tm, velocity)
        self.parts = np.concatenate([info.reshape(n, -1), vec, wsq[:, None], np.eye(m)[cols["radar"]]], axis=1)
        self.offset = bounds[:-1]  # run r's plots (parts, buffers) start here ...
        self.base = self.offset + np.arange(runs)  # ... and its cumulative sums (with a leading 0 row) here
        self.cum = kernels.run_cumsums(self.parts, bounds) if kernels.ENABLED else \
            np.zeros((n + runs, self.parts.shape[1]))
        self.window_start = np.zeros(n, dtype=np.int64)  # per plot, run-local: the window ending there starts here
        self.chi, self.dof, self.ok = np.zeros(n), np.zeros(n, np.int64), np.zeros(n, bool)
        self.splitters = []
        for r, ((_, target, reason, ref_r), a, b) in enumerate(zip(closing, bounds[:-1].tolist(),
                                                                  bounds[1:].tolist())):
            if not kernels.ENABLED:
                c = int(self.base[r])
                np.cumsum(self.parts[a:b], axis=0, out=self.cum[c + 1:c + 1 + b - a])
            t = cols["time"][a:b]
            self.window_start[a:b] = np.searchsorted(t, t - seg.config.manoeuvre_window, side="left")
            self.splitters.append(_RunSplitter(self, r, target, reason, ref_r, t))

    def segments(self) -> list[ClosedSegment]:
        """Run every splitter to its end; ClosedSegments of the accepted pieces, in closing order."""
        active = []
        for sp in self.splitters:
            gen = sp.split()
            try:
                active.append((gen, sp, next(gen)))
            except StopIteration:
                pass
        while active:
            answers = self._answer([(sp, req) for _, sp, reqs in active for req in reqs])
            running, o = [], 0
            for gen, sp, reqs in active:
                try:
                    running.append((gen, sp, gen.send(answers[o:o + len(reqs)])))
                except StopIteration:
                    pass
                o += len(reqs)
            active = running
        return self._eliminate()

    def _answer(self, active: list) -> list:
        """Fit every request of one round at once (see class docstring)."""
        prefix = [(sp.run, req[1], req[2], req[3]) for sp, req in active if req.__class__ is tuple]
        sums = [req for _, req in active if req.__class__ is not tuple]
        if prefix:
            run, a, lo, hi = np.array(prefix, dtype=np.int64).T
            count = hi - lo + 1
            start = count.cumsum() - count
            row = np.repeat(np.arange(len(prefix)), count)
            a_row = a[row]
            end = (lo - start)[row] + np.arange(len(row))  # prefix [a, end) of each row
            cum = self.cum
            if kernels.ENABLED:
                sums[:0] = [kernels.prefix_sums(cum, self.base[run], lo, hi, a)]
            else:
                sums[:0] = [cum[c + x:c + y + 1] - cum[c + z] for c, x, y, z in
                            zip(self.base[run].tolist(), lo.tolist(), hi.tolist(), a.tolist())]
        chi2, dof, ok = self.seg._fits(sums[0] if len(sums) == 1 else np.concatenate(sums))
        o = 0
        if prefix:
            n = len(row)
            first = np.minimum.reduceat(self._window_failures(run[row], a_row, end, chi2[:n], dof[:n], ok[:n]),
                                        start)
            bad = np.where(first < n, first - start + lo - a - 1, -1).tolist()
            o = n
        answers, i = [], 0
        for _, req in active:
            if req.__class__ is tuple:
                answers.append(bad[i])
                i += 1
            else:
                k = len(req)
                answers.append((chi2[o:o + k], dof[o:o + k], ok[o:o + k]))
                o += k
        return answers

    def _window_failures(self, run, a, end, chi2, dof, ok) -> np.ndarray:
        """Store the prefix fits in the buffers; per row its index where its window test fails,
        len(rows) where it passes. The window ending at e holds plots [w, e); its χ² increment is
        tested against the fit of [a, w) when that one is determined (dof > 0)."""
        off = self.offset[run]
        at = off + end - a - 1
        self.chi[at], self.dof[at], self.ok[at] = chi2, dof, ok
        w = self.window_start[off + end - 1]
        base = off + np.maximum(w - a - 1, 0)  # buffer index of the fit of [a, w)
        valid = (w > a) & (self.dof[base] > 0)
        fail = valid & ~self.seg._window_ok(chi2 - self.chi[base], dof - self.dof[base])
        n = len(end)
        return np.where(fail, np.arange(n), n)

    def _eliminate(self) -> list[ClosedSegment]:
        """ClosedSegments of the accepted pieces, motion eliminated in one batch (gls.eliminate_batch)."""
        pieces = [(sp, piece) for sp in self.splitters for piece in sp.pieces]
        if not pieces:
            return []
        model = self.seg.model
        ref = np.stack([sp.reference for sp, _ in pieces])
        if not model.is_paper:
            sources = []
            for sp, piece in pieces:
                a, b = piece[5], piece[0]
                idx = int(self.offset[sp.run]) + np.flatnonzero(sp.keep[a:b]) + a
                sources.append({k: v[idx] for k, v in self.raw.items()})
            infos = build_information(self.seg.network, model, sources, ref)
            return [ClosedSegment(sp.target, info, piece[1], src, sp.reference)
                    for (sp, piece), info, src in zip(pieces, infos, sources)]
        d = self.seg.d
        dd = d * d
        sums = np.stack([piece[2] for _, piece in pieces])
        counts = np.rint(sums[:, dd + d + 1:]).astype(np.int64)
        infos = eliminate_batch(sums[:, :dd].reshape(-1, d, d), sums[:, dd:dd + d], sums[:, dd + d], counts,
                                np.array([p[3] for _, p in pieces]), np.array([p[4] for _, p in pieces]), ref)
        return [ClosedSegment(sp.target, info, piece[1]) for (sp, piece), info in zip(pieces, infos)]


def build_information(network: Network, model: BiasModel, sources: list[dict], reference: np.ndarray
                      ) -> list[SegmentInformation]:
    """SegmentInformation of straight segments given by their plots as measured (sources: dicts of
    time, radar, range, azimuth columns) about the references θ_ref (S, P): plots corrected by
    them (_corrected), each segment about its first plot's time, the g and τ columns about
    leave-one-radar-out tracks (gls.linearised_normal_equations), motion eliminated in one batch."""
    m = len(network)
    lengths = np.array([len(src["time"]) for src in sources])
    seg = np.repeat(np.arange(len(sources)), lengths)
    cols = {k: np.concatenate([src[k] for src in sources]) for k in ("time", "radar", "range", "azimuth")}
    ref = np.asarray(reference, dtype=float)[seg]
    c = _corrected(model, cols, ref)
    first = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    t0 = np.repeat(np.minimum.reduceat(c["time"], first), lengths)
    info, vec, wsq = linearised_normal_equations(network, model, c["time"], c["radar"], c["range"], c["azimuth"],
                                                 t0, ref[:, :m], seg, summed=len(sources))
    counts = np.stack([np.bincount(src["radar"], minlength=m) for src in sources])
    t_min = np.array([float(src["time"].min()) for src in sources])
    t_max = np.array([float(src["time"].max()) for src in sources])
    return eliminate_batch(info, vec, wsq, counts, t_min, t_max, np.asarray(reference, dtype=float), model)


def _local_velocity(network: Network, cols: dict, bounds: np.ndarray, ref: np.ndarray | None) -> np.ndarray:
    """(N, 2) [m/s] velocity of each plot from a straight-line fit of its own radar's plots of the
    same run within ±LOCAL_SPAN antenna turns (the τ column of the χ² tests: independent of the
    other radars' biases, and it follows turns). Plots are placed de-rotated by the reference."""
    n = len(cols["time"])
    run = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    radar = cols["radar"]
    az = cols["azimuth"] - (0.0 if ref is None else np.take_along_axis(ref, radar[:, None], axis=1)[:, 0])
    pos = network.sites[radar] + cols["range"][:, None] * unit_vectors(az)[0]
    order = np.lexsort((cols["time"], radar, run))
    group = (run * len(network) + radar)[order]
    t = cols["time"][order]
    t = t - t[np.r_[0, np.flatnonzero(np.diff(group)) + 1][np.cumsum(np.r_[True, np.diff(group) != 0]) - 1]]
    half = LOCAL_SPAN * network.rotation_period[radar[order]]
    key = group * (2.0 * (t.max() + half.max()) + 1.0) + t  # group-major, time-minor
    lo = np.searchsorted(key, key - half, side="left")
    hi = np.searchsorted(key, key + half, side="right")
    x = pos[order]
    cum = np.zeros((n + 1, 7))
    np.cumsum(np.column_stack([np.ones(n), t, t * t, x, t[:, None] * x]), axis=0, out=cum[1:])
    s = cum[hi] - cum[lo]
    s0, st, stt = s[:, 0], s[:, 1], s[:, 2]
    den = s0 * stt - st * st
    ok = den > 1e-9 * np.maximum(s0 * stt, 1e-300)
    v = np.where(ok[:, None], (s0[:, None] * s[:, 5:7] - st[:, None] * s[:, 3:5]) / np.where(ok, den, 1.0)[:, None], 0.0)
    out = np.empty((n, 2))
    out[order] = v
    return out


def _corrected(model: BiasModel, cols: dict, ref: np.ndarray | None) -> dict:
    """Plot columns corrected by the range and time biases of θ_ref (N, P): range ρ − b − g·ρ,
    time t − τ (the azimuth is de-rotated where the rows are built). Unchanged for λ only."""
    if ref is None or model.is_paper or not any(model.has(k) for k in ("range_bias", "range_gain", "time_bias")):
        return cols
    out, radar = dict(cols), cols["radar"]
    pick = lambda kind: np.take_along_axis(ref[:, model.block(kind)], radar[:, None], axis=1)[:, 0]  # noqa: E731
    if model.has("range_bias"):
        out["range"] = out["range"] - pick("range_bias")
    if model.has("range_gain"):
        out["range"] = out["range"] - pick("range_gain") * cols["range"]
    out["range"] = np.where(out["range"] > 0, out["range"], cols["range"])  # a plot at the site: left as measured
    if model.has("time_bias"):
        out["time"] = cols["time"] - pick("time_bias")
    return out


class _RunSplitter:
    """Splits one closed run into straight segments by the χ² tests (module docstring, stage 2).

    split() is a generator of fit requests (see _SplitBatch); cum, parts, chi, dof, ok and
    window_start are this run's views of the batch arrays. χ² = zᵀWz − bᵀΛ⁻¹b over the motion and
    the λ of the radars seen (gls.fit_chi2), dof = 2N − 4 − (#radars seen, if >= 2). The accepted
    pieces end in `pieces` as (b, reason, packed sums of [a, b), t_min, t_max).
    """

    BLOCK, GROWTH = 16, 3  # prefix ends examined in a first block; later blocks grow by GROWTH

    def __init__(self, batch: _SplitBatch, run: int, target: str, reason: str, ref: np.ndarray | None,
                 time: np.ndarray) -> None:
        self.seg, self.run, self.target, self.reason, self.time = batch.seg, run, target, reason, time
        self.reference = np.zeros(batch.seg.m if batch.seg.model.is_paper else batch.seg.model.size) \
            if ref is None else ref
        n = self.n = len(time)
        a, c = int(batch.offset[run]), int(batch.base[run])
        self.parts, self.cum = batch.parts[a:a + n], batch.cum[c:c + n + 1]
        self.chi, self.dof, self.ok = batch.chi[a:a + n], batch.dof[a:a + n], batch.ok[a:a + n]
        self.window_start = batch.window_start[a:a + n]
        self.keep = np.ones(n, dtype=bool)
        self.dropped = 0
        self.pieces: list[tuple] = []

    def split(self):
        """Cut the run into segments, sending fit requests (lists, see _SplitBatch) as it goes.

        When a search ends, three requests go out together: the outlier check of its suspect
        plot, the trim of its leading window and the first block of the next search. If the
        suspect is a gross error the other two are dropped and the search restarts without it.
        """
        n, start, first = self.n, 0, None
        while start < n:
            end, suspect = yield from self._passing_end(start, first)
            pair = self._outlier_request(start, *suspect) if suspect is not None else None
            trim = self._trim_starts(start, end) if self._acceptable(start, end) else False
            nxt = self._block(end, end, self.BLOCK) if end < n else None
            requests = [] if pair is None else [pair]
            if trim is not None and trim is not False:
                requests.append(self.cum[end] - self.cum[trim])
            if nxt is not None:
                requests.append(nxt)
            answers = iter((yield requests) if requests else ())
            if pair is not None and self._outlier(start, suspect[0], suspect[3], next(answers)):
                first = None  # the speculative trim and next block are dropped
                continue
            trimmed = next(answers) if trim is not None and trim is not False else None
            self._emit(start, end, self.reason if end == n else "manoeuvre", trim, trimmed)
            first = None if nxt is None else (nxt[3], self.BLOCK * self.GROWTH, next(answers))
            start = end

    def _block(self, a: int, hi: int, block: int) -> tuple:
        """Request of the fits of the prefixes [a, hi + 1) .. [a, hi + block] (clipped to the run)."""
        return PREFIX, a, hi + 1, min(self.n, hi + block)

    def _passing_end(self, a: int, first: tuple | None = None):
        """Where the segment starting at plot a ends, and the plot suspected of a gross error.

        Prefixes [a, e) are fitted in growing blocks of ends (first: (hi, next block, answer) of
        a block already fitted). A manoeuvre shows first in the χ² increment of the last
        manoeuvre_window seconds of plots (window test at window_significance): at the first
        failing window the segment ends before that window (its plots start the next one).
        Otherwise the segment is the longest prefix passing the χ² test (at significance) before
        the first failing window.
        Returns (end, (suspect, increment, failing end, window χ² base)).
        """
        n, chi, dof, ok = self.n, self.chi, self.dof, self.ok
        hi, block, limit = (a, self.BLOCK, -1) if first is None else first
        while hi < n and limit < 0:  # until a window fails or the run ends
            req = self._block(a, hi, block)
            hi, block = req[3], block * self.GROWTH
            limit = (yield [req])[0]
        length = hi - a
        if limit < 0:
            if ok[length - 1]:
                return n, None
            limit = length
        last = int(np.flatnonzero(ok[:limit])[-1])  # [a, a+1) always passes (dof 0)
        if limit < length and last == limit - 1:  # the window test failed first: back off
            start = int(self.window_start[a + limit])
            iw = max(start - a - 1, 0)
            inc = chi[start - a:limit + 1] - chi[start - a - 1:limit]  # increments of plots start..a+limit
            k = int(np.argmax(inc))
            return start, (start + k, float(inc[k]), a + 1 + limit, (chi[iw], dof[iw]))
        j = a + 1 + last  # plot j breaks the χ² of [a, j)
        return j, (j, float(chi[last + 1] - chi[last]), j + 1, None)

    def _outlier_request(self, a: int, j: int, increment: float, failed: int, window) -> np.ndarray | None:
        """Plot j (χ² increment `increment`) made the fit of [a, failed) fail. It may be a gross
        error if the increment exceeds the gate: then the fits of [a, failed + outlier_lookahead)
        and [a, failed) without it are requested (None: not a candidate)."""
        stop = min(self.n, failed + self.seg.config.outlier_lookahead)
        if increment <= self.seg._gate or stop == failed:
            return None
        return np.stack([self.cum[stop], self.cum[failed]]) - self.cum[a] - self.parts[j]

    def _outlier(self, a: int, j: int, window, answer) -> bool:
        """Plot j is a gross error (dropped, counted) if the fits without it pass: the longer one
        the χ² test, the shorter one's last window the window test."""
        chi, dof, ok = answer
        if not ok[0] or (window is not None and not self.seg._window_ok(chi[1:] - window[0], dof[1:] - window[1])[0]):
            return False
        self.keep[j] = False
        self.dropped += 1
        self.cum[j + 1:] -= self.parts[j]
        self.seg.stats["outlier"] += 1
        return True

    def _trim_starts(self, a: int, b: int) -> np.ndarray | None:
        """Starts a..w_end of the fits [s, b) that test the first manoeuvre_window seconds of
        [a, b) against the rest (None: the window is all of it, nothing to trim)."""
        w_end = int(np.searchsorted(self.time, self.time[a] + self.seg.config.manoeuvre_window))
        return None if w_end >= b - 1 else np.arange(a, w_end + 1)

    def _trimmed(self, starts: np.ndarray, answer) -> int:
        """Drop leading plots that the rest does not fit (the end of a turn): new start."""
        chi, dof, _ = answer
        if dof[-1] <= 0:
            return int(starts[0])
        ok = self.seg._window_ok(chi - chi[-1], dof - dof[-1])
        bad = np.flatnonzero(~ok)
        return int(starts[0]) if not bad.size else int(starts[bad[-1] + 1])

    def _emit(self, a: int, b: int, reason: str, trim, answer) -> None:
        """Record [a, b) as a piece if it is acceptable once trimmed (trim: False when [a, b) was not
        acceptable before trimming, None when there was nothing to trim, else the trim starts)."""
        stats = self.seg.stats
        if reason == "manoeuvre":
            stats["manoeuvre"] += 1
        if trim is not False:
            a0 = a
            a = a if trim is None else self._trimmed(trim, answer)
            stats["trimmed"] += int(np.count_nonzero(self.keep[a0:a]))
        if not self._acceptable(a, b):
            stats["too_short"] += 1
            return
        sums = self.cum[b] - self.cum[a]
        t_min, t_max = self._span(a, b)
        stats["accepted"] += 1
        stats["used"] += int(np.rint(sums[-self.seg.m:]).sum())
        self.pieces.append((b, reason, sums, t_min, t_max, a))

    def _span(self, a: int, b: int) -> tuple[float, float] | None:
        """Time of the first and last kept plot of [a, b), None if none is kept."""
        if not self.dropped:
            return float(self.time[a]), float(self.time[b - 1])
        t = self.time[a:b][self.keep[a:b]]
        return (float(t[0]), float(t[-1])) if len(t) else None

    def _acceptable(self, a: int, b: int) -> bool:
        """Enough radars (min_radars) with enough plots (min_plots_per_radar), long enough (min_duration)."""
        span = self._span(a, b)
        if span is None or span[1] - span[0] < self.seg.config.min_duration:
            return False
        cfg, m = self.seg.config, self.seg.m
        counts = (self.cum[b, -m:] - self.cum[a, -m:]).tolist()
        return sum(round(c) >= cfg.min_plots_per_radar for c in counts) >= cfg.min_radars
