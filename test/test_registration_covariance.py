"""Is the covariance the GLS reports for λ, b, g, τ exact? Monte Carlo on the simulator's TRUE
straight legs (issue 9): positions, stamps and legs fixed, the range and azimuth noise redrawn
as the simulator draws it (range (1 + g)r + b + σr w, azimuth φ + λ + σφ w), every leg one
segment through the core's GLS (normal_equations_batch / linearised_normal_equations and
eliminate_batch, a leading Monte Carlo axis), the legs' information added, the time prior
fixing the common τ. Judged on the estimable θ_e = (λ, b, g, τ_k − τ_1) against the truth.

The pooled NEES/dim has a sampling error of √(2/(15 R)) ≈ 1.3 % at R = 800 and each variance
ratio √(2/R) ≈ 5 %: a covariance 10 % too small or too large fails. (The benchmark
bench/bench_registration.py, part 3, runs 4000 and 2000 runs of a larger scenario.)
"""

from __future__ import annotations

import numpy as np
import pytest

from radar_bias_ros.core.information import time_prior
from radar_bias_ros.core.model import KINDS, BiasModel
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.simulator import Scenario, simulate
from radar_bias_ros.core.true_legs import redrawn_information, true_legs

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
LAM = np.radians([0.3, -0.2, 0.25, -0.35])
B = np.array([150.0, -100.0, 200.0, -150.0])
G = np.array([1e-4, -2e-4, 0.5e-4, 2e-4])
TAU = np.array([0.5, -0.3, 0.8, 0.0])
M = len(SITES_KM)
MODEL = BiasModel(M, KINDS)


def _network() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


def _estimable() -> np.ndarray:
    """(4M − 1, 4M): θ → (λ, b, g, τ_k − τ_1)."""
    t = np.zeros((4 * M - 1, 4 * M))
    t[:3 * M, :3 * M] = np.eye(3 * M)
    for k in range(1, M):
        t[3 * M + k - 1, 3 * M + k], t[3 * M + k - 1, 3 * M] = 1.0, -1.0
    return t


def _monte_carlo(net, plots, truth, runs: int, loo: bool, seed: int):
    """Errors (runs, 15) and reported covariances (runs, 15, 15) of θ_e over the true legs."""
    info_sum, vec_sum = redrawn_information(net, MODEL, plots, truth, true_legs(plots, truth, TAU), LAM, B, G, runs,
                                            np.random.default_rng(seed), loo)
    p = np.linalg.inv(info_sum + time_prior(info_sum[0], MODEL, 1.0))
    tr = _estimable()
    theta = (p @ vec_sum[..., None])[..., 0]
    return theta @ tr.T - tr @ np.r_[LAM, B, G, TAU], tr @ p @ tr.T


@pytest.fixture(scope="module")
def legs():
    net = _network()
    plots, truth = simulate(Scenario(net, LAM, n_targets=8, duration=500.0, seed=21, range_bias=B, range_gain=G,
                                     time_bias=TAU))
    return net, plots, truth


@pytest.mark.parametrize("loo,runs", [(False, 800), (True, 300)])
def test_reported_covariance_is_the_empirical_one_on_true_legs(legs, loo, runs):
    net, plots, truth = legs
    e, c = _monte_carlo(net, plots, truth, runs, loo, seed=5)
    nees = np.einsum("ri,rij,rj->r", e, np.linalg.inv(c), e).mean() / e.shape[1]
    tol = 3.0 * np.sqrt(2.0 / (e.shape[1] * runs))  # 3σ of the pooled NEES/dim
    assert abs(nees - 1.0) < tol, (nees, tol)
    ratio = (e ** 2).mean(axis=0) / np.diagonal(c, axis1=1, axis2=2).mean(axis=0)
    assert np.all(np.abs(ratio - 1.0) < 3.5 * np.sqrt(2.0 / runs)), ratio  # each parameter's variance
    # whitened by the reported P the errors are white: every direction, not just the diagonal
    white = np.linalg.solve(np.linalg.cholesky(c.mean(axis=0)), e.T)
    w = np.linalg.eigvalsh(white @ white.T / runs)
    edge = 1.5 * np.sqrt(e.shape[1] / runs)  # Marchenko–Pastur: white eigenvalues lie in (1 ± √(p/R))²
    assert w.min() > (1.0 - edge) ** 2 and w.max() < (1.0 + edge) ** 2, w
    assert np.all(np.abs(e.mean(axis=0)) < 0.25 * np.sqrt(np.diag(c.mean(axis=0))))  # no bias to speak of
    # the yardstick has teeth: P scaled by 0.85 (σ 8 % optimistic) is refused
    wrong = np.einsum("ri,rij,rj->r", e, np.linalg.inv(0.85 * c), e).mean() / e.shape[1]
    assert abs(wrong - 1.0) > tol
