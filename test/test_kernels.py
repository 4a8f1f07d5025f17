"""The compiled kernels (core/kernels.py) against the numpy reference they replace (gls.py,
segmenter.py with kernels.ENABLED off): each kernel on random inputs, and the whole online
estimator on fixed-seed turning traffic, paper model and all four kinds: the same segments
(aircraft, reason, times, plots per radar, counters) and estimates within 1e-12 relative
(5e-12 for all four kinds, see below)."""

import numpy as np
import pytest

from radar_bias_ros.core import gls, kernels
from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
from radar_bias_ros.core.model import DEFAULT_ESTIMATE, PAPER
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed: the reference runs")

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])


@pytest.fixture
def reference(monkeypatch):
    """Run the numpy reference route inside a `with reference():` block."""
    class Switch:
        def __enter__(self):
            monkeypatch.setattr(kernels, "ENABLED", False)

        def __exit__(self, *exc):
            monkeypatch.setattr(kernels, "ENABLED", True)
    monkeypatch.setattr(kernels, "ENABLED", True)
    return Switch


def _rows(rng, n, d):
    """Whitened rows of n plots with d unknowns, bias columns sparse (one radar each)."""
    h = rng.normal(size=(n, 2, d)) * 10.0 ** rng.integers(-3, 4, size=(n, 1, d))
    h[:, :, 4:] *= rng.random((n, 1, d - 4)) < 0.25
    return h, rng.normal(size=(n, 2)) * 1e3


@pytest.mark.parametrize("d", [8, 16, 20])
def test_normal_equations_kernels(reference, d):
    rng = np.random.default_rng(d)
    h, y = _rows(rng, 500, d)
    key = rng.integers(0, 7, size=500)
    got = gls.normal_from_rows(h, y), gls.grouped_normal_from_rows(h, y, key, 9), gls.group_sums(h, key, 9)
    with reference():
        want = gls.normal_from_rows(h, y), gls.grouped_normal_from_rows(h, y, key, 9), gls.group_sums(h, key, 9)
    for g, w in zip(got[0] + got[1] + (got[2],), want[0] + want[1] + (want[2],)):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=1e-14, atol=1e-14 * np.abs(w).max())
    if d == 8:  # the paper's model of 4 radars: rounded as numpy's BLAS does, bit for bit
        assert all(np.array_equal(g, w) for g, w in zip(got[0], want[0]))


def test_fit_chi2_kernel(reference):
    rng = np.random.default_rng(5)
    h, y = _rows(rng, 3000, 20)
    key = rng.integers(0, 300, size=3000)
    info, vec, wsq = gls.grouped_normal_from_rows(h, y, key, 300)
    counts = np.stack([np.bincount(key[h[:, 0, 4 + k] != 0], minlength=300) for k in range(4)], axis=1)
    from radar_bias_ros.core.model import BiasModel
    model = BiasModel(4, DEFAULT_ESTIMATE)
    got = gls.fit_chi2(info, vec, wsq, counts, model, 5)
    with reference():
        want = gls.fit_chi2(info, vec, wsq, counts, model, 5)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9 * wsq.max())


@pytest.fixture(scope="module")
def traffic():
    net = Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p) for i, (x, y, p) in enumerate(SITES_KM)))
    plots, _ = simulate(Scenario(net, BIAS, n_targets=12, duration=600.0, turn_fraction=0.3,
                                 gross_error_probability=0.01, seed=31))
    return net, [b for _, b in scan_batches(plots, net)]


def _run(net, batches, kinds):
    est = OnlineEstimator(net, EstimatorSettings(estimate=kinds))
    closed = [c for b in batches for c in est.add(b)] + est.flush()
    segments = [(c.target_id, c.reason, c.information.t_start, c.information.t_end,
                 c.information.plot_count.tolist()) for c in closed]
    return segments, dict(est.segmenter.stats), est.solve()


@pytest.mark.parametrize("kinds", [PAPER, DEFAULT_ESTIMATE], ids=["paper", "all_kinds"])
def test_estimator_kernels_equal_reference(reference, traffic, kinds):
    net, batches = traffic
    segments, stats, solution = _run(net, batches, kinds)
    with reference():
        want_segments, want_stats, want = _run(net, batches, kinds)
    assert len(segments) >= 40 and segments == want_segments
    assert stats == want_stats
    # The four-kind information is ill-conditioned (scaled eigenvalues to 1e-8): rounding moves λ̂
    # by 3e-13 when the reference itself sums each plot's HᵀH in another order (einsum instead of
    # matmul), and by 1.5e-12 with the kernels' rounding (measured); the paper's model by < 1e-12.
    rtol = 1e-12 if kinds == PAPER else 5e-12
    np.testing.assert_allclose(solution.azimuth_bias, want.azimuth_bias, rtol=rtol, atol=0.0)
    np.testing.assert_allclose(solution.covariance, want.covariance, rtol=rtol, atol=0.0)


def test_column_fsums_is_math_fsum():
    """The window's exact re-sum (information.InformationWindow.resum): correctly rounded, so
    equal to math.fsum bit for bit, on wide ranges, cancellation and half-way cases."""
    import math
    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(0, 200))
        a = rng.normal(size=(n, 4)) * 10.0 ** rng.integers(-20, 20, size=(n, 4))
        if trial % 3 == 0:  # a segment added, then taken out again
            a = np.concatenate([a, -a[::-1] * (1 + 1e-16 * rng.normal(size=a.shape))])
        if trial % 5 == 0:  # ties of the final rounding
            a = np.round(a * 4) / 4 + (rng.random(a.shape) < 0.5) * 2.0 ** -53
        want = np.array([math.fsum(c) for c in a.T])
        assert np.array_equal(kernels.column_fsums(a).view(np.int64), want.view(np.int64)), trial


def test_two_sum_rows_is_the_windows_two_sum():
    """The window's incremental totals (InformationWindow._accumulate): the compiled TwoSum of
    rows in order equals information._two_sum row after row, bit for bit, total and error term."""
    from radar_bias_ros.core.information import _two_sum
    rng = np.random.default_rng(4)
    for trial in range(50):
        rows = rng.normal(size=(int(rng.integers(1, 40)), 9)) * 10.0 ** rng.integers(-12, 12, size=(1, 9))
        sign = -1.0 if trial % 2 else 1.0
        total, comp = rng.normal(size=9) * 1e6, rng.normal(size=9) * 1e-11
        want_t, want_c = total.copy(), comp.copy()
        for r in rows:
            _two_sum(want_t, want_c, sign * r)
        kernels.two_sum_rows(total, comp, rows, sign)
        assert np.array_equal(total.view(np.int64), want_t.view(np.int64)), trial
        assert np.array_equal(comp.view(np.int64), want_c.view(np.int64)), trial
