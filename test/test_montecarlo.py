"""Monte Carlo: the empirical error of λ̂ against the GLS covariance P_λλ (fixed seeds): its
trace, each radar's variance and the correlations.

A 2-minute straight leg seen by several radars with 4–10 s antenna periods, σr = 70 m,
σφ = 0.0014 rad, λ of a few tenths of a degree. Plots come either from the small-angle linear
model (z = x + σr e1 w1 + σφ r e2 w2 + r λ e2) or from exact polar measurements
(range + σr w, azimuth + λ + σφ w). All runs are solved at once with normal_equations_batch,
the same code normal_equations uses (checked on a few runs through the public path).
"""

import numpy as np
import pytest

from _scenario import batch, leg_times, linear_plots, network, polar_plots
from radar_bias_ros.core.gls import normal_equations, normal_equations_batch, segment_information
from radar_bias_ros.core.information import solve_information

RUNS = 4000
SCENARIOS = {
    "three radars": (network([(0, 0), (1, -2), (225, 33)], periods=[4.0, 6.0, 10.0]),
                     [6e4, 1e5], [230.0, -60.0], [0.004, -0.005, 0.006]),
    "two radars": (network([(0, 0), (120, 40)], periods=[5.0, 8.0]),
                   [2e4, 9e4], [-150.0, -200.0], [-0.006, 0.003]),
    # nearly in line with both sites: the two λ strongly correlated (ρ ≈ 0.85); λ of 1 mrad, since
    # in this weak geometry a few mrad already bias the small-angle model (MSE +20 % at 6 mrad)
    "two radars in line": (network([(0, 0), (120, 40)], periods=[5.0, 8.0]),
                           [1.8e5, 9e4], [150.0, 60.0], [-0.001, 0.0005]),
}


def solve_runs(net, t, k, r, az, t0, ref=None):
    """λ̂ (runs, M), χ² (runs,) of every run; ref (runs, M) de-rotates each run's plots."""
    if ref is not None:
        az = az - ref[:, k]
    info, vec, wsq = normal_equations_batch(net, np.broadcast_to(t, r.shape), np.broadcast_to(k, r.shape),
                                            r, az, t0)
    y = np.linalg.solve(info, vec[..., None])[..., 0]
    lam = y[:, 4:] + (0.0 if ref is None else ref)
    return lam, wsq - np.sum(vec * y, axis=-1)


def check_covariance(err, p):
    """The empirical covariance of λ̂ − λ (runs, M) against P_λλ: each radar's variance within
    ±10 %, each correlation within 0.05 (its sampling error is ≈ (1 − ρ²)/√RUNS ≈ 0.016)."""
    emp = np.cov(err, rowvar=False, bias=True) + np.outer(err.mean(axis=0), err.mean(axis=0))
    np.testing.assert_array_less(np.abs(np.diag(emp) / np.diag(p) - 1.0), 0.10)
    corr = lambda c: c / np.sqrt(np.outer(np.diag(c), np.diag(c)))  # noqa: E731
    np.testing.assert_allclose(corr(emp), corr(p), rtol=0, atol=0.05)


def truth_covariance(net, t, k, x0, v, bias):
    r, az = polar_plots(net, t, k, x0, v, bias)
    return normal_equations(net, batch(t, k, r, az), 60.0, bias).solve().bias_covariance


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("model", ["polar", "linear"])
def test_mse_matches_trace_of_covariance(name, model):
    net, x0, v, bias = SCENARIOS[name]
    bias = np.asarray(bias)
    t, k = leg_times(net, 0.0, 120.0)
    g = np.random.default_rng(2024)
    if model == "polar":
        r, az = polar_plots(net, t, k, x0, v, bias, rng=g, runs=RUNS)
    else:
        r, az = linear_plots(net, t, k, x0, v, bias, g, RUNS)
    lam, chi2 = solve_runs(net, t, k, r, az, 60.0)
    p = truth_covariance(net, t, k, x0, v, bias)
    err = lam - bias
    mse = np.mean(np.sum(err**2, axis=1))
    assert abs(mse / np.trace(p) - 1.0) < 0.10
    check_covariance(err, p)
    dof = 2 * t.size - 4 - len(net)
    assert abs(np.mean(chi2) / dof - 1.0) < 0.03
    assert np.all(np.abs(err.mean(axis=0)) < 0.3 * np.sqrt(np.diag(p)))  # small-angle bias ≲ 0.2 σ


@pytest.mark.parametrize("name", SCENARIOS)
def test_one_de_rotation_removes_the_small_angle_bias(name):
    net, x0, v, bias = SCENARIOS[name]
    bias = np.asarray(bias)
    t, k = leg_times(net, 0.0, 120.0)
    r, az = polar_plots(net, t, k, x0, v, bias, rng=np.random.default_rng(7), runs=RUNS)
    first, _ = solve_runs(net, t, k, r, az, 60.0)
    second, _ = solve_runs(net, t, k, r, az, 60.0, ref=first)
    p = truth_covariance(net, t, k, x0, v, bias)
    err = second - bias
    assert abs(np.mean(np.sum(err**2, axis=1)) / np.trace(p) - 1.0) < 0.10
    check_covariance(err, p)
    assert np.all(np.abs(err.mean(axis=0)) < 0.1 * np.sqrt(np.diag(p)))  # ≈ sampling noise 0.016 σ


def test_batch_equals_public_path():
    net, x0, v, bias = SCENARIOS["three radars"]
    t, k = leg_times(net, 0.0, 120.0)
    r, az = polar_plots(net, t, k, x0, v, bias, rng=np.random.default_rng(9), runs=3)
    lam, _ = solve_runs(net, t, k, r, az, 60.0)
    for i in range(3):
        s = segment_information(net, batch(t, k, r[i], az[i]))
        sol = solve_information(s.information, s.vector, net.radar_ids)
        assert np.allclose(sol.azimuth_bias, lam[i], rtol=1e-9, atol=1e-12)
