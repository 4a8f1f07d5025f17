"""Compiled forms (numba) of the small-matrix loops of the segmenter and the GLS.

The numpy functions of gls.py stay the readable reference of each formula; where numba is
installed they call these kernels instead (tests compare the two routes: segments identical,
estimates within 1e-12 relative). Each kernel does per plot (or per fit) the arithmetic that
numpy spreads over dozens of whole-array passes and temporaries: for a few hundred flops per
plot, numpy's per-call and memory traffic costs dominated (profile in README, *Offline throughput*).

Compiled once per install: `cache=True` keeps the machine code in __pycache__ beside this file
(or numba's user cache when that is read-only); tools/bootstrap.sh compiles them (warm_up).
Without numba, or with RADAR_BIAS_KERNELS=0 in the environment, the numpy reference runs: the
results are the same to rounding, only slower (so a ROS install without python3-numba works).
"""

from __future__ import annotations

import importlib.util
import os
import time

import numpy as np

AVAILABLE = importlib.util.find_spec("numba") is not None
ENABLED = AVAILABLE and os.environ.get("RADAR_BIAS_KERNELS", "1") != "0"
_COMPILED: dict = {}


def _jit(fn):
    """fn compiled on its first call (numba is imported only then: ≈ 0.4 s, not paid by the
    commands that never reach a kernel); the plain function where numba is missing."""
    if not AVAILABLE:
        return fn

    def call(*args):
        compiled = _COMPILED.get(fn.__name__)
        if compiled is None:
            import numba

            _define_fma()
            compiled = _COMPILED[fn.__name__] = numba.njit(cache=True, nogil=True)(fn)
        return compiled(*args)
    call.__name__ = fn.__name__
    return call


def _fma(a, b, c):
    """a·b + c rounded once (the reference, where numba is missing, rounds twice)."""
    return a * b + c


def _define_fma() -> None:
    """_fma as LLVM's fused multiply-add: OpenBLAS's 2-term products (numpy's stacked matmul of
    gls.normal_from_rows) are fma(a1, b1, a0·b0) in HᵀH (but in some edge tiles of its kernels)
    and fma(a0, b0, a1·b1) in Hᵀy (measured on x86-64), so the kernel mostly rounds as the
    reference does; exactly so for the paper's model of up to 4 radars (D = 8)."""
    global _fma
    if getattr(_fma, "_is_intrinsic", False):
        return
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def fma(typingctx, a, b, c):
        sig = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, signature, args):
            f64 = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [f64], ir.FunctionType(f64, [f64, f64, f64]))
            return builder.call(fn, args)
        return sig, codegen
    fma._is_intrinsic = True
    _fma = fma


@_jit
def _normal_from_rows(h, y):
    n, _, d = h.shape
    info = np.empty((n, d, d))
    vec = np.empty((n, d))
    wsq = np.empty(n)
    for p in range(n):
        for i in range(d):
            for j in range(i, d):
                s = _fma(h[p, 1, i], h[p, 1, j], h[p, 0, i] * h[p, 0, j])
                info[p, i, j] = s
                info[p, j, i] = s
            vec[p, i] = _fma(h[p, 0, i], y[p, 0], h[p, 1, i] * y[p, 1])  # OpenBLAS's gemv order
        wsq[p] = y[p, 0] * y[p, 0] + y[p, 1] * y[p, 1]
    return info, vec, wsq


def normal_from_rows(h: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gls.normal_from_rows of one plot's two whitened rows each: h (..., 2, D), y (..., 2)."""
    lead, (r, d) = h.shape[:-2], h.shape[-2:]
    info, vec, wsq = _normal_from_rows(np.ascontiguousarray(h, dtype=float).reshape(-1, r, d),
                                       np.ascontiguousarray(y, dtype=float).reshape(-1, r))
    return info.reshape(lead + (d, d)), vec.reshape(lead + (d,)), wsq.reshape(lead)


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
                info[g, i, j] += _fma(h[p, 1, i], h[p, 1, j], h[p, 0, i] * h[p, 0, j])
            vec[g, i] += _fma(h[p, 0, i], y[p, 0], h[p, 1, i] * y[p, 1])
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
    rows added in their order (as the reference's stable sort + reduceat)."""
    a = np.asarray(a, dtype=float)
    flat = np.ascontiguousarray(a.reshape(len(a), -1))
    return _group_sums(flat, np.asarray(key, dtype=np.int64), int(count)).reshape((count,) + a.shape[1:])


@_jit
def _solve_quadratic(information, vector, on, ridge):
    """bᵀΛ⁻¹b of k fits, on the Jacobi-scaled Λ (unit diagonal where not on, + ridge), by LU
    with partial pivoting (as LAPACK's gesv)."""
    k, d = vector.shape
    quadratic = np.empty(k)
    a = np.empty((d, d))
    x = np.empty(d)
    s = np.empty(d)
    for f in range(k):
        for i in range(d):
            s[i] = 1.0 / np.sqrt(information[f, i, i]) if on[f, i] else 0.0
        for i in range(d):
            for j in range(d):
                a[i, j] = information[f, i, j] * (s[i] * s[j])
            a[i, i] += (0.0 if on[f, i] else 1.0) + ridge
            x[i] = vector[f, i] * s[i]
        rhs_x = 0.0
        b0 = x.copy()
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
        for i in range(d):
            rhs_x += b0[i] * x[i]
        quadratic[f] = rhs_x
    return quadratic


def solve_quadratic(information: np.ndarray, vector: np.ndarray, on: np.ndarray, ridge: float) -> np.ndarray:
    """bᵀŷ of the ridged, scaled solves of gls.fit_chi2 (k fits; on (k, D): unknowns with
    information, kept free); its χ² and dof are made by gls.fit_residual."""
    return _solve_quadratic(information, vector, on, float(ridge))


@_jit
def _prefix_sums(cum, base, lo, hi, a):
    n = 0
    for r in range(len(base)):
        n += hi[r] - lo[r] + 1
    out = np.empty((n, cum.shape[1]))
    o = 0
    for r in range(len(base)):
        z = base[r] + a[r]
        for e in range(base[r] + lo[r], base[r] + hi[r] + 1):
            for j in range(cum.shape[1]):
                out[o, j] = cum[e, j] - cum[z, j]
            o += 1
    return out


def prefix_sums(cum: np.ndarray, base: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Packed sums of the prefixes [a, lo) .. [a, hi] of each request: rows cum[base + e] −
    cum[base + a] for e in lo..hi, request after request (segmenter._SplitBatch._answer)."""
    return _prefix_sums(cum, *(np.ascontiguousarray(v, dtype=np.int64) for v in (base, lo, hi, a)))  # one signature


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
        info = np.eye(5)[None].repeat(2, axis=0)
        _solve_quadratic(info, np.ones((2, 5)), np.ones((2, 5), np.bool_), 1e-12)
        sums = np.ones((3, 7))
        _solve_quadratic(sums[:, :4].reshape(-1, 2, 2), sums[:, 4:6], np.ones((3, 2), np.bool_), 1e-12)
        z = np.zeros(1, np.int64)
        _prefix_sums(np.ones((4, 3)), z, z + 1, z + 2, z)
        _run_cumsums(np.ones((4, 3)), np.array([0, 1, 4], np.int64))
        _column_fsums(np.ones((3, 2)))
        _two_sum_rows(np.zeros(2), np.zeros(2), np.ones((3, 2)), -1.0)
    return time.perf_counter() - t0


if __name__ == "__main__":  # tools/bootstrap.sh: compile once per install
    print(f"radar_bias_ros kernels {'compiled' if AVAILABLE else 'not compiled (numba missing)'} "
          f"in {warm_up():.1f} s")
