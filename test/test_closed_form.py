"""Closed form (paper eq. 8) against the general GLS at frozen geometry, and its degenerate cases."""

import numpy as np
import pytest

from radar_bias_ros.core.closed_form import (accuracy, accuracy_grid, closed_form_covariance,
                                             general_gls_covariance, scan_times)
from radar_bias_ros.core.geometry import directions
from radar_bias_ros.core.network import Network, Radar


def random_network(rng, m):
    return Network(tuple(Radar(f"R{k}", *rng.uniform(-3e5, 3e5, 2), rng.uniform(50, 150),
                               rng.uniform(1e-3, 3e-3), rng.uniform(4, 10), int(rng.integers(5, 30)))
                         for k in range(m)))


def eq8_literal(net, point):
    """Eq. 8 exactly as printed: diag(σφ²/N) + R⁻¹ V Σ⁻¹ Vᵀ R⁻¹ / u, u = Σ_{k<l} ... (e2_k·e1_l)²."""
    n = net.plots_per_segment
    r, e1, e2 = directions(net.sites, np.asarray(point)[None, :])
    v = e2 @ e2.T
    sigma_inv = np.diag(n / net.sigma_range**2)
    w = n / net.sigma_range**2
    u = sum(w[k] * w[l] * (e2[k] @ e1[l]) ** 2 for k in range(len(n)) for l in range(k + 1, len(n)))
    rinv = np.diag(1 / r)
    return np.diag(net.sigma_azimuth**2 / n) + rinv @ v @ sigma_inv @ v.T @ rinv / u


@pytest.mark.parametrize("m", range(2, 9))
def test_eq8_equals_general_gls_with_equal_mean_times(m):
    rng = np.random.default_rng(100 + m)
    for _ in range(10):
        net = random_network(rng, m)
        p = rng.uniform(-3e5, 3e5, 2)
        cov, obs = closed_form_covariance(net, p)
        gls = general_gls_covariance(net, p)
        assert obs
        assert np.max(np.abs(cov - gls)) <= 1e-9 * np.max(np.abs(gls))
        assert np.allclose(cov, eq8_literal(net, p), rtol=1e-9, atol=0)


def test_flipping_e2_in_the_library_leaves_covariance_and_flips_only_lambda(monkeypatch):
    """The trap of the method: e2's sign is a convention. The library's GLS (eq. 5) fitted with
    e2 → −e2 must give the same P_λλ (and so J and eq. 8) and λ̂ of the opposite sign."""
    from _scenario import batch, leg_times, polar_plots

    from radar_bias_ros.core import gls, information

    rng = np.random.default_rng(7)
    net = random_network(rng, 4)
    time, radar = leg_times(net, 0.0, 120.0)
    bias = np.array([2e-3, -1e-3, 3e-3, 0.5e-3])
    plots = batch(time, radar, *polar_plots(net, time, radar, [5e4, 1.2e5], [150.0, -80.0], bias, rng=rng))

    def fit():
        info = gls.segment_information(net, plots)
        return information.solve_information(info.information, info.vector, net.radar_ids)

    straight = fit()
    unit_vectors = gls.unit_vectors
    monkeypatch.setattr(gls, "unit_vectors", lambda az: (unit_vectors(az)[0], -unit_vectors(az)[1]))
    flipped = fit()
    np.testing.assert_allclose(flipped.covariance, straight.covariance, rtol=1e-9)
    np.testing.assert_allclose(flipped.azimuth_bias, -straight.azimuth_bias, rtol=1e-9)
    assert np.all(np.abs(straight.azimuth_bias - bias) < 3 * np.sqrt(np.diag(straight.covariance)))


def test_unequal_mean_times_make_eq8_optimistic():
    rng = np.random.default_rng(3)
    for m in range(2, 7):
        net = random_network(rng, m)
        p = rng.uniform(-3e5, 3e5, 2)
        times = [t + rng.uniform(-60, 60) for t in scan_times(net.plots_per_segment, net.rotation_period)]
        gls = general_gls_covariance(net, p, times=times)
        cov, _ = closed_form_covariance(net, p)
        diff = np.linalg.eigvalsh(gls - cov)
        assert diff.min() >= -1e-9 * np.abs(diff).max()  # P_GLS ⪰ P_eq8
        assert np.trace(gls) > np.trace(cov) * (1 + 1e-6)


def nsk(n=4, pps=20):
    sites = [(0, 0), (1e3, -2e3), (225e3, 33e3), (25e3, 380e3)][:n]
    return Network(tuple(Radar(f"R{k}", x, y, 70.0, 0.0014, 10.0, pps) for k, (x, y) in enumerate(sites)))


def test_not_observable_cases_give_inf_never_nan():
    one = nsk(1)
    line = Network((Radar("A", 0, 0, 70, 0.0014), Radar("B", 3e4, 1e4, 70, 0.0014),
                    Radar("C", -6e4, -2e4, 70, 0.0014)))
    cases = [(one, [5e4, 5e4]), (line, [1.5e5, 5e4]), (line, [7.5e4, 2.5e4]), (nsk(4), [1e3, -2e3])]
    for net, p in cases:
        cov, obs = closed_form_covariance(net, p)
        j, jk = accuracy(net, p)
        assert not obs and np.all(np.isposinf(cov)) and np.isposinf(j) and np.all(np.isposinf(jk))
        assert np.all(np.isposinf(general_gls_covariance(net, p)))
    cov, obs = closed_form_covariance(nsk(2), [5e4, 5e4])
    assert obs and np.all(np.isfinite(cov))


def test_accuracy_is_trace_and_diagonal_and_grid_matches_points():
    net = nsk(4)
    x = np.linspace(-4e5, 6e5, 37)
    y = np.linspace(-3e5, 7e5, 23)
    j, jk = accuracy_grid(net, x, y)
    pts = np.stack(np.meshgrid(x, y), -1)
    cov, obs = closed_form_covariance(net, pts)
    assert j.shape == (23, 37) and jk.shape == (23, 37, 4)
    assert np.allclose(jk, np.diagonal(cov, axis1=-2, axis2=-1), rtol=1e-12)
    assert np.allclose(j, np.trace(cov, axis1=-2, axis2=-1), rtol=1e-12)
    j2, jk2 = accuracy(net, pts)
    assert np.array_equal(j, j2) and np.array_equal(jk, jk2)
    j1, _ = accuracy_grid(net, x, y, workers=1)
    assert np.array_equal(j, j1)
    x0 = np.array([0.0, 1e3, 2e3])
    jg, _ = accuracy_grid(net, x0, np.array([-2e3, 0.0]))  # cells on sites (0,0) and (1,-2) km
    assert np.isposinf(jg[1, 0]) and np.isposinf(jg[0, 1]) and np.all(~np.isnan(jg))


def test_more_plots_better_accuracy_and_sigma_phi_floor():
    net = nsk(4)
    p = np.array([1e5, 1e5])
    j20, jk20 = accuracy(net, p)
    j40, _ = accuracy(net, p, plots_per_segment=np.full(4, 40.0))
    assert np.isclose(j40, j20 / 2, rtol=1e-12)  # every term scales as 1/N
    assert np.all(jk20 > 0.0014**2 / 20)


def test_bad_input_is_an_error():
    net = nsk(3)
    with pytest.raises(ValueError):
        accuracy(net, [np.nan, 0.0])
    with pytest.raises(ValueError):
        accuracy(net, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        accuracy(net, [1.0, 0.0], plots_per_segment=[20, 0, 20])
    with pytest.raises(ValueError):
        accuracy_grid(net, [0.0, np.inf], [0.0])
