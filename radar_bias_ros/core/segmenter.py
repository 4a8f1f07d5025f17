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
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from .gls import MOTION, NormalEquations, SegmentInformation, normal_equations_batch
from .network import Network
from .plots import PlotBatch

TWO_PI = 2.0 * np.pi
RIDGE = 1e-12  # added to the unit diagonal of the scaled normal matrix: keeps degenerate prefixes solvable
REASONS = ("gap", "duration", "range_change", "direction_change")  # run-closing reasons, by priority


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
    reference_bias: (M,) λ_ref [rad] the plots are de-rotated by (None: 0); add() may update it.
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
        if self.min_plots_per_radar < 1 or self.min_radars < 1 or self.outlier_lookahead < 1:
            raise ValueError("segmenter min_plots_per_radar, min_radars, outlier_lookahead must be >= 1")


@dataclass
class ClosedSegment:
    """An accepted straight segment of one aircraft: its λ information and why it closed."""

    target_id: str
    information: SegmentInformation
    reason: str


class _Chi2Threshold:
    """χ²_dof quantile at 1 − α for integer dof (scalar or array), tabulated."""

    def __init__(self, alpha: float) -> None:
        self.alpha, self.table = alpha, np.zeros(1)

    def __call__(self, dof):
        top = int(np.max(dof)) if np.size(dof) else 0
        if top >= len(self.table):
            self.table = chdtri(np.maximum(np.arange(max(2 * top, 256)), 1), self.alpha)
        return self.table[np.maximum(dof, 0)]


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
    """

    def __init__(self, network: Network, config: SegmenterConfig | None = None) -> None:
        self.network, self.config = network, config or SegmenterConfig()
        self.m = len(network)
        self.reference = self._checked_reference(self.config.reference_bias)
        self.stats: Counter = Counter()
        self._pending: list[PlotBatch] = []
        self._newest, self._released = -np.inf, -np.inf
        self._slots: dict[str, int] = {}
        self._free: list[int] = []
        self._grow(64)
        self._runs: dict[int, list[PlotBatch]] = {}
        self._threshold = _Chi2Threshold(self.config.significance)
        self._window_threshold = _Chi2Threshold(self.config.window_significance)
        self._gate = float(chdtri(2, self.config.outlier_gate))

    # ----------------------------------------------------------------------------- state
    def _grow(self, size: int) -> None:
        old = getattr(self, "_t_last", np.empty(0)).shape[0]
        def ext(name, fill, shape=()):
            arr = np.full((size,) + shape, fill, dtype=float)
            if old:
                arr[:old] = getattr(self, name)
            setattr(self, name, arr)
        ext("_t_last", -np.inf)
        ext("_t_start", np.nan)
        ext("_ref_range", np.nan, (self.m,))
        ext("_ref_azimuth", np.nan, (self.m,))
        ext("_t_radar", -np.inf, (self.m,))
        self._free.extend(range(size - 1, old - 1, -1))
        self._run_ref = getattr(self, "_run_ref", {})
        self._target_of = getattr(self, "_target_of", {})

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
        for name in ("_t_last", "_t_radar"):
            getattr(self, name)[s] = -np.inf
        self._free.append(s)

    def _checked_reference(self, ref) -> np.ndarray | None:
        if ref is None:
            return None
        ref = np.asarray(ref, dtype=float).reshape(-1)
        if ref.shape != (self.m,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference_bias must be {self.m} finite values [rad]")
        return ref

    @property
    def open_count(self) -> int:
        """Aircraft with an open (not yet closed) run."""
        return len(self._runs)

    @property
    def pending_count(self) -> int:
        """Plots held in the reorder window."""
        return int(sum(len(p) for p in self._pending))

    # ----------------------------------------------------------------------------- input
    def add(self, plots: PlotBatch, reference_bias=None) -> list[ClosedSegment]:
        """Take a batch of plots (any radars and aircraft); returns the segments it closed."""
        if reference_bias is not None:
            self.reference = self._checked_reference(reference_bias)
        plots = self._valid(plots)
        if len(plots):
            self._pending.append(plots)
            self._newest = max(self._newest, float(plots.time.max()))
        step = self.config.release_step
        boundary = np.floor((self._newest - self.config.reorder_window) / step) * step
        if not boundary > self._released:
            return []
        return self._release(boundary)

    def flush(self) -> list[ClosedSegment]:
        """Process every held plot and close every open run (end of a stream or log).

        The segmenter then starts afresh (aircraft forgotten, counters kept).
        """
        out = self._release(np.inf, idle=False)
        for s in sorted(self._runs, key=lambda s: self._target_of[s]):
            out += self._close(s, "flush")
        for s in list(self._target_of):
            self._forget(s)
        self._newest, self._released = -np.inf, -np.inf
        return out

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
        return PlotBatch(np.asarray(plots.time, float), np.asarray(plots.radar, np.int64),
                         np.asarray(plots.target).astype(str), np.asarray(plots.range, float),
                         np.asarray(plots.azimuth, float))

    # ----------------------------------------------------------------------------- release
    def _release(self, boundary: float, idle: bool = True) -> list[ClosedSegment]:
        """Process the held plots older than boundary [s]; close runs idle for max_gap."""
        self._released = boundary
        if not self._pending:
            return self._close_idle(boundary) if idle else []
        held = PlotBatch.concatenate(self._pending)
        now = held.time < boundary
        self._pending = [held[~now]] if not now.all() else []
        plots = held[now]
        out: list[ClosedSegment] = []
        if len(plots):
            slot = self._slots_of(plots.target)
            order = np.lexsort((plots.radar, plots.time, slot))
            out = self._process(plots[order], slot[order])
        return out + self._close_idle(boundary) if idle else out

    def _slots_of(self, targets: np.ndarray) -> np.ndarray:
        uniq, inverse = np.unique(targets, return_inverse=True)
        return np.array([self._slot(t) for t in uniq], dtype=np.int64)[inverse]

    def _process(self, p: PlotBatch, slot: np.ndarray) -> list[ClosedSegment]:
        """Plots sorted by (aircraft, time, radar): reject late ones, then cut runs in rounds.

        Each round appends every aircraft's plots up to its first run-breaking plot, closes
        those runs, and goes on with the breaking plots and what follows them.
        """
        keep = self._reject_late(p, slot)
        p, slot = p[keep], slot[keep]
        out: list[ClosedSegment] = []
        while len(p):
            after, first, reason = self._breaks(p, slot)
            self._extend(p[~after], slot[~after])
            for i, why in zip(first, reason):
                if int(slot[i]) in self._runs:
                    out += self._close(int(slot[i]), REASONS[why])
            p, slot = p[after], slot[after]
        return out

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
        open_run = np.isin(slot[heads], np.fromiter(self._runs, np.int64, len(self._runs)))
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
        for a, b in zip(bounds[:-1], bounds[1:]):
            s = int(slot[a])
            if s not in self._runs:
                self._runs[s] = []
                self._t_start[s] = p.time[a]
                self._run_ref[s] = self.reference
            self._runs[s].append(p[a:b])
        key = slot * self.m + p.radar
        _, first = np.unique(key, return_index=True)
        unset = np.isnan(self._ref_range[slot[first], p.radar[first]])
        f = first[unset]
        self._ref_range[slot[f], p.radar[f]] = p.range[f]
        self._ref_azimuth[slot[f], p.radar[f]] = p.azimuth[f]
        last = bounds[1:] - 1
        self._t_last[slot[last]] = p.time[last]
        np.maximum.at(self._t_radar, (slot, p.radar), p.time)

    def _close_idle(self, boundary: float) -> list[ClosedSegment]:
        """Close runs silent for max_gap before the processed boundary; forget those aircraft."""
        limit = boundary - self.config.max_gap
        idle = sorted((s for s in self._runs if self._t_last[s] < limit), key=lambda s: self._target_of[s])
        out: list[ClosedSegment] = []
        for s in idle:
            out += self._close(s, "gap")
        for target, s in list(self._slots.items()):
            if s not in self._runs and self._t_last[s] < limit:
                self._forget(s)
        return out

    # ----------------------------------------------------------------------------- segments
    def _close(self, s: int, reason: str) -> list[ClosedSegment]:
        run = PlotBatch.concatenate(self._runs.pop(s))
        ref = self._run_ref.pop(s, None)
        self._ref_range[s] = np.nan
        self._ref_azimuth[s] = np.nan
        self.stats[reason] += 1
        return _RunSplitter(self, run, ref).split(self._target_of[s], reason)

    def _accept(self, counts: np.ndarray) -> bool:
        """At least min_radars radars with min_plots_per_radar plots each."""
        return int(np.sum(counts >= self.config.min_plots_per_radar)) >= self.config.min_radars


class _RunSplitter:
    """Splits one closed run into straight segments by the χ² test (module docstring, stage 2).

    Per-plot normal equations (gls.normal_equations_batch) are packed in rows
    [Λ_i (D·D) | b_i (D) | zᵀWz_i | plot count (M)], D = 4 + M, and summed cumulatively, so the fit
    of any [a, e) is cum[e] − cum[a]. χ² = zᵀWz − bᵀΛ⁻¹b over the motion and the λ of the radars
    seen (a lone radar's λ is not estimable: gls), dof = 2N − 4 − (#radars seen, if >= 2).
    """

    BLOCK = 48  # prefix ends examined in a first block; blocks double until a window fails

    def __init__(self, seg: Segmenter, run: PlotBatch, ref: np.ndarray | None) -> None:
        self.seg, self.run, self.ref, m = seg, run, ref, seg.m
        self.t0 = float(run.time[0])
        info, vec, wsq = normal_equations_batch(seg.network, run.time[:, None], run.radar[:, None],
                                                run.range[:, None], run.azimuth[:, None], self.t0, ref)
        self.d = MOTION + m
        n = len(run)
        self.parts = np.concatenate([info.reshape(n, -1), vec, wsq[:, None], np.eye(m)[run.radar]], axis=1)
        self.cum = np.concatenate([np.zeros((1, self.parts.shape[1])), np.cumsum(self.parts, axis=0)])
        self.keep = np.ones(n, dtype=bool)
        self._diag = np.arange(self.d) * (self.d + 1)
        self.window_start = np.searchsorted(run.time, run.time - seg.config.manoeuvre_window, side="left")

    def _unpack(self, sums: np.ndarray):
        d = self.d
        return (sums[:, :d * d].reshape(-1, d, d), sums[:, d * d:d * d + d], sums[:, d * d + d],
                sums[:, d * d + d + 1:])

    def fits(self, sums: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """χ² (k,), dof (k,) and χ²-test outcome (k,) of k plot sets given as packed sums (k, K).

        Solved on the Jacobi-scaled normal matrix; unknowns without information (radars not
        seen) get a unit diagonal, and a RIDGE keeps the exactly degenerate directions (a lone
        radar's λ, too few plots) solvable without changing χ² (b has no component there).
        """
        d = self.d
        dd = d * d
        diag = sums[:, self._diag]
        on = diag > 0
        s = on / np.sqrt(np.where(on, diag, 1.0))
        scaled = sums[:, :dd] * (s[:, :, None] * s[:, None, :]).reshape(-1, dd)
        scaled[:, self._diag] += ~on + RIDGE
        rhs = sums[:, dd:dd + d] * s
        x = np.linalg.solve(scaled.reshape(-1, d, d), rhs[..., None])[..., 0]
        chi2 = np.maximum(sums[:, dd + d] - np.sum(rhs * x, axis=1), 0.0)
        cnt = sums[:, dd + d + 1:]
        seen = np.sum(cnt > 0.5, axis=1)
        n2 = 2 * np.rint(np.sum(cnt, axis=1)).astype(np.int64)
        dof = n2 - np.minimum(n2, MOTION + np.where(seen >= 2, seen, 0))
        return chi2, dof, (dof <= 0) | (chi2 <= self.seg._threshold(dof))

    def _window_ok(self, increment: np.ndarray, dof: np.ndarray) -> np.ndarray:
        """χ² increment of a window of plots (dof = its dof increase) passes window_significance."""
        return (dof <= 0) | (increment <= self.seg._window_threshold(dof))

    def split(self, target: str, reason: str) -> list[ClosedSegment]:
        n, start, out = len(self.run), 0, []
        while start < n:
            end, suspect = self._passing_end(start)
            if suspect is not None and self._outlier(start, *suspect):
                continue
            out += self._emit(target, start, end, reason if end == n else "manoeuvre")
            start = end
        return out

    def _passing_end(self, a: int) -> tuple[int, tuple | None]:
        """Where the segment starting at plot a ends, and the plot suspected of a gross error.

        Prefixes [a, e) are fitted (in doubling blocks of ends). A manoeuvre shows first in the χ² increment of the last
        manoeuvre_window seconds of plots (window test at window_significance): at the first
        failing window the segment ends before that window (its plots start the next one).
        Otherwise the segment is the longest prefix passing the χ² test (at significance) before
        the first failing window. Returns (end, (suspect, increment, failing end, window χ² base)).
        """
        n = len(self.run)
        chis, dofs, oks, hi, block = [], [], [], a, self.BLOCK
        while hi < n:  # prefix ends in doubling blocks, until a window fails or the run ends
            lo, hi = hi + 1, min(n, hi + block)
            block *= 2
            chi, dof, ok = self.fits(self.cum[lo:hi + 1] - self.cum[a])
            chis.append(chi)
            dofs.append(dof)
            oks.append(ok)
            chi, dof, ok = np.concatenate(chis), np.concatenate(dofs), np.concatenate(oks)
            ends = np.arange(a + 1, hi + 1)
            w = self.window_start[ends - 1]  # the window ending at e holds plots [w, e)
            iw = np.maximum(w - a - 1, 0)  # index of end w in the arrays
            valid = (w > a) & (dof[iw] > 0)  # the prefix before the window is determined
            bad = np.flatnonzero(valid & ~self._window_ok(chi - chi[iw], dof - dof[iw]))
            if bad.size:
                break
        limit = int(bad[0]) if bad.size else len(ends)
        if limit == len(ends) and ok[-1]:
            return n, None
        last = int(np.flatnonzero(ok[:limit])[-1])  # [a, a+1) always passes (dof 0)
        if limit < len(ends) and last == limit - 1:  # the window test failed first: back off
            start = int(w[limit])
            inc = chi[start - a:limit + 1] - chi[start - a - 1:limit]  # increments of plots start..a+limit
            k = int(np.argmax(inc))
            return start, (start + k, float(inc[k]), a + 1 + limit, (chi[iw[limit]], dof[iw[limit]]))
        j = a + 1 + last  # plot j breaks the χ² of [a, j)
        return j, (j, float(chi[last + 1] - chi[last]), j + 1, None)

    def _outlier(self, a: int, j: int, increment: float, failed: int, window) -> bool:
        """Plot j (χ² increment `increment`) made the fit of [a, failed) fail: it is a gross error
        (dropped, counted) if the increment exceeds the gate and the fit of [a, failed) and of
        the next outlier_lookahead plots passes without it."""
        n = len(self.run)
        stop = min(n, failed + self.seg.config.outlier_lookahead)
        if increment <= self.seg._gate or stop == failed:
            return False
        chi, dof, ok = self.fits(np.stack([self.cum[stop], self.cum[failed]]) - self.cum[a] - self.parts[j])
        if not ok[0] or (window is not None and not self._window_ok(chi[1:] - window[0], dof[1:] - window[1])[0]):
            return False
        self.keep[j] = False
        self.cum[j + 1:] -= self.parts[j]
        self.seg.stats["outlier"] += 1
        return True

    def _trim_start(self, a: int, b: int) -> int:
        """Drop leading plots of [a, b) that the rest does not fit (the end of a turn): the first
        manoeuvre_window seconds are tested as a window against the fit of the rest."""
        w_end = int(np.searchsorted(self.run.time, self.run.time[a] + self.seg.config.manoeuvre_window))
        if w_end >= b - 1:
            return a
        starts = np.arange(a, w_end + 1)
        chi, dof, _ = self.fits(self.cum[b] - self.cum[starts])
        if dof[-1] <= 0:
            return a
        ok = self._window_ok(chi - chi[-1], dof - dof[-1])
        bad = np.flatnonzero(~ok)
        return a if not bad.size else int(starts[bad[-1] + 1])

    def _emit(self, target: str, a: int, b: int, reason: str) -> list[ClosedSegment]:
        if reason == "manoeuvre":
            self.seg.stats["manoeuvre"] += 1
        if self._acceptable(a, b):
            a0, a = a, self._trim_start(a, b)
            self.seg.stats["trimmed"] += int(np.sum(self.keep[a0:a]))
        if not self._acceptable(a, b):
            self.seg.stats["too_short"] += 1
            return []
        info, vec, wsq, cnt = self._unpack((self.cum[b] - self.cum[a])[None])
        counts = np.rint(cnt[0]).astype(np.int64)
        t = self.run.time[a:b][self.keep[a:b]]
        eq = NormalEquations(info[0], vec[0], float(wsq[0]), counts, float(t.min()), float(t.max()), self.t0, self.ref)
        self.seg.stats["accepted"] += 1
        self.seg.stats["used"] += int(counts.sum())
        return [ClosedSegment(target, eq.eliminate(self.ref), reason)]

    def _acceptable(self, a: int, b: int) -> bool:
        """Enough radars with enough plots, and long enough (min_duration)."""
        counts = (self.cum[b] - self.cum[a])[-self.seg.m:]
        t = self.run.time[a:b][self.keep[a:b]]
        return len(t) > 0 and self.seg._accept(np.rint(counts)) and t[-1] - t[0] >= self.seg.config.min_duration
