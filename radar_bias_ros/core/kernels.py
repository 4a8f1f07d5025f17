"""Compiled forms (numba) of the small-matrix loops of the segmenter and the GLS.

The numpy functions of gls.py stay the readable reference of each formula; where numba is
installed they call these kernels instead. Both do the same IEEE operations in the same order
(no fma, no BLAS or LAPACK call on the compared paths, sums in index order), so the routes agree
bit for bit (test_kernels: segments, estimates, covariances). Each kernel does per plot (or per
fit) the arithmetic that numpy spreads over dozens of whole-array passes and temporaries: for a
few hundred flops per plot, numpy's per-call and memory traffic costs dominated (profile in
README, *Offline throughput*).

Compiled once per install, ahead of time: tools/bootstrap.sh builds them into one C extension
(kernel_aot: numba.pycc), which runs without numba. Where that module is not built for these
sources (an edit since the bootstrap, RADAR_BIAS_KERNELS=jit), numba's JIT compiles each on its
first call, `cache=True` keeping the machine code in __pycache__ beside this file (or numba's
user cache when that is read-only). Without numba, or with RADAR_BIAS_KERNELS=0 in the
environment, the numpy reference runs: the results are the same bits, only slower (so a ROS
install without python3-numba works).
"""

from __future__ import annotations

import importlib.util
import os
import time

import numpy as np

from . import kernel_aot

_MODE = os.environ.get("RADAR_BIAS_KERNELS", "1")
AOT = kernel_aot.LOADED and _MODE != "jit"
NUMBA = importlib.util.find_spec("numba") is not None
AVAILABLE = AOT or NUMBA
ENABLED = AVAILABLE and _MODE != "0"
BACKEND = "numpy" if not ENABLED else "aot" if AOT else "jit"  # what runs the kernels
_COMPILED: dict = {}
_PY: dict = {}


def _jit(fn):
    """fn compiled ahead of time (kernel_aot, behind its argument checks), else compiled by numba
    on its first call (numba is imported only then: ≈ 0.4 s, not paid by the commands that never
    reach a kernel); the plain function where numba is missing (also for the calls the checks
    refuse)."""
    _PY[fn.__name__] = fn

    def jit(*args):
        compiled = _COMPILED.get(fn.__name__)
        if compiled is None:
            import numba

            _define_inner(numba)
            compiled = _COMPILED[fn.__name__] = numba.njit(cache=True, nogil=True)(fn)
        return compiled(*args)
    jit.__name__ = fn.__name__
    route = jit if NUMBA else fn
    return (kernel_aot.checked(fn.__name__, route) if AOT else None) or route


def py_function(name: str):
    """The Python source function of kernel `name` (what numba compiles)."""
    return _PY[name]


_INNER: list = []


def _inner(fn):
    """fn is called from kernels (not from Python): it becomes a numba function in its module
    before the first kernel that may call it is compiled."""
    _INNER.append(fn)
    return fn


def _define_inner(numba) -> None:
    for fn in _INNER:
        if not hasattr(fn.__globals__[fn.__name__], "py_func"):
            fn.__globals__[fn.__name__] = numba.njit(cache=True, nogil=True)(fn)


@_jit
def _normal_from_rows(h, y):
    n, _, d = h.shape
    info = np.empty((n, d, d))
    vec = np.empty((n, d))
    wsq = np.empty(n)
    for p in range(n):  # as the reference: 2 products, 1 addition (numba contracts no fma unasked)
        for i in range(d):
            for j in range(i, d):
                s = h[p, 0, i] * h[p, 0, j] + h[p, 1, i] * h[p, 1, j]
                info[p, i, j] = s
                info[p, j, i] = s
            vec[p, i] = h[p, 0, i] * y[p, 0] + h[p, 1, i] * y[p, 1]
        wsq[p] = y[p, 0] * y[p, 0] + y[p, 1] * y[p, 1]
    return info, vec, wsq


def normal_from_rows(h: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gls.normal_from_rows of one plot's two whitened rows each: h (..., 2, D), y (..., 2)."""
    lead, (r, d) = h.shape[:-2], h.shape[-2:]
    info, vec, wsq = _normal_from_rows(np.ascontiguousarray(h, dtype=float).reshape(-1, r, d),
                                       np.ascontiguousarray(y, dtype=float).reshape(-1, r))
    return info.reshape(lead + (d, d)), vec.reshape(lead + (d,)), wsq.reshape(lead)


@_jit
def _plot_rows(e1, e2, t, radar, rng, site, wr, sf, codes, m, velocity, track):
    n = len(t)
    h = np.zeros((n, 2, 4 + m * len(codes)))
    y = np.empty((n, 2))
    for p in range(n):  # each entry as gls.normal_equations_batch / _bias_rows compute it
        w_r = wr[p]
        w_a = 1.0 / (sf[p] * rng[p])
        tr, ta = t[p] * w_r, t[p] * w_a
        for a in range(2):
            h[p, 0, a] = e1[p, a] * w_r
            h[p, 0, 2 + a] = e1[p, a] * tr
            h[p, 1, a] = e2[p, a] * w_a
            h[p, 1, 2 + a] = e2[p, a] * ta
        for c in range(len(codes)):
            code = codes[c]
            if code == 0:  # azimuth_bias
                r_row, a_row = 0.0, 1.0 / sf[p]
            elif code == 1:  # range_bias
                r_row, a_row = w_r, 0.0
            elif code == 2:  # range_gain
                r_row, a_row = w_r * (track[p] if len(track) else rng[p]), 0.0
            else:  # time_bias; + 0.0: numpy's sum of two -0.0 is +0.0
                r_row = -(e1[p, 0] * velocity[p, 0] + e1[p, 1] * velocity[p, 1] + 0.0) * w_r
                a_row = -(e2[p, 0] * velocity[p, 0] + e2[p, 1] * velocity[p, 1] + 0.0) * w_a
            for k in range(m):
                one = 1.0 if k == radar[p] else 0.0  # x·0 keeps the sign of x, as numpy's x·False
                h[p, 0, 4 + c * m + k] = r_row * one
                h[p, 1, 4 + c * m + k] = a_row * one
        y[p, 0] = (e1[p, 0] * site[p, 0] + e1[p, 1] * site[p, 1] + 0.0 + rng[p]) * w_r
        y[p, 1] = (e2[p, 0] * site[p, 0] + e2[p, 1] * site[p, 1] + 0.0) * w_a
    return h, y


KIND_CODES = {"azimuth_bias": 0, "range_bias": 1, "range_gain": 2, "time_bias": 3}


def plot_rows(e1, e2, t, radar, rng, sites, inv_sigma_range, sigma_azimuth, kinds, m, velocity, track):
    """The whitened rows h (..., 2, 4 + P), y (..., 2) of gls.normal_equations_batch, one pass per
    plot instead of a dozen whole-array ones: plots (...) with e1, e2 (..., 2) from the de-rotated
    azimuth, t = time − t0 [s], kinds the model's (codes KIND_CODES), velocity (..., 2) or None,
    track range (...) or None."""
    shape = np.shape(t)
    flat = lambda a, k=(): np.ascontiguousarray(np.broadcast_to(a, shape + k), dtype=float).reshape((-1,) + k)  # noqa: E731
    radar = np.ascontiguousarray(np.broadcast_to(radar, shape), dtype=np.int64).reshape(-1)
    codes = np.array([KIND_CODES[k] for k in kinds], dtype=np.int64)
    h, y = _plot_rows(flat(e1, (2,)), flat(e2, (2,)), flat(t), radar, flat(rng), sites[radar],
                      inv_sigma_range[radar], sigma_azimuth[radar], codes, int(m),
                      np.zeros((0, 2)) if velocity is None else flat(velocity, (2,)),
                      np.zeros(0) if track is None else flat(track))
    return h.reshape(shape + h.shape[1:]), y.reshape(shape + (2,))


@_jit
def _grouped_normal_from_rows(h, y, key, count):
    _, _, d = h.shape
    info = np.zeros((count, d, d))
    vec = np.zeros((count, d))
    wsq = np.zeros(count)
    for p in range(h.shape[0]):  # each plot as _normal_from_rows, added in plot order
        g = key[p]
        for i in range(d):
            if h[p, 0, i] == 0.0 and h[p, 1, i] == 0.0:
                continue  # a column of another radar: adds exact zeros
            for j in range(d):
                info[g, i, j] += h[p, 0, i] * h[p, 0, j] + h[p, 1, i] * h[p, 1, j]
            vec[g, i] += h[p, 0, i] * y[p, 0] + h[p, 1, i] * y[p, 1]
        wsq[g] += y[p, 0] * y[p, 0] + y[p, 1] * y[p, 1]
    return info, vec, wsq


def grouped_normal_from_rows(h: np.ndarray, y: np.ndarray, key: np.ndarray, count: int
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gls.grouped_normal_from_rows: each plot's HᵀH, Hᵀy, yᵀy (h (L, 2, D), y (L, 2)) added to
    its key's sums (count,), in plot order, without storing the per-plot matrices."""
    return _grouped_normal_from_rows(np.ascontiguousarray(h, dtype=float), np.ascontiguousarray(y, dtype=float),
                                     np.asarray(key, dtype=np.int64), int(count))


@_jit
def _group_sums(a, key, count):
    out = np.zeros((count, a.shape[1]))
    for i in range(a.shape[0]):
        k = key[i]
        for j in range(a.shape[1]):
            out[k, j] += a[i, j]
    return out


def group_sums(a: np.ndarray, key: np.ndarray, count: int) -> np.ndarray:
    """gls.group_sums: sums of rows of a (N, ...) by integer key (N,) in [0, count), each key's
    rows added to 0.0 in their order (as the reference's np.add.at)."""
    a = np.asarray(a, dtype=float)
    flat = np.ascontiguousarray(a.reshape(len(a), -1))
    return _group_sums(flat, np.asarray(key, dtype=np.int64), int(count)).reshape((count,) + a.shape[1:])


@_inner
def _quadratic(information, vector, on, ridge, a, x, b0):
    """bᵀΛ⁻¹b of one fit, on the Jacobi-scaled Λ (D, D) (unit diagonal where not on, + ridge), by LU
    with partial pivoting, in gls._lu_quadratic's order; a (D, D), x, b0 (D,): work space."""
    d = len(vector)
    for i in range(d):
        b0[i] = 1.0 / np.sqrt(information[i, i]) if on[i] else 0.0  # the scales s, for a moment
    for i in range(d):
        for j in range(d):
            a[i, j] = information[i, j] * (b0[i] * b0[j])
        a[i, i] += (0.0 if on[i] else 1.0) + ridge
    for i in range(d):
        x[i] = vector[i] * b0[i]
        b0[i] = x[i]
    for c in range(d):  # LU with partial pivoting, applied to the right-hand side on the fly
        p = c
        big = abs(a[c, c])
        for i in range(c + 1, d):
            if abs(a[i, c]) > big:
                big, p = abs(a[i, c]), i
        if p != c:
            for j in range(d):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            x[c], x[p] = x[p], x[c]
        piv = a[c, c]
        for i in range(c + 1, d):
            l = a[i, c] / piv
            if l != 0.0:
                for j in range(c + 1, d):
                    a[i, j] -= l * a[c, j]
                x[i] -= l * x[c]
    for i in range(d - 1, -1, -1):
        t = x[i]
        for j in range(i + 1, d):
            t -= a[i, j] * x[j]
        x[i] = t / a[i, i]
    rhs_x = 0.0
    for i in range(d):
        rhs_x += b0[i] * x[i]
    return rhs_x


@_jit
def _solve_quadratic(information, vector, on, ridge):
    k, d = vector.shape
    quadratic = np.empty(k)
    a, x, b0 = np.empty((d, d)), np.empty(d), np.empty(d)
    for f in range(k):
        quadratic[f] = _quadratic(information[f], vector[f], on[f], ridge, a, x, b0)
    return quadratic


def solve_quadratic(information: np.ndarray, vector: np.ndarray, on: np.ndarray, ridge: float) -> np.ndarray:
    """bᵀŷ of the ridged, scaled solves of gls.fit_chi2 (k fits; on (k, D): unknowns with
    information, kept free); its χ² and dof are made by gls.fit_residual."""
    return _solve_quadratic(information, vector, on, float(ridge))


@_jit
def _paper_residual(weighted_sq, quadratic, plot_count, motion):
    k, m = plot_count.shape
    chi2 = np.empty(k)
    dof = np.empty(k, np.int64)
    for f in range(k):
        total, seen = 0.0, 0
        for j in range(m):
            total += plot_count[f, j]  # whole numbers: exact in any order
            seen += plot_count[f, j] > 0.5
        n2 = 2 * np.int64(np.rint(total))
        x = weighted_sq[f] - quadratic[f]
        chi2[f] = x if (x > 0.0 or x != x) else 0.0  # np.maximum(x, 0.0): NaN kept, -0.0 -> 0.0
        dof[f] = n2 - min(n2, motion + (seen if seen >= 2 else 0))
    return chi2, dof


def paper_residual(weighted_sq: np.ndarray, quadratic: np.ndarray, plot_count: np.ndarray, motion: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """gls.fit_chi2's χ² and dof for the paper's model in one pass: fit_residual with the unknowns
    determined counted by rule (motion + radars seen, if >= 2)."""
    return _paper_residual(np.ascontiguousarray(weighted_sq, dtype=float), np.ascontiguousarray(quadratic, dtype=float),
                           np.ascontiguousarray(plot_count, dtype=float), int(motion))


@_jit
def _run_cumsums(parts, bounds):
    runs = len(bounds) - 1
    cum = np.zeros((parts.shape[0] + runs, parts.shape[1]))
    for r in range(runs):
        for i in range(bounds[r], bounds[r + 1]):
            o = i + r + 1
            for j in range(parts.shape[1]):
                cum[o, j] = cum[o - 1, j] + parts[i, j]
    return cum


def run_cumsums(parts: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Cumulative sums of the rows of parts (N, K) within each run [bounds[r], bounds[r+1]),
    each run's after a zero row: (N + runs, K) (segmenter._SplitBatch's layout, as np.cumsum)."""
    return _run_cumsums(np.ascontiguousarray(parts), np.asarray(bounds, dtype=np.int64))


@_jit
def _take_runs(floats, ints, size, where, lo, counts):
    run = ints[0]
    bounds = np.zeros(len(counts) + 1, np.int64)
    for i in range(size):
        r = run[i] - lo
        if 0 <= r < len(where) and where[r] >= 0:
            bounds[where[r] + 1] += 1
    for r in range(len(counts)):
        bounds[r + 1] += bounds[r]
    n = bounds[len(counts)]
    out_f = np.empty((floats.shape[0], n))
    out_i = np.empty((ints.shape[0], n), np.int64)
    fill = bounds[:-1].copy()
    kept = 0
    for i in range(size):  # a taken plot to its run's place (store order within a run), the rest moved up
        r = run[i] - lo
        w = where[r] if 0 <= r < len(where) else -1
        if w >= 0:
            o = fill[w]
            fill[w] += 1
            for c in range(floats.shape[0]):
                out_f[c, o] = floats[c, i]
            for c in range(ints.shape[0]):
                out_i[c, o] = ints[c, i]
        else:
            for c in range(floats.shape[0]):
                floats[c, kept] = floats[c, i]
            for c in range(ints.shape[0]):
                ints[c, kept] = ints[c, i]
            kept += 1
    return out_f, out_i, bounds, kept


def take_runs(floats: np.ndarray, ints: np.ndarray, size: int, ids: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """run_store._RunStore.take in one pass: the columns floats (C, capacity) and ints (J, capacity,
    ints[0] the run id) of the first `size` plots whose run is in ids, run after run in the order
    of ids (each in store order): (C, taken), (J, taken); the run bounds (len(ids) + 1,); the
    plots left moved to the front of floats and ints in place, and their count."""
    ids = np.asarray(ids, dtype=np.int64)
    lo = int(ids.min())
    where = np.full(int(ids.max()) - lo + 1, -1, dtype=np.int64)
    where[ids - lo] = np.arange(ids.size)
    return _take_runs(floats, ints, int(size), where, lo, np.zeros(ids.size, np.int64))


@_jit
def _window_starts(time, bounds, window):
    out = np.empty(len(time), np.int64)
    for r in range(len(bounds) - 1):
        a, b = bounds[r], bounds[r + 1]
        j = a
        for i in range(a, b):  # times ascend within a run: the start only moves forward
            x = time[i] - window
            while j < b and time[j] < x:
                j += 1
            out[i] = j - a
    return out


def window_starts(time: np.ndarray, bounds: np.ndarray, window: float) -> np.ndarray:
    """Per plot of runs [bounds[r], bounds[r+1]) (times ascending in each), the run-local index of
    the first plot of its run at or after time − window: np.searchsorted(t, t − window, "left")
    of every run at once (split_batch._SplitBatch.window_start)."""
    return _window_starts(np.ascontiguousarray(time, dtype=float), np.asarray(bounds, dtype=np.int64), float(window))


@_jit
def _column_fsums(at):
    c, n = at.shape  # one column of the caller's array per row here
    out = np.empty(c)
    p = np.empty(128)  # non-overlapping partials: at most ≈ 2098 / 53 of them
    for col in range(c):  # CPython's math.fsum (Modules/mathmodule.c), finite inputs
        m = 0
        for r in range(n):
            x = at[col, r]
            i = 0
            for j in range(m):
                y = p[j]
                if abs(x) < abs(y):
                    x, y = y, x
                hi = x + y
                lo = y - (hi - x)
                if lo != 0.0:
                    p[i] = lo
                    i += 1
                x = hi
            m = i
            if x != 0.0:
                p[m] = x
                m += 1
        hi = 0.0
        if m > 0:
            m -= 1
            hi = p[m]
            lo = 0.0
            while m > 0:
                x = hi
                m -= 1
                y = p[m]
                hi = x + y
                lo = y - (hi - x)
                if lo != 0.0:
                    break
            if m > 0 and ((lo < 0.0 and p[m - 1] < 0.0) or (lo > 0.0 and p[m - 1] > 0.0)):
                y = lo * 2.0
                x = hi + y
                if y == x - hi:
                    hi = x
        out[col] = hi
    return out


def column_fsums(a: np.ndarray) -> np.ndarray:
    """math.fsum of every column of a (N, C): the correctly rounded sums (so equal to math.fsum's
    bit for bit); math.fsum itself where a partial overflows (it raises then, as before)."""
    a = np.asarray(a, dtype=float)
    out = _column_fsums(np.ascontiguousarray(a.T))
    if not np.all(np.isfinite(out)):
        import math

        return np.array([math.fsum(c) for c in a.T])
    return out


@_jit
def _two_sum_rows(total, comp, rows, sign):
    for r in range(rows.shape[0]):  # information._two_sum, row after row
        for j in range(rows.shape[1]):
            x = sign * rows[r, j]
            t = total[j]
            s = t + x
            bb = s - t
            comp[j] += (t - (s - bb)) + (x - bb)
            total[j] = s


def two_sum_rows(total: np.ndarray, comp: np.ndarray, rows: np.ndarray, sign: float) -> None:
    """information._two_sum of sign·rows[r] into total + comp (K,), in place, for r in order."""
    _two_sum_rows(total, comp, np.ascontiguousarray(rows, dtype=float), float(sign))


def warm_up() -> float:
    """Compile (or load from the cache) every kernel on tiny inputs; seconds it took."""
    t0 = time.perf_counter()
    if AVAILABLE:
        h, y = np.ones((2, 2, 5)), np.ones((2, 2))
        _normal_from_rows(h, y)
        _group_sums(np.ones((3, 2)), np.array([0, 1, 0], np.int64), 2)
        _grouped_normal_from_rows(h, y, np.array([0, 0], np.int64), 1)
        one, two, k = np.ones(1), np.ones((1, 2)), np.zeros(1, np.int64)
        _plot_rows(two, two, one, k, one, two, one, one, np.arange(4), 1, two, one)
        _plot_rows(two, two, one, k, one, two, one, one, k, 1, np.zeros((0, 2)), np.zeros(0))
        info = np.eye(5)[None].repeat(2, axis=0)
        _solve_quadratic(info, np.ones((2, 5)), np.ones((2, 5), np.bool_), 1e-12)
        sums = np.ones((3, 7))
        _solve_quadratic(sums[:, :4].reshape(-1, 2, 2), sums[:, 4:6], np.ones((3, 2), np.bool_), 1e-12)
        z = np.zeros(1, np.int64)
        _paper_residual(np.ones(3), np.ones(3), np.ones((3, 2)), 4)
        _run_cumsums(np.ones((4, 3)), np.array([0, 1, 4], np.int64))
        _column_fsums(np.ones((3, 2)))
        _window_starts(np.ones(3), np.array([0, 1, 3], np.int64), 1.0)
        _take_runs(np.ones((3, 4)), np.zeros((2, 4), np.int64), 3, np.zeros(1, np.int64), 0, np.zeros(1, np.int64))
        _two_sum_rows(np.zeros(2), np.zeros(2), np.ones((3, 2)), -1.0)
        _warm_up_merge()
        from .split_kernel import warm_up as warm_up_split
        warm_up_split()
    return time.perf_counter() - t0


@_jit
def _merge_messages(time, radar, bounds, arrival, stamp, source, known, m0, clock, watermark, last_arrival,
                    newest, ref, n_ref, settings, keep, check, event_msg, event_bound, event_newest, decided, out):
    max_lateness, slack, step, max_jump, horizon, quantum = settings[0], settings[1], settings[2], \
        settings[3], settings[4], settings[5]
    radars = len(watermark)
    latest, first, frontier = clock[0], clock[1], clock[2]
    n = n_ref[0]
    events = late = reset = keyed = 0
    fresh = np.empty(radars)
    w = np.empty(radars)
    waited = np.empty(radars, np.bool_)
    stop = len(arrival)
    for m in range(m0, len(arrival)):
        # push(): the checks first, so a message the fast path cannot take leaves no trace
        a = latest if np.isnan(arrival[m]) else max(arrival[m], latest)  # NaN: no clock reading
        if not np.isfinite(a):
            stop = m
            break
        lead = -np.inf
        for k in range(radars):
            lead = max(lead, watermark[k])
        s, e = bounds[m], bounds[m + 1]
        for k in range(radars):
            fresh[k] = newest[k]
        ok = True
        for i in range(s, e):
            if lead > -np.inf and time[i] > lead + max_jump:  # a time jump: TimeJumpGuard decides
                ok = False
            if time[i] > fresh[radar[i]]:
                fresh[radar[i]] = time[i]
        for i in range(s, e):  # stale, not below: may re-send a held plot
            if time[i] < fresh[radar[i]] - horizon and not time[i] < frontier:
                ok = False
        if not ok:
            stop = m
            break
        first = min(first, a)
        if e > s:
            keyed = 1
            if lead > -np.inf:
                reset = 1
        for k in range(radars):
            newest[k] = fresh[k]
        kept = 0
        src = source[m]
        for i in range(s, e):
            r = radar[i]
            if time[i] < frontier:  # below: late when stale, else the caller looks for a released original
                keep[i] = False
                if time[i] < fresh[r] - horizon:
                    late += 1
                else:
                    check[i] = True
                continue
            keep[i] = True
            kept += 1
            if time[i] > watermark[r]:
                watermark[r] = time[i]
            known[src, r] = True
            last_arrival[r] = a
        if kept == 0 and np.isfinite(stamp[m]) and lead > -np.inf and stamp[m] <= lead + max_jump:
            for k in range(radars):  # an empty message: its header stamp is evidence
                if known[src, k]:
                    watermark[k] = max(watermark[k], stamp[m])
                    last_arrival[k] = a
        latest = a
        c = 0  # _note_reference: the upper median of the finite watermarks
        for k in range(radars):
            if np.isfinite(watermark[k]):
                w[c] = watermark[k]
                c += 1
        if c > 0:
            median = np.sort(w[:c])[c // 2]
            if not (n > 0 and median <= ref[n - 1, 1]):
                if n > 0 and a - ref[n - 1, 0] < quantum:
                    ref[n - 1, 1] = median
                else:
                    ref[n, 0] = a
                    ref[n, 1] = median
                    n += 1
        # release(): waited(), _prune(), the new frontier
        for k in range(radars):
            silent = latest - max(last_arrival[k], first)
            idx = np.searchsorted(ref[:n, 1], watermark[k], side="right")
            behind = latest - ref[min(idx, max(n - 1, 0)), 0] if idx < n else 0.0
            lag = max(ref[n - 1, 1] - watermark[k], 0.0) if n > 0 else 0.0
            waited[k] = not (max(silent, behind) > max_lateness and lag > max_lateness)
        if n >= 256:
            reporting = False
            low = np.inf
            for k in range(radars):
                if latest - max(last_arrival[k], first) <= max_lateness:
                    reporting = True
                    low = min(low, watermark[k])
            if reporting:
                cut = np.searchsorted(ref[:n, 1], low, side="right")
                if cut > n // 2:
                    ref[:n - cut] = ref[cut:n].copy()
                    n -= cut
        lowest = np.inf
        for k in range(radars):
            decided[k] = waited[k]
            if waited[k]:
                lowest = min(lowest, watermark[k])
        if lowest != np.inf and lowest != -np.inf:
            bound = np.floor((lowest - slack) / step) * step
            if bound > frontier:
                frontier = bound
                event_msg[events] = m
                event_bound[events] = bound
                event_newest[events, :] = newest
                events += 1
    clock[0], clock[1], clock[2] = latest, first, frontier
    n_ref[0] = n
    out[0], out[1], out[2], out[3], out[4] = stop, events, late, reset, keyed


def merge_messages(time, radar, bounds, arrival, stamp, source, known, m0, clock, watermark, last_arrival,
                   newest, ref, n_ref, settings, keep, check, event_msg, event_bound, event_newest, decided,
                   out) -> None:
    """merge.EventTimeMerge.push() then release() for messages m0, m0+1, .. (plots time/radar,
    bounds (K+1,) their offsets, arrival/stamp/source per message; known (sources, M) the radars
    seen on each source) up to the first one it cannot decide alone (stop, out[0]): a time jump,
    a stale plot that may re-send a held one, a non-finite arrival. Updates the state arrays
    (clock: latest, first arrival, frontier; watermark, last_arrival, newest, ref, n_ref) in
    place; keep: the plots taken; check: those below the frontier, not stale (duplicate if they
    re-send a released plot, else late); the releases (out[1] of them): message, bound, newest
    then; out[2] plots counted late, out[3] a time-jump check passed, out[4] a message with plots."""
    _merge_messages(time, radar, bounds, arrival, stamp, source, known, np.int64(m0), clock, watermark,
                    last_arrival, newest, ref, n_ref, settings, keep, check, event_msg, event_bound,
                    event_newest, decided, out)


def _warm_up_merge() -> None:
    one, two = np.ones(1), np.ones(2)
    out = np.zeros(5, np.int64)
    merge_messages(one, np.zeros(1, np.int64), np.array([0, 1], np.int64), two[:1], one * np.nan,
                   np.zeros(1, np.int64), np.zeros((1, 1), np.bool_), 0, np.array([-np.inf, np.inf, -np.inf]),
                   -np.inf * one, -np.inf * one, -np.inf * one, np.empty((4, 2)), np.zeros(1, np.int64),
                   np.array([5.0, 2.0, 1.0, np.inf, 30.0, 1e-3]), np.zeros(1, np.bool_), np.zeros(1, np.bool_),
                   np.zeros(1, np.int64),
                   np.zeros(1), np.zeros((1, 1)), np.zeros(1, np.bool_), out)


if __name__ == "__main__":  # tools/bootstrap.sh: compile once per install
    print(f"radar_bias_ros kernels {'compiled' if AVAILABLE else 'not compiled (numba missing)'} "
          f"in {warm_up():.1f} s")
