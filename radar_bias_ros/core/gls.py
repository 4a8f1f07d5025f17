"""GLS of one straight segment and its information about the azimuth biases (paper eqs. 1–5).

Plot i of radar k (eq. 1), with x_i = x0 + v0 t_i on a straight leg:

    z_i = x_i + σr_k e1_k w1 + σφ_k r_k e2_k w2 + r_k λ_k e2_k,

so z_i = C_i y + D_k w with y = (x0, y0, vx, vy, λ_1..λ_M), C_i = [I, t_i I | r_k e2_k in column
4+k] and D_k = [e1_k e2_k]·diag(σr_k, σφ_k r_k). The GLS (eq. 5) is P⁻¹ = Σ C_iᵀ W_i C_i,
ŷ = P Σ C_iᵀ W_i z_i with W_i = (D_k D_kᵀ)⁻¹ = e1e1ᵀ/σr² + e2e2ᵀ/(σφ r)².

Computed in whitened form: each plot gives two rows, its range row (e1ᵀ z/σr) and its
azimuth row (e2ᵀ z/(σφ r)); r, e1, e2 are taken at the plot's own (de-rotated) position,
where e2ᵀ(z − site) = 0 exactly, so the azimuth row is e2·site/(σφ ρ) and the λ_k entry is 1/σφ_k.

Segments share λ but not (x0, v0): `NormalEquations.eliminate` removes the motion block by
the Schur complement and returns `SegmentInformation` about the absolute λ, which adds over
segments exactly (information form).

A segment seen by a single radar carries no information about its λ: turning a straight
uniform track about the only site gives another straight uniform track. Such segments (and
radars without plots) keep λ at the reference, report it as not observable and add zero
information. State time origin: t0 [s]; positions [m], velocities [m/s], biases [rad].

Beyond the paper (model.BiasModel: which kinds are estimated), the bias unknowns θ get one
column per radar and kind in the whitened rows of a plot of radar k:
    λ_k  azimuth row 1/σφ_k               (as above)
    b_k  range row   1/σr_k               (measured range = (1 + g)·r + b)
    g_k  range row   r̄/σr_k               (r̄ range of the fitted track, else the measured ρ)
    τ_k  both rows   −(e·v̄)/σ             (stamp = time + τ: x = x0 + v0 (t̃ − τ) ≈ x0 + v0 t̃ − v̄ τ)
The τ column is bilinear in v0: it is linearised about a velocity v̄ given per plot (the
segment's own fitted velocity, iterated: segment_information, segmenter), so the
neglected term (v0 − v̄)·τ is the velocity's estimation error times τ. Likewise the g
column takes the range r̄ of the segment's fitted track, not the measured ρ: ρ carries the
range noise that the range row's y carries too, and once b and the motion are fitted that
noise is much of what is left of the column (errors in variables: g, then τ, biased by many σ).
Rows without bias
columns (e.g. an unbiased reference's (x − x0 − v0 t)/σ per axis) enter through
normal_from_rows like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .geometry import plane_range, unit_vectors
from .model import PAPER, BiasModel
from .network import Network
from .plots import PlotBatch
from .validation import plot_faults

MOTION = 4  # x0, y0, vx, vy
EIG_RTOL = 1e-10  # null space of a diagonally scaled information: eigenvalue <= EIG_RTOL · largest
NULL_TOL = 1e-6  # e_k is in range(I) when its component in that null space is below this
SEGMENT_RTOL = 1e-10  # eigenvalues of a segment's scaled λ information below this are rounding noise
RIDGE = 1e-12  # added to the unit diagonal of the scaled normal matrix (fit_chi2): keeps degenerate fits solvable


# --------------------------------------------------------------------------------------------
# Linear algebra shared with information.py
# --------------------------------------------------------------------------------------------

@dataclass
class EstimableSolution:
    """Minimum-norm GLS solution of Λ y = b with estimability.

    solution (n,) and covariance (n, n): NaN for the non-estimable components (rows/columns);
    estimable (n,) bool: e_k ∈ range(Λ); rank: numerical rank; quadratic: bᵀ Λ⁺ b.
    """

    solution: np.ndarray
    covariance: np.ndarray
    estimable: np.ndarray
    rank: int
    quadratic: float


def _swap(a: np.ndarray) -> np.ndarray:
    """Transpose of each matrix in a stack (..., n, n)."""
    return np.swapaxes(a, -1, -2)


def _block(a: np.ndarray, rows: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
    """a[:, rows, cols] of a stack (S, D, D), or a[:, rows] of (S, D), as a new row-major stack.

    np.take lays every result out the same way for any S, where fancy indexing makes the stack
    axis the fastest for S > 1 only: small products are rounded differently per layout (BLAS
    kernels), and a segment must get the same bits alone (NormalEquations.eliminate) as in any
    batch (segmenter, --jobs shares)."""
    out = np.take(a, rows, axis=1)
    return out if cols is None else np.take(out, cols, axis=2)


def _scaled_eigh(information: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigen-decomposition of a stack of Λ (..., n, n) after Jacobi scaling s Λ s, s = diag(Λ)^-½.

    Rows with Λ_kk <= 0 get s_k = 0 (they decouple with eigenvalue 0). Returns (s, w, Q): scales
    (..., n), eigenvalues ascending (..., n), eigenvectors (..., n, n). The scaling makes the
    relative tolerances independent of the units of the unknowns.
    """
    a = 0.5 * (information + _swap(information))
    d = np.diagonal(a, axis1=-2, axis2=-1)
    on = d > 0
    s = on / np.sqrt(np.where(on, d, 1.0))
    w, q = np.linalg.eigh(a * s[..., :, None] * s[..., None, :])
    return s, w, q


def _scaled_pinv(s: np.ndarray, w: np.ndarray, q: np.ndarray, rtol: float = EIG_RTOL
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-inverse (..., n, n) of PSD matrices from their _scaled_eigh, and the kept mask (..., n):
    eigenvalues <= rtol · largest are the numerical null space (dropped)."""
    keep = w > rtol * np.maximum(w[..., -1:], 0.0)
    qk = q * keep[..., None, :]
    pinv = ((qk / np.where(keep, w, np.inf)[..., None, :]) @ _swap(qk)) * s[..., :, None] * s[..., None, :]
    return pinv, keep


def estimable_solve(information: np.ndarray, vector: np.ndarray, rtol: float = EIG_RTOL,
                    null_tol: float = NULL_TOL) -> EstimableSolution:
    """Solve the normal equations Λ y = b (n×n, n) where Λ may be singular.

    y_k is estimable iff e_k ∈ range(Λ): the component of e_k in the numerical null space of the
    scaled Λ (eigenvalues <= rtol · largest) is below null_tol. For estimable components the
    pseudo-inverse gives the BLUE and its covariance (Λ⁺)_kl; the others are NaN.
    """
    information = np.asarray(information, dtype=float)
    n = information.shape[0]
    sol, cov = np.full(n, np.nan), np.full((n, n), np.nan)
    est = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(np.diag(information) > 0)
    if idx.size == 0:
        return EstimableSolution(sol, cov, est, 0, 0.0)
    s, w, q = _scaled_eigh(information[np.ix_(idx, idx)])
    pinv, keep = _scaled_pinv(s, w, q, rtol)
    x = pinv @ vector[idx]
    ok = np.sqrt(np.sum(q[:, ~keep] ** 2, axis=1)) < null_tol
    sub = idx[ok]
    sol[sub] = x[ok]
    cov[np.ix_(sub, sub)] = pinv[np.ix_(ok, ok)]
    est[sub] = True
    return EstimableSolution(sol, cov, est, int(keep.sum()), float(vector[idx] @ x))


def fit_residual(weighted_sq, quadratic, plot_count, determined) -> tuple[np.ndarray, np.ndarray]:
    """χ² = zᵀWz − bᵀΛ⁺b (clipped at 0 against rounding) and dof = 2N − (unknowns determined) of
    fits given by zᵀWz (k,) or scalar, bᵀΛ⁺b = bᵀŷ at their GLS solution, plot counts (k, M) or
    (M,), and the unknowns each determines: its rank, or a count by rule (fit_chi2). Every fit's
    χ² and dof (segmenter tests, eliminate_batch, NormalEquations, referenced segments) is made here."""
    n2 = 2 * np.rint(np.sum(plot_count, axis=-1)).astype(np.int64)
    return np.maximum(weighted_sq - quadratic, 0.0), n2 - np.minimum(n2, determined)


def _lu_quadratic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """bᵀa⁻¹b of k systems a (k, D, D), b (k, D): LU with partial pivoting, column after column,
    each sum in index order, as kernels.solve_quadratic rounds, bit for bit (np.linalg.solve's
    LAPACK orders its sums as its build chooses: χ² differed by ulps of zᵀWz, enough to flip a
    χ² test that falls within them of its threshold, and so a segment)."""
    k, d = b.shape
    ab = np.concatenate((a, b[:, :, None]), axis=2)  # [a | b]: b's rows swapped and reduced with a's
    fits = np.arange(k)
    with np.errstate(divide="ignore", invalid="ignore"):
        for c in range(d):
            p = c + np.abs(ab[:, c:, c]).argmax(axis=1)  # the first of the largest, as the kernel's strict >
            ab[fits, c], ab[fits, p] = ab[fits, p], ab[fits, c]
            l = ab[:, c + 1:, c, None] / ab[:, c, None, c, None]
            rest = ab[:, c + 1:, c + 1:]
            # rows with l = 0 are skipped, as by the kernel (−0.0 − 0·y would be +0.0)
            rest[...] = np.where(l != 0.0, rest - l * ab[:, c, None, c + 1:], rest)
        x = ab[:, :, d]
        for i in range(d - 1, -1, -1):  # back substitution: x_i − a_i,i+1 x_i+1 − … in index order
            terms = np.concatenate((x[:, i, None], -(ab[:, i, i + 1:d] * x[:, i + 1:])), axis=1)
            x[:, i] = _sum_in_order(terms) / ab[:, i, i]
    return _sum_in_order(np.concatenate((np.zeros((k, 1)), b * x), axis=1))  # 0 + b_0 x_0 + …, as the kernel


def _sum_in_order(terms: np.ndarray) -> np.ndarray:
    """Σ over the last axis, added one after the other from the first: np.cumsum is defined as that
    recurrence (np.sum adds pairwise, in blocks of 8)."""
    return terms.cumsum(axis=-1)[..., -1]


def fit_chi2(information: np.ndarray, vector: np.ndarray, weighted_sq: np.ndarray,
             plot_count: np.ndarray, model: BiasModel | None = None, min_plots: int = 1
             ) -> tuple[np.ndarray, np.ndarray]:
    """χ² = zᵀWz − bᵀΛ⁻¹b and dof of k straight-line GLS fits (eq. 5, λ free) given by their sums.

    information (k, D, D), vector (k, D), weighted_sq (k,), plot_count (k, M); D = 4 + P.
    dof = 2N − 4 − (bias unknowns determined, BiasModel.active: #radars seen if >= 2 for
    λ only): a lone radar's biases and a common time bias are not estimable. Solved on the
    Jacobi-scaled normal matrix; unknowns without information (radars not seen) get a unit
    diagonal, and a RIDGE keeps the exactly degenerate directions (a lone radar's λ, too few
    plots) solvable without changing χ² (b has no component there). The fast batched form of
    NormalEquations.chi2()/dof() for the segmenter's χ² tests (a ridged solve and the dof counted by
    rule are several times cheaper than the eigen-decomposition that gives the rank, on thousands
    of prefix fits per release step); returns chi2 (k,) >= 0, dof (k,) int (fit_residual).
    With a model, the biases other than λ of a radar are fitted only once it has min_plots plots
    in the fit (and two radars are seen): a radar's first plot would otherwise be absorbed by its
    own range and time bias, whatever gross error it carries.
    """
    k, d = vector.shape
    diag = np.diagonal(information, axis1=1, axis2=2)
    on = diag > 0
    if model is not None and not model.is_paper:
        active, free = model.active(plot_count, min_plots)
        on[:, MOTION:] &= active
    if kernels.ENABLED:
        quadratic = kernels.solve_quadratic(information, vector, on, RIDGE)
    else:
        s = on / np.sqrt(np.where(on, diag, 1.0))
        scaled = information * (s[:, :, None] * s[:, None, :])
        scaled.reshape(k, d * d)[:, ::d + 1] += ~on + RIDGE
        quadratic = _lu_quadratic(scaled, vector * s)
    if model is None or model.is_paper:
        if kernels.ENABLED:
            return kernels.paper_residual(weighted_sq, quadratic, plot_count, MOTION)
        seen = (plot_count > 0.5).sum(axis=1)
        free = np.where(seen >= 2, seen, 0)
    return fit_residual(weighted_sq, quadratic, plot_count, MOTION + free)


# --------------------------------------------------------------------------------------------
# Normal equations of plots
# --------------------------------------------------------------------------------------------

_CONSTANTS: dict[int, tuple[Network, tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}


def _network_constants(network: Network) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sites (M, 2) [m], 1/σr (M,) [1/m], σφ (M,) [rad]) of a Network, cached (Network is frozen)."""
    hit = _CONSTANTS.get(id(network))
    if hit is not None and hit[0] is network:
        return hit[1]
    if len(_CONSTANTS) > 64:
        _CONSTANTS.clear()
    consts = (network.sites, 1.0 / network.sigma_range, network.sigma_azimuth)
    _CONSTANTS[id(network)] = (network, consts)
    return consts


def _reference(network: Network, reference_bias, lead: tuple = ()) -> np.ndarray:
    """λ_ref as (M,) or, per plot set, lead + (M,) [rad]; zeros when None."""
    m = len(network)
    if reference_bias is None:
        return np.zeros(m)
    ref = np.asarray(reference_bias, dtype=float)
    if ref.shape not in ((m,), tuple(lead) + (m,)) or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference_bias must be {m} finite values [rad], got shape {ref.shape}")
    return ref


def _check_plots(m: int, time, radar, rng, azimuth) -> None:
    """ValueError on plot arrays of different shapes or a malformed plot (validation.plot_faults)."""
    if not (np.shape(time) == np.shape(radar) == np.shape(rng) == np.shape(azimuth)):
        raise ValueError("plot arrays (time, radar, range, azimuth) differ in shape")
    faults = plot_faults(time, radar, rng, azimuth, m)
    if "unknown_radar" in faults:
        raise ValueError(f"plot radar index outside 0..{m - 1}")
    if "non_finite" in faults:
        raise ValueError(f"{int(faults['non_finite'].sum())} plots with NaN/inf time, range or azimuth")
    if "bad_range" in faults:
        raise ValueError(f"{int(faults['bad_range'].sum())} plots with range <= 0 (azimuth undefined)")


def _model(network: Network, model: BiasModel | None) -> BiasModel:
    if model is None:
        return BiasModel(len(network))
    if model.radar_count != len(network):
        raise ValueError(f"bias model is for {model.radar_count} radars, the network has {len(network)}")
    return model


def normal_from_rows(h: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HᵀH, Hᵀy, yᵀy of whitened rows h (..., R, D), y (..., R): any rows, with or without bias columns.

    Per plot (R = 2: its range and azimuth rows) each entry is r0·r0' + r1·r1': two products and
    one addition, each rounded once, the order kernels.normal_from_rows repeats, so the two
    routes agree bit for bit whatever the BLAS (numpy's stacked matmul rounds as its BLAS's
    tiles do; on the ill-conditioned four-kind information that moved λ̂ by up to 1e-7)."""
    if h.shape[-2] == 2:
        if kernels.ENABLED and h.ndim >= 3:
            info, vec, wsq = kernels.normal_from_rows(h, y)
            return info, vec, wsq if wsq.ndim else wsq[()]
        r0, r1, y0, y1 = h[..., 0, :], h[..., 1, :], y[..., 0], y[..., 1]
        return (r0[..., :, None] * r0[..., None, :] + r1[..., :, None] * r1[..., None, :],
                r0 * y0[..., None] + r1 * y1[..., None], y0 * y0 + y1 * y1)
    ht = np.swapaxes(h, -1, -2)  # a plot set's rows: one route, BLAS rounding
    return ht @ h, (ht @ y[..., None])[..., 0], np.sum(y * y, axis=-1)


def reference_rows(time: np.ndarray, position: np.ndarray, sigma, t0, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Whitened rows of unbiased reference reports (e.g. ADS-B): (x − x0 − v0 (t − t0))/σ per axis.

    time (N,) [s], position (N, 2) [m] in plane Π, sigma [m] scalar or (N,), t0 [s], size P of the
    bias unknowns (their columns stay zero: a reference has no radar bias). Returns h (N, 2, 4+P),
    y (N, 2); add them with normal_from_rows to a segment's plots of the same t0 and model.
    """
    time, position = np.asarray(time, dtype=float), np.asarray(position, dtype=float)
    w = np.broadcast_to(1.0 / np.asarray(sigma, dtype=float), time.shape)
    h = np.zeros(time.shape + (2, MOTION + size))
    for axis in (0, 1):
        h[..., axis, axis] = w
        h[..., axis, 2 + axis] = (time - t0) * w
    return h, position * w[..., None]


def _bias_rows(model: BiasModel, radar, rng, e1, e2, wr, wa, sf, velocity, track_range) -> np.ndarray:
    """The bias columns (..., N, 2, P) of the whitened range and azimuth rows (module docstring)."""
    m = model.radar_count
    one = radar[..., None] == np.arange(m)  # (..., N, M)
    zero = np.zeros(radar.shape)
    if model.has("time_bias"):
        if velocity is None:
            raise ValueError("estimating time_bias needs a velocity per plot (the τ column is −e·v̄/σ)")
        v = np.broadcast_to(np.asarray(velocity, dtype=float), radar.shape + (2,))
    entries = {"azimuth_bias": lambda: (zero, 1.0 / sf),
               "range_bias": lambda: (wr, zero),
               "range_gain": lambda: (wr * (rng if track_range is None else track_range), zero),
               "time_bias": lambda: (-np.sum(e1 * v, axis=-1) * wr, -np.sum(e2 * v, axis=-1) * wa)}
    cols = []
    for kind in model.kinds:
        r_row, a_row = entries[kind]()
        cols.append(np.stack((r_row, a_row), axis=-1)[..., :, None] * one[..., None, :])
    return np.concatenate(cols, axis=-1)


def normal_equations_batch(network: Network, time: np.ndarray, radar: np.ndarray, range: np.ndarray,
                           azimuth: np.ndarray, t0=0.0, reference_bias=None, model: BiasModel | None = None,
                           velocity=None, track_range=None, sums_by=None
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Σ C_iᵀ W_i C_i, Σ C_iᵀ W_i z_i and Σ z_iᵀ W_i z_i (eq. 5) for batches of plot sets.

    time [s], radar (int index), range [m], azimuth [rad]: (..., N), one plot set per leading
    index (e.g. Monte Carlo runs, or single plots with shape (n, 1)). t0 [s]: state time origin,
    a scalar or per plot set (..., 1). Plots are de-rotated by reference_bias, (M,) or per plot
    set (..., M), so the λ unknowns are δλ = λ − λ_ref. model: the bias unknowns θ (None: λ
    only, the paper's); velocity (..., N, 2) [m/s]: v̄ the τ column is linearised about (needed
    when time_bias is estimated); track_range (..., N) [m]: r̄ of the g column (None: the
    measured range). Returns information (..., 4+P, 4+P), vector (..., 4+P), weighted_sq (...);
    with sums_by = (key (L,), count) for L plot sets (...) = (L,), their sums by key instead:
    (count, 4+P, 4+P), (count, 4+P), (count,) (the per-set matrices are never stored).
    """
    m = len(network)
    model = _model(network, model)
    time, rng, az = (np.asarray(a, dtype=float) for a in (time, range, azimuth))
    radar = np.asarray(radar, dtype=np.int64)
    _check_plots(m, time, radar, rng, az)
    ref = _reference(network, reference_bias, time.shape[:-1])
    e1, e2 = unit_vectors(az - (ref[radar] if ref.ndim == 1 else np.take_along_axis(ref, radar, axis=-1)))
    h, y = plot_rows(network, model, time - t0, radar, rng, e1, e2, velocity, track_range)
    return _normal_of_rows(h, y, time.shape[:-1], model.size, sums_by)


def plot_rows(network: Network, model: BiasModel, t: np.ndarray, radar: np.ndarray, rng: np.ndarray,
              e1: np.ndarray, e2: np.ndarray, velocity=None, track_range=None) -> tuple[np.ndarray, np.ndarray]:
    """Whitened range and azimuth rows h (..., 2, 4+P), y (..., 2) of plots (...) (module docstring):
    t = time − t0 [s], radar index, range [m], e1, e2 (..., 2) at the de-rotated azimuth;
    velocity, track_range as in normal_equations_batch."""
    m = len(network)
    sites, inv_sigma_range, sigma_azimuth = _network_constants(network)
    if kernels.ENABLED:
        if model.has("time_bias") and velocity is None:
            raise ValueError("estimating time_bias needs a velocity per plot (the τ column is −e·v̄/σ)")
        return kernels.plot_rows(e1, e2, t, radar, rng, sites, inv_sigma_range, sigma_azimuth, model.kinds, m,
                                 velocity if model.has("time_bias") else None,
                                 track_range if model.has("range_gain") else None)
    site = sites[radar]
    wr = inv_sigma_range[radar]
    sf = sigma_azimuth[radar]
    wa = 1.0 / (sf * rng)
    h = np.zeros(t.shape + (2, MOTION + model.size))
    h[..., 0, 0:2] = e1 * wr[..., None]
    h[..., 0, 2:4] = e1 * (t * wr)[..., None]
    h[..., 1, 0:2] = e2 * wa[..., None]
    h[..., 1, 2:4] = e2 * (t * wa)[..., None]
    if model.is_paper:
        h[..., 1, MOTION:] = (radar[..., None] == np.arange(m)) / sf[..., None]
    else:
        h[..., :, MOTION:] = _bias_rows(model, radar, rng, e1, e2, wr, wa, sf, velocity, track_range)
    y = np.stack(((np.sum(e1 * site, axis=-1) + rng) * wr, np.sum(e2 * site, axis=-1) * wa), axis=-1)
    return h, y


def _normal_of_rows(h: np.ndarray, y: np.ndarray, lead: tuple, size: int, sums_by
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """normal_from_rows of the rows h (..., N, 2, D), y (..., N, 2) of plot sets lead, or their sums by key."""
    h = h.reshape(lead + (-1, MOTION + size))
    y = y.reshape(lead + (-1,))
    if sums_by is not None:
        return grouped_normal_from_rows(h, y, *sums_by)
    return normal_from_rows(h, y)


def grouped_normal_from_rows(h: np.ndarray, y: np.ndarray, key: np.ndarray, count: int
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """normal_from_rows of L plot sets' rows h (L, R, D), y (L, R) summed by key (L,) in [0, count)."""
    if kernels.ENABLED and h.ndim == 3 and h.shape[-2] == 2:
        return kernels.grouped_normal_from_rows(h, y, key, count)
    info, vec, wsq = normal_from_rows(h, y)
    return group_sums(info, key, count), group_sums(vec, key, count), group_sums(wsq, key, count)


def normal_equations(network: Network, plots: PlotBatch, t0: float,
                     reference_bias: np.ndarray | None = None, model: BiasModel | None = None,
                     velocity=None, track_range=None) -> "NormalEquations":
    """Normal equations (eq. 5) of one straight segment's plots, state time origin t0 [s].

    reference_bias (M,) [rad]: plots are de-rotated by λ_ref of their radar first (iteration for
    large λ); the λ unknowns are then δλ, and eliminate()/solve() report the absolute λ.
    model, velocity, track_range: the bias unknowns, v̄ [m/s] ((2,) or per plot) of the τ column
    and r̄ [m] per plot of the g column (normal_equations_batch). Bad plots (NaN, range <= 0, unknown radar index) raise ValueError.
    """
    m = len(network)
    model = _model(network, model)
    ref = _reference(network, reference_bias)
    info, vec, wsq = normal_equations_batch(network, plots.time, plots.radar, plots.range,
                                            plots.azimuth, t0, ref, model, velocity, track_range)
    n = len(plots)
    return NormalEquations(info, vec, float(wsq), np.bincount(np.asarray(plots.radar, np.int64), minlength=m),
                           float(np.min(plots.time)) if n else np.inf,
                           float(np.max(plots.time)) if n else -np.inf, float(t0), ref, model.kinds)


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------

@dataclass
class SegmentSolution:
    """GLS of one segment (eq. 5).

    state (4+P,): x0, y0 [m] at t0, vx, vy [m/s], the bias unknowns θ (model.BiasModel order,
    λ absolute [rad] first); covariance (4+P, 4+P) full P; azimuth_bias (M,) = state[4:4+M];
    bias_covariance (M, M) = P_λλ; observable (M,) bool (λ).
    Non-estimable entries (radars without plots, a radar seen alone) are NaN.
    """

    state: np.ndarray
    covariance: np.ndarray
    azimuth_bias: np.ndarray
    bias_covariance: np.ndarray
    chi2: float
    dof: int
    observable: np.ndarray


def _float_list(a, name: str, shape: tuple) -> np.ndarray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"segment {name} is not numeric") from None
    if arr.shape != shape:
        raise ValueError(f"segment {name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"segment {name} holds NaN/inf")
    return arr


@dataclass
class SegmentInformation:
    """Information about the absolute biases θ from one segment after eliminating its motion.

    information (P, P) = Λ_θθ − Λ_θm Λ_mm⁻¹ Λ_mθ (Schur complement; [rad⁻²] for λ only);
    vector (P,) with information·θ̂_segment = vector; plot_count (M,) plots per radar;
    t_start, t_end [s]; chi2, dof of the segment's own GLS fit. Segments add: Σ information,
    Σ vector. P = M·(kinds estimated), kind-major (model.BiasModel).
    """

    information: np.ndarray
    vector: np.ndarray
    plot_count: np.ndarray
    t_start: float
    t_end: float
    chi2: float
    dof: int

    @property
    def radar_count(self) -> int:
        return int(self.plot_count.shape[0])

    def to_dict(self) -> dict:
        """JSON-safe dict of plain lists; floats round-trip exactly through json."""
        return {"information": self.information.tolist(), "vector": self.vector.tolist(),
                "plot_count": [int(c) for c in self.plot_count], "t_start": float(self.t_start),
                "t_end": float(self.t_end), "chi2": float(self.chi2), "dof": int(self.dof)}

    @classmethod
    def from_dict(cls, d: dict, radar_count: int | None = None, size: int | None = None) -> "SegmentInformation":
        """Inverse of to_dict; ValueError naming the problem on missing keys, bad shapes or NaN.
        radar_count M and size P (default M: λ only) are the shapes expected."""
        if not isinstance(d, dict):
            raise ValueError("segment is not a mapping")
        missing = {"information", "vector", "plot_count", "t_start", "t_end", "chi2", "dof"} - set(d)
        if missing:
            raise ValueError(f"segment lacks {sorted(missing)}")
        vector = np.array(d["vector"], dtype=float) if isinstance(d["vector"], list) else None
        if vector is None or vector.ndim != 1:
            raise ValueError("segment vector is not a list of numbers")
        m = vector.shape[0] if radar_count is None else radar_count
        p = m if size is None else size
        info = _float_list(d["information"], "information", (p, p))
        vector = _float_list(d["vector"], "vector", (p,))
        counts = _float_list(d["plot_count"], "plot_count", (m,))
        if np.any(counts < 0) or np.any(counts != np.round(counts)):
            raise ValueError("segment plot_count must be non-negative integers")
        if not np.allclose(info, info.T, rtol=1e-12, atol=0.0):
            raise ValueError("segment information is not symmetric")
        t = _float_list([d["t_start"], d["t_end"], d["chi2"], d["dof"]], "times/chi2/dof", (4,))
        if t[0] > t[1]:
            raise ValueError("segment t_start is after t_end")
        return cls(info, vector, counts.astype(np.int64), float(t[0]), float(t[1]), float(t[2]), int(t[3]))


# --------------------------------------------------------------------------------------------
# Normal equations
# --------------------------------------------------------------------------------------------

@dataclass
class NormalEquations:
    """Accumulated normal equations of one segment (eq. 5); `a + b` adds batches of its plots.

    information (4+P, 4+P) = Σ CᵀWC; vector (4+P,) = Σ CᵀWz; weighted_sq = Σ zᵀWz; plot_count (M,);
    t_min, t_max [s] of the plots; t0 [s] state time origin; reference_bias (M,) [rad] the plots
    were de-rotated by (unknowns δλ = λ − λ_ref); kinds: the biases estimated (model.BiasModel).
    Only equations with equal t0, reference and kinds add.
    """

    information: np.ndarray
    vector: np.ndarray
    weighted_sq: float
    plot_count: np.ndarray
    t_min: float
    t_max: float
    t0: float = 0.0
    reference_bias: np.ndarray | None = None
    kinds: tuple = PAPER
    referenced: bool = False  # holds rows of an unbiased reference (reference_rows): τ's mean is seen

    def __post_init__(self) -> None:
        m = len(self.plot_count)
        self.model = BiasModel(m, self.kinds)
        self.kinds = self.model.kinds
        d = MOTION + self.model.size
        self.information = np.asarray(self.information, dtype=float)
        self.vector = np.asarray(self.vector, dtype=float)
        self.plot_count = np.asarray(self.plot_count, dtype=np.int64)
        if self.reference_bias is None:
            self.reference_bias = np.zeros(m)
        self.reference_bias = np.asarray(self.reference_bias, dtype=float)
        if self.information.shape != (d, d) or self.vector.shape != (d,) or self.reference_bias.shape != (m,):
            raise ValueError("normal equations: shapes of information/vector/reference_bias disagree")

    @property
    def radar_count(self) -> int:
        return int(self.plot_count.shape[0])

    @classmethod
    def zeros(cls, radar_count: int, t0: float = 0.0, reference_bias=None, kinds=PAPER) -> "NormalEquations":
        """Empty equations to accumulate into."""
        n = MOTION + BiasModel(radar_count, kinds).size
        return cls(np.zeros((n, n)), np.zeros(n), 0.0, np.zeros(radar_count, np.int64), np.inf, -np.inf,
                   float(t0), reference_bias, kinds)

    def __add__(self, other: "NormalEquations") -> "NormalEquations":
        if not isinstance(other, NormalEquations):
            return NotImplemented
        if other.radar_count != self.radar_count or other.t0 != self.t0 or other.kinds != self.kinds \
                or not np.array_equal(other.reference_bias, self.reference_bias):
            raise ValueError("normal equations differ in radar count, t0, reference_bias or kinds: they do not add")
        return NormalEquations(self.information + other.information, self.vector + other.vector,
                               self.weighted_sq + other.weighted_sq, self.plot_count + other.plot_count,
                               min(self.t_min, other.t_min), max(self.t_max, other.t_max), self.t0,
                               self.reference_bias, self.kinds, self.referenced or other.referenced)

    def __radd__(self, other):
        return self if isinstance(other, int) and other == 0 else NotImplemented  # sum([...])

    def free_radars(self) -> np.ndarray:
        """Radars whose biases this segment can inform: those with plots, when at least two have."""
        seen = np.flatnonzero(self.plot_count > 0)
        return seen if seen.size >= 2 else seen[:0]

    def _free(self) -> np.ndarray:
        free = np.isin(self.model.radar_of(), self.free_radars())
        return np.concatenate((np.arange(MOTION), MOTION + np.flatnonzero(free)))

    def _solve_free(self) -> tuple[np.ndarray, EstimableSolution, float, int]:
        """Free unknowns, their GLS, and the fit's χ², dof (fit_residual, dof = 2N − rank)."""
        f = self._free()
        est = estimable_solve(self.information[np.ix_(f, f)], self.vector[f])
        chi2, dof = fit_residual(self.weighted_sq, est.quadratic, self.plot_count, est.rank)
        return f, est, float(chi2), int(dof)

    def chi2(self) -> float:
        """Residual χ² = zᵀWz − bᵀΛ⁻¹b at the GLS solution (clipped at 0 against rounding)."""
        return self._solve_free()[2]

    def dof(self) -> int:
        """2N − rank: 2N − 4 − (bias unknowns determined) in general position (BiasModel.active)."""
        return self._solve_free()[3]

    def solve(self) -> SegmentSolution:
        """The segment's GLS (eq. 5): state with absolute λ, full P, P_λλ; NaN where not estimable."""
        f, est, chi2, dof = self._solve_free()
        n, lam = MOTION + self.model.size, slice(MOTION, MOTION + self.radar_count)
        state, cov = np.full(n, np.nan), np.full((n, n), np.nan)
        state[f] = est.solution
        cov[np.ix_(f, f)] = est.covariance
        state[lam] += self.reference_bias
        observable = np.isfinite(state[lam])
        return SegmentSolution(state, cov, state[lam].copy(), cov[lam, lam].copy(), chi2, dof, observable)

    def eliminate(self, reference_bias=None) -> SegmentInformation:
        """Information about the absolute λ (Schur complement of the motion block, eq. 5).

        information = Λ_λλ − Λ_λm Λ_mm⁺ Λ_mλ; vector = b_λ − Λ_λm Λ_mm⁺ b_m + information·λ_ref,
        so segments linearised about different references add. Eigen-directions of the
        diagonally scaled information below SEGMENT_RTOL (rounding noise; the scaled
        eigenvalues lie in [0, 1]) are removed, and the vector projected accordingly.
        reference_bias, if given, must be the one the equations were built with.
        """
        if reference_bias is not None and not np.array_equal(np.asarray(reference_bias, float),
                                                             self.reference_bias):
            raise ValueError("eliminate: reference_bias differs from the one the plots were de-rotated by")
        return eliminate_batch(self.information[None], self.vector[None], np.array([self.weighted_sq]),
                               self.plot_count[None], np.array([self.t_min]), np.array([self.t_max]),
                               self.reference_bias[None], self.model, np.array([self.referenced]))[0]


def eliminate_batch(information: np.ndarray, vector: np.ndarray, weighted_sq: np.ndarray,
                    plot_count: np.ndarray, t_min: np.ndarray, t_max: np.ndarray,
                    reference_bias: np.ndarray, model: BiasModel | None = None,
                    referenced: np.ndarray | None = None) -> list[SegmentInformation]:
    """NormalEquations.eliminate of S segments at once (Schur complement of the motion block, eq. 5).

    information (S, 4+P, 4+P), vector (S, 4+P), weighted_sq (S,), plot_count (S, M), t_min,
    t_max (S,) [s], reference_bias (S, M) [rad] (λ_ref each segment's plots were de-rotated by),
    model: the bias unknowns θ (None: λ only); all biases of the free radars are free;
    referenced (S,) bool: the segment holds rows of an unbiased reference (reference_rows), so
    its common time bias is observed and kept (else projected out, _without_common_time).
    Segments are grouped by their free radars (those with plots, when at least two have) and
    each group is solved as one stack of matrices:
      - chi2, dof of the segment's own fit (fit_residual: dof = 2N − rank) on the free block;
      - information = Λ_λλ − Λ_λm Λ_mm⁺ Λ_mλ over the free radars, its eigen-directions below
        SEGMENT_RTOL (scaled; rounding noise) removed, and vector = b_λ − Λ_λm Λ_mm⁺ b_m
        projected accordingly, + information·λ_ref, so segments about different references add.
    Radars not free get zero information. Returns one SegmentInformation per segment.
    """
    count, m = plot_count.shape
    model = BiasModel(m) if model is None else model
    size, owner = model.size, model.radar_of()
    info, vec = np.zeros((count, size, size)), np.zeros((count, size))
    chi2, dof = np.zeros(count), np.zeros(count, dtype=np.int64)
    seen = plot_count > 0
    free = seen & (np.sum(seen, axis=1) >= 2)[:, None]
    if count and (free == free[:1]).all():  # the usual case: every segment sees the same radars
        patterns, group = free[:1], np.zeros(count, np.int64)
    else:
        patterns, group = np.unique(free, axis=0, return_inverse=True)
    mo = np.arange(MOTION)
    for p, pattern in enumerate(patterns):
        rows = np.flatnonzero(group.reshape(-1) == p)
        fr = np.flatnonzero(pattern[owner])
        f = np.concatenate((mo, MOTION + fr))
        lam, b = information[rows], vector[rows]
        bf = _block(b, f)
        pinv, keep = _scaled_pinv(*_scaled_eigh(_block(lam, f, f)))
        chi2[rows], dof[rows] = fit_residual(weighted_sq[rows], (bf[:, None, :] @ (pinv @ bf[..., None]))[:, 0, 0],
                                             plot_count[rows], np.sum(keep, axis=1))
        if fr.size:
            i_f, v_f = _schur_lambda(lam, b, MOTION + fr)
            if model.has("time_bias"):
                p_f, pv_f = _without_common_time(i_f, v_f, fr, model)
                keep = np.zeros(len(rows), bool) if referenced is None else np.asarray(referenced, bool)[rows]
                i_f, v_f = np.where(keep[:, None, None], i_f, p_f), np.where(keep[:, None], v_f, pv_f)
            info[np.ix_(rows, fr, fr)], vec[np.ix_(rows, fr)] = i_f, v_f
    vec = vec + (info @ model.expand(reference_bias)[..., None])[..., 0]
    return [SegmentInformation(info[i], vec[i], plot_count[i].copy(), float(t_min[i]), float(t_max[i]),
                               float(chi2[i]), int(dof[i])) for i in range(count)]


def _schur_lambda(lam: np.ndarray, b: np.ndarray, la: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Information (G, F, F) and vector (G, F) about λ at indices la after eliminating the motion,
    for a stack of normal equations lam (G, D, D), b (G, D) (see eliminate_batch)."""
    mo = np.arange(MOTION)
    pinv_mm, _ = _scaled_pinv(*_scaled_eigh(_block(lam, mo, mo)))
    k = _block(lam, la, mo) @ pinv_mm
    lam_ll = _block(lam, la, la)
    schur = lam_ll - k @ _block(lam, mo, la)
    v = _block(b, la) - (k @ _block(b, mo)[..., None])[..., 0]
    sq = np.sqrt(np.diagonal(lam_ll, axis1=1, axis2=2))
    sq = np.where(sq > 0, sq, 1.0)  # an unknown without any column entry (e.g. τ about v̄ = 0)
    w, q = np.linalg.eigh(0.5 * (schur + _swap(schur)) / sq[:, :, None] / sq[:, None, :])
    qk = q * (w > SEGMENT_RTOL)[:, None, :]
    block = ((qk * w[:, None, :]) @ _swap(qk)) * sq[:, :, None] * sq[:, None, :]
    vec = sq * (qk @ (_swap(qk) @ (v / sq)[..., None]))[..., 0]
    return 0.5 * (block + _swap(block)), vec  # exactly symmetric: states re-load it


def _without_common_time(info: np.ndarray, vec: np.ndarray, free: np.ndarray, model: BiasModel
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Project the time bias common to a segment's radars out of its information (G, F, F) and
    vector (G, F) over the free unknowns `free`: it is a shift of x0 along v0, null in the
    Schur complement but for rounding and for the slightly different v̄ each radar's τ column
    is taken about (loo_tracks: up to 7·10⁻⁴ of its diagonal, measured), and the gauge lives
    there. Segments holding rows of an unbiased reference are not projected (eliminate_batch)."""
    tb = model.block("time_bias")
    u = ((free >= tb.start) & (free < tb.stop)).astype(float)
    u /= np.sqrt(u.sum())
    proj = np.eye(len(free)) - np.outer(u, u)
    out = proj @ info @ proj
    return 0.5 * (out + _swap(out)), (proj @ vec[..., None])[..., 0]  # one product per segment: bits independent of G


def fit_solution(information: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """(k, D) minimum-norm GLS solutions Λ⁺b of k fits given by their sums (k, D, D), (k, D),
    Λ⁺ on the Jacobi-scaled Λ (_scaled_pinv): degenerate directions (a common time bias,
    unknowns without data) get no component, rather than the garbage a ridge would give."""
    pinv, _ = _scaled_pinv(*_scaled_eigh(information))
    return (pinv @ vector[..., None])[..., 0]


LINEARISED = ("range_gain", "time_bias")  # kinds whose columns are taken about a fitted track
LOO_MIN_PLOTS = 4  # plots the other radars need for a leave-one-radar-out track (2 fix a motion exactly)


def group_sums(a: np.ndarray, key: np.ndarray, count: int) -> np.ndarray:
    """Sums of rows of a (N, ...) by integer key (N,) in [0, count): (count, ...), each key's rows
    added to 0.0 one after the other in their order. np.add.at adds in index order (unbuffered),
    as kernels.group_sums does: bit for bit; a sorted reduceat would be faster but adds in an
    order of its own (measured with numpy 2.5: not row after row from 3 rows on)."""
    if kernels.ENABLED:
        return kernels.group_sums(a, key, count)
    out = np.zeros((count,) + np.shape(a)[1:])
    np.add.at(out, np.asarray(key, dtype=np.int64), a)
    return out


def loo_tracks(network: Network, time: np.ndarray, radar: np.ndarray, t0: np.ndarray,
               segment: np.ndarray, information: np.ndarray, vector: np.ndarray, by_key: bool = False
               ) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (N, 2) [m/s] and range (N,) [m] the g and τ columns of each plot are taken about.

    Plots (N,) of several segments (segment (N,) index), with the motion block of their per-plot
    normal equations information (N, 4, 4), vector (N, 4), and state time origins t0 (N,) [s]. The track for the plots of radar k in a segment is the motion-only GLS
    fit of that segment's OTHER radars (leave one radar out), measured:
      - not radar k's own plots: their noise would enter radar k's columns (errors in
        variables), and with b, g and τ together a segment's bias information is so
        ill-conditioned (scaled eigenvalues down to 1e-8) that this bias reached 5-16 σ;
      - motion only, biases not fitted: with all biases free the track itself is nearly
        undetermined (x0 off by 100 km in a noise-free segment, from the near-null directions).
    The track is then off by the other radars' uncorrected biases (< 1 km in r̄, v λ ≈ 1.5 m/s
    in v̄): g·δr̄ < 0.2 m and τ·δv̄ < 2 m, which measured noise-free moves no estimate by
    more than 0.02 σ. The motion block does not depend on the g and τ columns: one pass does.
    by_key: information (S·M, 4, 4), vector (S·M, 4) are already summed by segment·M + radar.
    """
    m, d = len(network), MOTION
    seg_count = int(segment.max()) + 1 if segment.size else 0
    key = segment * m + radar
    if by_key:
        per, vper = information.reshape(seg_count, m, d, d), vector.reshape(seg_count, m, d)
    else:
        per = group_sums(information, key, seg_count * m).reshape(seg_count, m, d, d)
        vper = group_sums(vector, key, seg_count * m).reshape(seg_count, m, d)
    counts = group_sums(np.ones(len(radar)), key, seg_count * m).reshape(seg_count, m)
    total, vtotal = per.sum(axis=1, keepdims=True), vper.sum(axis=1, keepdims=True)
    # without radar k; where the others have too few plots to fix a motion, all plots (its own too)
    few = (counts.sum(axis=1, keepdims=True) - counts < LOO_MIN_PLOTS)[..., None]
    info = np.where(few[..., None], total, total - per)  # (S, M, D, D)
    vec = np.where(few, vtotal, vtotal - vper)
    sol = fit_solution(info.reshape(-1, d, d), vec.reshape(-1, d)).reshape(seg_count, m, d)[segment, radar]
    v = sol[:, 2:4]
    return v, plane_range(network.sites[radar], sol[:, 0:2] + v * (time - t0)[:, None])


def linearised_normal_equations(network: Network, model: BiasModel, time, radar, range_, azimuth, t0,
                                reference_bias, segment: np.ndarray, summed: int | None = None
                                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-plot normal equations (N, D, D), (N, D), (N,) of plots of several segments (segment
    (N,) index; t0 (N,) [s] and reference_bias (N, M) or (M,) [rad] per plot), with the g and τ
    columns taken about leave-one-radar-out tracks (loo_tracks); summed = S: per segment instead,
    (S, D, D), (S, D), (S,)."""
    time, range_, azimuth, t0 = (np.asarray(a, dtype=float) for a in (time, range_, azimuth, t0))
    radar = np.asarray(radar, dtype=np.int64)
    ref = None if reference_bias is None else np.asarray(reference_bias, dtype=float)
    velocity, track = None, None
    if any(model.has(k) for k in LINEARISED):
        # motion block (λ only); compiled: summed by segment and radar in the same pass, the same
        # per-plot terms added in the same order as loo_tracks' group_sums would
        sums_by = (segment * len(network) + radar, (int(segment.max()) + 1 if segment.size else 0) * len(network)) \
            if kernels.ENABLED else None
        info, vec, _ = normal_equations_batch(network, time[:, None], radar[:, None], range_[:, None],
                                              azimuth[:, None], t0[:, None], ref, sums_by=sums_by)
        velocity, track = loo_tracks(network, time, radar, t0, segment, info[:, :MOTION, :MOTION], vec[:, :MOTION],
                                     by_key=sums_by is not None)
        velocity, track = velocity[:, None, :], track[:, None]
    return normal_equations_batch(network, time[:, None], radar[:, None], range_[:, None], azimuth[:, None],
                                  t0[:, None], ref, model, velocity, track,
                                  None if summed is None else (segment, summed))


def segment_information(network: Network, plots: PlotBatch, reference_bias=None,
                        model: BiasModel | None = None) -> SegmentInformation:
    """One-shot normal_equations(...).eliminate() with t0 = mean plot time.

    With range_gain or time_bias estimated, their columns are taken about leave-one-radar-out
    tracks of the segment (linearised_normal_equations).
    """
    t0 = float(np.mean(plots.time)) if len(plots) else 0.0
    model = _model(network, model)
    if not any(model.has(k) for k in LINEARISED) or not len(plots):
        return normal_equations(network, plots, t0, reference_bias, model).eliminate()
    ref = _reference(network, reference_bias)
    n = len(plots)
    info, vec, wsq = linearised_normal_equations(network, model, plots.time, plots.radar, plots.range,
                                                 plots.azimuth, np.full(n, t0), ref, np.zeros(n, np.int64))
    eq = NormalEquations(info.sum(axis=0), vec.sum(axis=0), float(wsq.sum()),
                         np.bincount(np.asarray(plots.radar, np.int64), minlength=len(network)),
                         float(np.min(plots.time)), float(np.max(plots.time)), t0, ref, model.kinds)
    return eq.eliminate()
