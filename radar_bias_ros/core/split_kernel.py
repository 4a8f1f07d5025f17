"""Stage 2 of the segmenter compiled: every run of a _SplitBatch split in one kernel call.

run_splitter._RunSplitter stays the readable reference (it runs where numba is missing and in the
tests). This kernel takes the same decisions in the same order from the same arithmetic: each fit
is kernels._quadratic on the same packed sums, the tests read the same quantile tables, so the
segments are identical (test_kernels). Where the reference sends fits whose answers it may drop
(the trim and the next block beside an outlier check), the kernel fits only what is used: those
fits have no effect on anything that is read later.

The Python reference spends most of its time in its request/answer rounds (a generator per run,
a numpy call per round): here a run costs its fits and nothing else.
"""

from __future__ import annotations

import numpy as np

from .gls import MOTION
from . import kernels
from .kernels import _inner, _jit

MANOEUVRE = -1  # reason code of a piece cut by a χ² test (the others index the batch's reasons)
STATS = ("outlier", "manoeuvre", "trimmed", "too_short", "accepted", "used")  # kernel's counters, in order


@_inner
def _fit(row, d, m, lam_col, mode, min_plots, ridge, table, on, a, x, b0):
    """χ², dof and χ²-test outcome of one fit given by its packed sums row (split_batch layout),
    as Segmenter._fits (gls.fit_chi2 with the test model: mode 0 the paper's, 1 a BiasModel whose
    λ columns are lam_col, 2 the same with a time bias)."""
    dd = d * d
    info = row[:dd].reshape((d, d))
    c0 = dd + d + 1
    total, seen = 0.0, 0
    for k in range(m):
        total += row[c0 + k]  # whole numbers: exact in any order
        seen += row[c0 + k] > 0.5
    for i in range(d):
        on[i] = info[i, i] > 0
    if mode == 0:
        determined = MOTION + (seen if seen >= 2 else 0)
    else:  # model.BiasModel.active
        two = seen >= 2
        determined, rich_any = MOTION, False
        for p in range(d - MOTION):
            cnt = row[c0 + p % m]
            lam = cnt > 0.5 and two
            act = lam if lam_col[p] else (cnt >= min_plots - 0.5) and lam
            on[MOTION + p] = on[MOTION + p] and act
            determined += act
            rich_any = rich_any or ((cnt >= min_plots - 0.5) and lam)
        if mode == 2 and rich_any:
            determined -= 1
    q = kernels._quadratic(info, row[dd:dd + d], on, ridge, a, x, b0)  # the module's (compiled) binding
    r = row[dd + d] - q
    chi2 = r if (r > 0.0 or r != r) else 0.0
    n2 = 2 * np.int64(np.rint(total))
    dof = n2 - min(n2, determined)
    return chi2, dof, dof <= 0 or chi2 <= table[max(dof, 0)]


@_inner
def _window_ok(increment, dof, wtable):
    """Segmenter._window_ok of one χ² increment."""
    return dof <= 0 or increment <= wtable[max(dof, 0)]


@_inner
def _difference(cum, e, z, row):
    for q in range(cum.shape[1]):
        row[q] = cum[e, q] - cum[z, q]


@_inner
def _prefixes(cum, c, off, s, lo, top, window_start, wtable, chi, dof, ok, row,
              d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w):
    """The fits of prefixes [s, lo + 1) .. [s, top + 1) of a run stored in the buffers (as
    split_batch._SplitBatch._window_failures of one request); returns the run-local buffer index
    (from s) of the first whose window test fails, -1 when all pass."""
    limit = -1
    for e in range(lo + 1, top + 1):
        _difference(cum, c + e, c + s, row)
        at = off + e - s - 1
        chi[at], dof[at], ok[at] = _fit(row, d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
        w = window_start[off + e - 1]
        at_w = off + max(w - s - 1, 0)  # the fit of [s, w)
        if limit < 0 and w > s and dof[at_w] > 0 and \
                not _window_ok(chi[at] - chi[at_w], dof[at] - dof[at_w], wtable):
            limit = e - s - 1
    return limit


@_inner
def _acceptable(cum, c, keep, time, off, a, b, m, min_duration, min_plots, min_radars):
    """_RunSplitter._acceptable of [a, b) (run-local) and its span: (ok, t_min, t_max)."""
    i, j = a, b - 1
    while i < b and not keep[off + i]:
        i += 1
    while j >= a and not keep[off + j]:
        j -= 1
    if i >= b or time[off + j] - time[off + i] < min_duration:
        return False, 0.0, 0.0
    k0, good = cum.shape[1] - m, 0
    for k in range(m):
        good += np.rint(cum[c + b, k0 + k] - cum[c + a, k0 + k]) >= min_plots
    return good >= min_radars, time[off + i], time[off + j]


@_jit
def _split_runs(cum, parts, offset, base, length, time, window_start, reason, fparams, iparams, lam_col,
                table, wtable, keep, chi, dof, ok):
    gate, window, min_duration, ridge = fparams[0], fparams[1], fparams[2], fparams[3]
    d, m, block0, growth, lookahead = iparams[0], iparams[1], iparams[2], iparams[3], iparams[4]
    min_plots, min_radars, mode = iparams[5], iparams[6], iparams[7]
    kk = cum.shape[1]
    pieces = np.empty((len(time), 4), np.int64)  # (run, a, b, reason code): at most one per plot
    span = np.empty((len(time), 2))
    stats = np.zeros(len(STATS) + 1, np.int64)  # + whether a trim was considered (the key exists)
    on, a_w, x_w, b_w = np.empty(d, np.bool_), np.empty((d, d)), np.empty(d), np.empty(d)
    row, row2 = np.empty(kk), np.empty(kk)
    count = 0
    for r in range(len(offset)):
        off, c, n = offset[r], base[r], length[r]
        keep[off:off + n] = True
        start, have_first, f_hi, f_block, f_limit = 0, False, 0, 0, -1
        while start < n:
            a = start
            # _RunSplitter._passing_end: prefixes [a, e) in growing blocks until a window fails
            hi, blk, limit = (f_hi, f_block, f_limit) if have_first else (a, block0, -1)
            while hi < n and limit < 0:
                top = min(n, hi + blk)
                limit = _prefixes(cum, c, off, a, hi, top, window_start, wtable, chi, dof, ok, row,
                                  d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
                hi, blk = top, blk * growth
            size = hi - a
            suspect = not (limit < 0 and ok[off + size - 1])
            end, j, incr, failed, has_w, w_chi, w_dof = n, 0, 0.0, 0, False, 0.0, 0
            if suspect:
                if limit < 0:
                    limit = size
                last = limit - 1
                while last > 0 and not ok[off + last]:  # [a, a + 1) always passes (dof 0)
                    last -= 1
                if limit < size and last == limit - 1:  # the window test failed first: back off
                    sw = window_start[off + a + limit]
                    iw = max(sw - a - 1, 0)
                    k_best, best = 0, chi[off + sw - a] - chi[off + sw - a - 1]
                    if best == best:  # np.argmax: the first maximum, or the first NaN
                        for i in range(1, limit + 1 - (sw - a)):
                            v = chi[off + sw - a + i] - chi[off + sw - a - 1 + i]
                            if v != v or v > best:
                                k_best, best = i, v
                                if v != v:
                                    break
                    end, j, incr, failed = sw, sw + k_best, best, a + 1 + limit
                    has_w, w_chi, w_dof = True, chi[off + iw], dof[off + iw]
                else:
                    j = a + 1 + last  # plot j breaks the χ² of [a, j)
                    end, incr, failed = j, chi[off + last + 1] - chi[off + last], j + 1
            # _outlier_request / _outlier: plot j a gross error if the fits without it pass
            stop = min(n, failed + lookahead)
            if suspect and not (incr <= gate) and stop != failed:
                for q in range(kk):
                    row[q] = cum[c + stop, q] - cum[c + a, q] - parts[off + j, q]
                outlier = _fit(row, d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)[2]
                if outlier and has_w:
                    for q in range(kk):
                        row2[q] = cum[c + failed, q] - cum[c + a, q] - parts[off + j, q]
                    chi1, dof1, _ = _fit(row2, d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
                    outlier = _window_ok(chi1 - w_chi, dof1 - w_dof, wtable)
                if outlier:
                    keep[off + j] = False
                    for e in range(j + 1, n + 1):
                        for q in range(kk):
                            cum[c + e, q] -= parts[off + j, q]
                    stats[0] += 1
                    have_first = False
                    continue
            # _trim_starts: 0 not acceptable, 1 nothing to trim, 2 starts a..w_end
            trim, w_end = 0, 0
            if _acceptable(cum, c, keep, time, off, a, end, m, min_duration, min_plots, min_radars)[0]:
                w_end = np.searchsorted(time[off:off + n], time[off + a] + window)
                trim = 1 if w_end >= end - 1 else 2
            if end < n:  # the next search's first block
                top = min(n, end + block0)
                f_limit = _prefixes(cum, c, off, end, end, top, window_start, wtable, chi, dof, ok, row,
                                    d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
                have_first, f_hi, f_block = True, top, block0 * growth
            else:
                have_first = False
            # _emit (with _trimmed)
            code = reason[r] if end == n else MANOEUVRE
            if code == MANOEUVRE:
                stats[1] += 1
            b = a
            if trim == 2:  # drop leading plots that the rest does not fit (the end of a turn)
                _difference(cum, c + end, c + w_end, row)
                chi_l, dof_l, _ = _fit(row, d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
                if dof_l > 0:
                    for s in range(a, w_end):
                        _difference(cum, c + end, c + s, row)
                        chi_s, dof_s, _ = _fit(row, d, m, lam_col, mode, min_plots, ridge, table, on, a_w, x_w, b_w)
                        if not _window_ok(chi_s - chi_l, dof_s - dof_l, wtable):
                            b = s + 1
            if trim != 0:
                stats[6] = 1
                for i in range(a, b):
                    stats[2] += keep[off + i]
            good, t_min, t_max = _acceptable(cum, c, keep, time, off, b, end, m, min_duration, min_plots,
                                             min_radars)
            if not good:
                stats[3] += 1
            else:
                pieces[count, 0], pieces[count, 1], pieces[count, 2], pieces[count, 3] = r, b, end, code
                span[count, 0], span[count, 1] = t_min, t_max
                count += 1
                stats[4] += 1
                for k in range(m):
                    stats[5] += np.int64(np.rint(cum[c + end, kk - m + k] - cum[c + b, kk - m + k]))
            start = end
    return pieces[:count], span[:count], stats


def split_runs(batch, reasons: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every run of a _SplitBatch split (its cum, keep and fit buffers are updated as the reference
    updates them); returns pieces (k, 4) [run, a, b, reason code] with a, b run-local, spans (k, 2)
    [s] of their kept plots, and the counters of STATS (+ whether a trim was considered)."""
    seg = batch.seg
    cfg, model = seg.config, seg.test_model
    lengths = np.diff(np.r_[batch.offset, len(batch.keep)]).astype(np.int64)
    top = np.array([2 * int(lengths.max(initial=0)) + 2])
    seg._threshold(top), seg._window_threshold(top)  # the quantile tables cover every dof
    from .gls import RIDGE
    from .run_splitter import _RunSplitter
    if model.is_paper:
        mode, lam_col = 0, np.ones(0, np.bool_)
    else:
        lam_col = np.array([k == "azimuth_bias" for k in model.kinds for _ in range(seg.m)])
        mode = 2 if model.has("time_bias") else 1
    fparams = np.array([seg._gate, cfg.manoeuvre_window, cfg.min_duration, RIDGE], dtype=float)
    iparams = np.array([seg.d, seg.m, _RunSplitter.BLOCK, _RunSplitter.GROWTH, cfg.outlier_lookahead,
                        cfg.min_plots_per_radar, cfg.min_radars, mode], dtype=np.int64)
    return _split_runs(batch.cum, batch.parts, batch.offset.astype(np.int64), batch.base.astype(np.int64), lengths,
                       np.ascontiguousarray(batch.raw["time"], dtype=float), batch.window_start,
                       reasons.astype(np.int64), fparams, iparams, lam_col, seg._threshold.table,
                       seg._window_threshold.table, batch.keep, batch.chi, batch.dof, batch.ok)


def warm_up() -> None:
    """_split_runs compiled (or loaded from the cache) on one run of three plots (kernels.warm_up)."""
    d, m = 5, 1
    k = d * d + d + 1 + m
    cum, parts = np.zeros((4, k)), np.zeros((3, k))
    i64 = lambda *v: np.array(v, dtype=np.int64)  # noqa: E731
    _split_runs(cum, parts, i64(0), i64(0), i64(3), np.arange(3.0), i64(0, 0, 0), i64(0),
                np.array([10.0, 5.0, 1.0, 1e-12]), i64(d, m, 16, 3, 2, 1, 1, 1), np.ones(1, np.bool_),
                np.ones(8), np.ones(8), np.ones(3, np.bool_), np.zeros(3), np.zeros(3, np.int64),
                np.zeros(3, np.bool_))
