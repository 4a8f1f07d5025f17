"""Geometric accuracy of the bias estimate at a point x*: the closed form (paper eq. 8).

For N_k plots of each radar at x* with equal mean times (velocity decouples),

    P_λλ(x*) = diag(σφ_k²/N_k) + (1/u) R⁻¹ V Σ⁻¹ Vᵀ R⁻¹,                          (eq. 8)

R = diag(r_k), Σ = diag(σr_k²/N_k), V_kl = e2_k·e2_l, u = Σ_{k<l} N_k N_l/(σr_k² σr_l²)(e2_k·e1_l)².
With S = Σ_m w_m e1_m e1_mᵀ, w_m = N_m/σr_m², u = det S and V Σ⁻¹ Vᵀ = E2 adj(S) E2ᵀ; since
adj(S) = J S Jᵀ (J a quarter turn, Jᵀe2 = e1), the covariance is

    P_kl = δ_kl σφ_k²/N_k + g_kᵀ S g_l / det S,     g_k = e1_k / r_k = (x* − s_k)/r_k²,

which holds e2 only through e2 e2ᵀ-like products: flipping e2 leaves P_λλ and J unchanged.
J = tr P_λλ [rad²], J_k = (P_λλ)_kk. Not observable (u = 0: one radar, all sites and x* on one
line; or x* on a site, r_k = 0): covariance, J and J_k are +inf there and `observable` False.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .geometry import plane_to_polar
from .gls import segment_information
from .network import Network
from .plots import PlotBatch

U_RTOL = 1e-12  # x* is collinear when det S <= U_RTOL · (tr S)² (rounding level of det S is ~1e-16)
GRID_CHUNK = 65536  # grid cells per block: keeps the temporaries in cache


def effective_plots_per_segment(network: Network, override=None) -> np.ndarray:
    """(M,) N_k of eq. 8: the override if given (validated), else the network's own."""
    if override is None:
        return network.plots_per_segment
    n = np.asarray(override, dtype=float).reshape(-1)
    if n.shape != (len(network),):
        raise ValueError(f"plots_per_segment needs {len(network)} values (one per radar), got {n.size}")
    if not np.all(np.isfinite(n) & (n > 0)):
        raise ValueError(f"plots_per_segment must be finite and > 0, got {n.tolist()}")
    return n


def _weights(network: Network, override) -> tuple[np.ndarray, np.ndarray]:
    """(w_k = N_k/σr_k² [m⁻²], σφ_k²/N_k [rad²]) after checking the inputs."""
    if len(network) == 0:
        raise ValueError("the network has no radars")
    n = effective_plots_per_segment(network, override)
    sr, sf = network.sigma_range, network.sigma_azimuth
    if not (np.all(np.isfinite(sr) & (sr > 0)) and np.all(np.isfinite(sf) & (sf > 0))):
        raise ValueError("sigma_range and sigma_azimuth must be positive and finite")
    return n / sr**2, sf**2 / n


def _structure(dx: np.ndarray, dy: np.ndarray, w: np.ndarray):
    """g_k = (dx, dy)_k / r_k² and S = Σ w_k e1e1ᵀ from offsets x* − s_k, dx, dy (M, ...).

    Returns gx, gy (M, ...), s11, s12, s22, u = det S (...), observable (...).
    """
    wshape = (-1,) + (1,) * (dx.ndim - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = 1.0 / (dx * dx + dy * dy)
        gx, gy = dx * q, dy * q
        wq = w.reshape(wshape) * q
        s11 = np.sum(wq * dx * dx, axis=0)
        s12 = np.sum(wq * dx * dy, axis=0)
        s22 = np.sum(wq * dy * dy, axis=0)
        u = s11 * s22 - s12 * s12
        observable = np.all(np.isfinite(q), axis=0) & (u > U_RTOL * (s11 + s22) ** 2)
    return gx, gy, s11, s12, s22, u, observable


def _coupling(gk: tuple, gl: tuple, s11, s12, s22, u):
    """g_kᵀ S g_l / det S, eq. 8's term between radars k and l: the one place of the formula.

    gk, gl: (gx, gy) pairs that broadcast (the same pair for the diagonal, an outer product
    for the full matrix); s11, s12, s22, u broadcast with them.
    """
    (gkx, gky), (glx, gly) = gk, gl
    with np.errstate(divide="ignore", invalid="ignore"):
        return (gkx * (s11 * glx + s12 * gly) + gky * (s12 * glx + s22 * gly)) / u


def _diagonal(dx, dy, w, var_az):
    """J_k (M, ...) and observable (...) from offsets dx, dy (M, ...); +inf where not observable."""
    gx, gy, s11, s12, s22, u, obs = _structure(dx, dy, w)
    jk = _coupling((gx, gy), (gx, gy), s11, s12, s22, u)
    jk += var_az.reshape((-1,) + (1,) * (jk.ndim - 1))
    return np.where(obs, jk, np.inf), obs


def _offsets(network: Network, points) -> tuple[np.ndarray, np.ndarray, tuple]:
    p = np.asarray(points, dtype=float)
    if p.shape[-1:] != (2,):
        raise ValueError(f"points must have shape (..., 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite")
    lead = p.shape[:-1]
    flat = p.reshape(1, -1, 2)
    sites = network.sites[:, None, :]
    return flat[..., 0] - sites[..., 0], flat[..., 1] - sites[..., 1], lead


def closed_form_covariance(network: Network, points, plots_per_segment=None) -> tuple[np.ndarray, np.ndarray]:
    """P_λλ(x*) of eq. 8 at points (..., 2) [m]: covariance (..., M, M) [rad²], observable (...).

    plots_per_segment: N_k (M,), default network.plots_per_segment. Where λ is not observable
    (u = 0 or x* on a site) the whole covariance is +inf.
    """
    w, var_az = _weights(network, plots_per_segment)
    dx, dy, lead = _offsets(network, points)
    gx, gy, s11, s12, s22, u, obs = _structure(dx, dy, w)
    rows, cols = (gx.T[:, :, None], gy.T[:, :, None]), (gx.T[:, None, :], gy.T[:, None, :])  # (P, M, M)
    cov = _coupling(rows, cols, *(a[:, None, None] for a in (s11, s12, s22, u)))
    cov += np.diag(var_az)
    cov = np.where(obs[:, None, None], cov, np.inf)
    m = len(network)
    return cov.reshape(lead + (m, m)), obs.reshape(lead)


def accuracy(network: Network, points, plots_per_segment=None) -> tuple[np.ndarray, np.ndarray]:
    """J(x*) = tr P_λλ (...) and J_k = (P_λλ)_kk (..., M) [rad²] at points (..., 2); +inf where not observable."""
    w, var_az = _weights(network, plots_per_segment)
    dx, dy, lead = _offsets(network, points)
    jk, _ = _diagonal(dx, dy, w, var_az)
    return jk.sum(axis=0).reshape(lead), jk.T.reshape(lead + (len(network),))


def accuracy_grid(network: Network, x, y, plots_per_segment=None, workers: int = 2
                  ) -> tuple[np.ndarray, np.ndarray]:
    """J (ny, nx) and J_k (ny, nx, M) [rad²] on the grid x (nx,), y (ny,) [m] (eq. 8).

    Rows are processed in cache-sized blocks (by `workers` threads: numpy releases the GIL).
    """
    w, var_az = _weights(network, plots_per_segment)
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("grid coordinates must be finite")
    m = len(network)
    sites = network.sites
    dx = (x[None, None, :] - sites[:, 0, None, None])  # (M, 1, nx)
    j = np.empty((y.size, x.size))
    jk = np.empty((y.size, x.size, m))
    rows = max(1, GRID_CHUNK // max(x.size, 1))

    def block(start: int) -> None:
        dy = y[None, start:start + rows, None] - sites[:, 1, None, None]  # (M, rows, 1)
        d, _ = _diagonal(dx, dy, w, var_az)
        j[start:start + rows] = d.sum(axis=0)
        jk[start:start + rows] = np.moveaxis(d, 0, -1)

    starts = range(0, y.size, rows)
    if workers > 1 and y.size > rows:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(block, starts))
    else:
        for s in starts:
            block(s)
    return j, jk


def scan_times(plots_per_segment: np.ndarray, rotation_period: np.ndarray) -> list[np.ndarray]:
    """Default plot times per radar: one plot per antenna turn, centred on t = 0 (equal mean times)."""
    return [(np.arange(int(n)) - (int(n) - 1) / 2.0) * t for n, t in zip(plots_per_segment, rotation_period)]


def general_gls_covariance(network: Network, point, plots_per_segment=None, times=None) -> np.ndarray:
    """P_λλ (M, M) [rad²] of the general segment GLS (eq. 5) with every plot frozen at x* = point.

    times: M arrays of plot times [s] (N_k = their lengths); default scan_times(N_k, period_k)
    (equal mean times, where eq. 8 is exact). Rows/columns of radars whose λ is not observable
    are +inf. The reference that tests compare eq. 8 with, and the benchmark's cell-by-cell baseline.
    """
    from .information import solve_information  # information.py imports gls; keep the layering flat

    m = len(network)
    if times is None:
        n = network.plots_per_segment if plots_per_segment is None else np.asarray(plots_per_segment)
        times = scan_times(n, network.rotation_period)
    if len(times) != m:
        raise ValueError(f"times must hold {m} arrays, one per radar")
    rng, az = plane_to_polar(network.sites, np.asarray(point, dtype=float)[None, :])
    if np.any(rng == 0):
        return np.full((m, m), np.inf)
    counts = [len(t) for t in times]
    radar = np.repeat(np.arange(m), counts)
    plots = PlotBatch(np.concatenate([np.asarray(t, float) for t in times]), radar,
                      np.full(radar.size, "x*", dtype=object), rng[radar], az[radar])
    info = segment_information(network, plots)
    sol = solve_information(info.information, info.vector, network.radar_ids)
    return np.where(np.isnan(sol.covariance), np.inf, sol.covariance)
