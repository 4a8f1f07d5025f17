"""Stage 2 of the segmenter: one closed run split into straight segments by χ² tests (core.segmenter)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .split_batch import _SplitBatch

PREFIX = "prefix"  # a splitter's request for the fits of the prefixes [a, lo) .. [a, hi] (see _SplitBatch)


class _RunSplitter:
    """Splits one closed run into straight segments by the χ² tests (module docstring, stage 2).

    split() is a generator of fit requests (see _SplitBatch); cum, parts, chi, dof, ok and
    window_start and keep (plots not dropped as gross errors) are this run's views of the batch
    arrays (split_kernel does the same work compiled). χ² = zᵀWz − bᵀΛ⁻¹b over the motion and
    the λ of the radars seen (gls.fit_chi2), dof = 2N − 4 − (#radars seen, if >= 2). The accepted
    pieces end in `pieces` as (b, reason, packed sums of [a, b), t_min, t_max, a).
    """

    BLOCK, GROWTH = 16, 3  # prefix ends examined in a first block; later blocks grow by GROWTH

    def __init__(self, batch: _SplitBatch, run: int, reason: str, time: np.ndarray) -> None:
        self.seg, self.run, self.reason, self.time = batch.seg, run, reason, time
        n = self.n = len(time)
        a, c = int(batch.offset[run]), int(batch.base[run])
        self.parts, self.cum = batch.parts[a:a + n], batch.cum[c:c + n + 1]
        self.chi, self.dof, self.ok = batch.chi[a:a + n], batch.dof[a:a + n], batch.ok[a:a + n]
        self.window_start = batch.window_start[a:a + n]
        self.keep = batch.keep[a:a + n]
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
        return self.cum[[stop, failed]] - self.cum[a] - self.parts[j]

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
