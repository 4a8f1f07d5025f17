"""The runs closed in one release step, split together (core.segmenter, stage 2)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import kernels
from .gls import eliminate_batch, normal_equations_batch
from .run_splitter import _RunSplitter
from .segment_rows import _corrected, _local_velocity, build_information
from .segmenter_config import ClosedSegment

if TYPE_CHECKING:
    from .segmenter import Segmenter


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
        window = seg.config.manoeuvre_window  # per plot, run-local: the window ending there starts here
        self.window_start = kernels.window_starts(cols["time"], bounds, window) if kernels.ENABLED else \
            np.zeros(n, dtype=np.int64)
        self.chi, self.dof, self.ok = np.zeros(n), np.zeros(n, np.int64), np.zeros(n, bool)
        self.splitters = []
        for r, ((_, target, reason, ref_r), a, b) in enumerate(zip(closing, bounds[:-1].tolist(),
                                                                  bounds[1:].tolist())):
            t = cols["time"][a:b]
            if not kernels.ENABLED:
                c = int(self.base[r])
                np.cumsum(self.parts[a:b], axis=0, out=self.cum[c + 1:c + 1 + b - a])
                self.window_start[a:b] = np.searchsorted(t, t - window, side="left")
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
            cum = self.cum
            if kernels.ENABLED:
                sums[:0] = [kernels.prefix_sums(cum, self.base[run], lo, hi, a)]
            else:
                sums[:0] = [cum[c + x:c + y + 1] - cum[c + z] for c, x, y, z in
                            zip(self.base[run].tolist(), lo.tolist(), hi.tolist(), a.tolist())]
        chi2, dof, ok = self.seg._fits(sums[0] if len(sums) == 1 else np.concatenate(sums))
        o = 0
        if prefix:
            o = int((hi - lo + 1).sum())
            bad = self._window_failures(run, a, lo, hi, chi2[:o], dof[:o], ok[:o]).tolist()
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

    def _window_failures(self, run, a, lo, hi, chi2, dof, ok) -> np.ndarray:
        """Store the fits of the prefixes [a, lo) .. [a, hi] of each request (rows of chi2, dof, ok,
        request after request) in the buffers; per request the buffer index (run-local, from a) of
        its first prefix whose window test fails, -1 where all pass. The window ending at e holds
        plots [w, e); its χ² increment is tested against the fit of [a, w) when that one is
        determined (dof > 0)."""
        if kernels.ENABLED:
            self.seg._window_ok(np.zeros(1), np.array([int(dof.max())]))  # the quantile table covers every dof
            return kernels.window_failures(chi2, dof, ok, self.offset[run], a, lo, hi, self.chi, self.dof,
                                           self.ok, self.window_start, self.seg._window_threshold.table)
        count = hi - lo + 1
        start = count.cumsum() - count
        row = np.repeat(np.arange(len(run)), count)
        a_row = a[row]
        end = (lo - start)[row] + np.arange(len(row))  # prefix [a, end) of each row
        off = self.offset[run[row]]
        at = off + end - a_row - 1
        self.chi[at], self.dof[at], self.ok[at] = chi2, dof, ok
        w = self.window_start[off + end - 1]
        base = off + np.maximum(w - a_row - 1, 0)  # buffer index of the fit of [a, w)
        valid = (w > a_row) & (self.dof[base] > 0)
        fail = valid & ~self.seg._window_ok(chi2 - self.chi[base], dof - self.dof[base])
        n = len(end)
        first = np.minimum.reduceat(np.where(fail, np.arange(n), n), start)
        return np.where(first < n, first - start + lo - a - 1, -1)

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
