"""The runs closed in one release step, split together (core.segmenter, stage 2)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import kernels
from .gls import eliminate_batch, normal_equations_batch
from .run_splitter import _RunSplitter
from .segment_rows import _corrected, _local_velocity, build_information
from .segmenter_config import ClosedSegment
from .split_kernel import MANOEUVRE, STATS, split_runs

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
    That is the reference; where the kernels run, split_kernel does the same in one compiled call.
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
        self.keep = np.ones(n, bool)  # plots not dropped as gross errors
        self.closing = closing
        size = m if seg.model.is_paper else seg.model.size
        self.references = [np.zeros(size) if c[3] is None else c[3] for c in closing]
        if not kernels.ENABLED:
            for r, (a, b) in enumerate(zip(bounds[:-1].tolist(), bounds[1:].tolist())):
                t = cols["time"][a:b]
                c = int(self.base[r])
                np.cumsum(self.parts[a:b], axis=0, out=self.cum[c + 1:c + 1 + b - a])
                self.window_start[a:b] = np.searchsorted(t, t - window, side="left")

    def segments(self) -> list[ClosedSegment]:
        """Split every run; ClosedSegments of the accepted pieces, in closing order."""
        return self._eliminate(self._compiled_pieces() if kernels.ENABLED else self._reference_pieces())

    def _reference_pieces(self) -> list[tuple]:
        """Every run split by its _RunSplitter (the reference of split_kernel): the pieces as
        (run, a, b, reason, sums, t_min, t_max), a and b run-local."""
        bounds = np.r_[self.offset, len(self.keep)].tolist()
        splitters = [_RunSplitter(self, r, c[2], self.raw["time"][a:b])
                     for r, (c, a, b) in enumerate(zip(self.closing, bounds[:-1], bounds[1:]))]
        active = []
        for sp in splitters:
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
        return [(sp.run, p[5], p[0], p[1], p[2], p[3], p[4]) for sp in splitters for p in sp.pieces]

    def _compiled_pieces(self) -> list[tuple]:
        """The pieces of split_kernel.split_runs, as the splitters' (run, a, b, reason, sums, t_min,
        t_max); its counters added to the segmenter's as the splitters add them."""
        pieces, spans, counts = split_runs(self, np.arange(len(self.closing)))
        stats = self.seg.stats
        for key, value in zip(STATS, counts.tolist()):
            if value or (key == "trimmed" and counts[-1]) or (key == "used" and counts[4]):
                stats[key] += value
        run, a, b, code = pieces.T
        base = self.base[run]
        sums = self.cum[base + b] - self.cum[base + a]  # no plot of [a, b) was dropped after its piece was cut
        reasons = [self.closing[r][2] if c != MANOEUVRE else "manoeuvre" for r, c in zip(run.tolist(), code.tolist())]
        return list(zip(run.tolist(), a.tolist(), b.tolist(), reasons, sums, spans[:, 0].tolist(),
                        spans[:, 1].tolist()))

    def _answer(self, active: list) -> list:
        """Fit every request of one round at once (see class docstring)."""
        prefix = [(sp.run, req[1], req[2], req[3]) for sp, req in active if req.__class__ is tuple]
        sums = [req for _, req in active if req.__class__ is not tuple]
        if prefix:
            run, a, lo, hi = np.array(prefix, dtype=np.int64).T
            cum = self.cum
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

    def _eliminate(self, pieces: list[tuple]) -> list[ClosedSegment]:
        """ClosedSegments of the accepted pieces (run, a, b, reason, sums, t_min, t_max; a, b
        run-local), motion eliminated in one batch (gls.eliminate_batch)."""
        if not pieces:
            return []
        model = self.seg.model
        ref = np.stack([self.references[p[0]] for p in pieces])
        target = [self.closing[p[0]][1] for p in pieces]
        if not model.is_paper:
            sources = []
            for r, a, b, *_ in pieces:
                off = int(self.offset[r])
                idx = off + a + np.flatnonzero(self.keep[off + a:off + b])
                sources.append({k: v[idx] for k, v in self.raw.items()})
            infos = build_information(self.seg.network, model, sources, ref)
            return [ClosedSegment(t, info, p[3], src, self.references[p[0]])
                    for t, p, info, src in zip(target, pieces, infos, sources)]
        d = self.seg.d
        dd = d * d
        sums = np.stack([p[4] for p in pieces])
        counts = np.rint(sums[:, dd + d + 1:]).astype(np.int64)
        infos = eliminate_batch(sums[:, :dd].reshape(-1, d, d), sums[:, dd:dd + d], sums[:, dd + d], counts,
                                np.array([p[5] for p in pieces]), np.array([p[6] for p in pieces]), ref)
        return [ClosedSegment(t, info, p[3]) for t, p, info in zip(target, pieces, infos)]
