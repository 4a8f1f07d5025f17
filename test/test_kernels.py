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


def test_run_store_take_kernel(reference):
    """_RunStore.take by kernels.take_runs: the same columns, bounds and store left as the numpy route."""
    from radar_bias_ros.core.plots import PlotBatch
    from radar_bias_ros.core.run_store import _RunStore

    def fill(rng):
        store = _RunStore(capacity=64)
        for step in range(5):  # batches of interleaved runs, grown past the capacity
            n = int(rng.integers(50, 300))
            store.append(PlotBatch(rng.random(n), rng.integers(0, 4, n), np.array(["a"] * n), rng.random(n),
                                   rng.random(n)), rng.integers(3 * step, 3 * step + 40, n))
        return store

    for seed in range(20):
        rng = np.random.default_rng(seed)
        ids = rng.choice(60, int(rng.integers(1, 30)), replace=False).tolist()  # some without plots
        got_store = fill(np.random.default_rng(seed + 100))
        got = got_store.take(ids)
        with reference():
            want_store = fill(np.random.default_rng(seed + 100))
            want = want_store.take(ids)
        assert np.array_equal(got[1], want[1])
        for k in ("time", "radar", "range", "azimuth"):
            assert got[0][k].dtype == want[0][k].dtype and np.array_equal(got[0][k], want[0][k])
        assert got_store.size == want_store.size
        assert np.array_equal(got_store.floats[:, :got_store.size], want_store.floats[:, :want_store.size])
        assert np.array_equal(got_store.ints[:, :got_store.size], want_store.ints[:, :want_store.size])


@pytest.mark.parametrize("kinds", [PAPER, ("azimuth_bias", "range_gain"), DEFAULT_ESTIMATE],
                         ids=["paper", "gain", "all_kinds"])
def test_plot_rows_kernel(reference, kinds):
    """gls.plot_rows by kernels.plot_rows: every entry of h and y bit for bit (signed zeros too:
    a radar at the origin of Π, velocities of exactly 0), in any leading shape."""
    from radar_bias_ros.core.geometry import unit_vectors
    from radar_bias_ros.core.model import BiasModel
    net = Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p) for i, (x, y, p) in enumerate(SITES_KM)))
    model = BiasModel(4, kinds)
    rng = np.random.default_rng(len(kinds))
    for shape in [(300,), (300, 1), (4, 25)]:
        radar = rng.integers(0, 4, size=shape)
        az = rng.uniform(0.0, 2 * np.pi, size=shape)
        az.flat[:8] = [0.0, np.pi / 2, np.pi, 3 * np.pi / 2, -0.0, 1e-300, np.pi / 4, 5 * np.pi / 4]
        e1, e2 = unit_vectors(az)
        t = rng.normal(size=shape) * 100.0
        t.flat[:3] = [0.0, -0.0, 1e-310]
        r = rng.uniform(1e3, 4e5, size=shape)
        v = rng.normal(size=shape + (2,)) * 200.0
        v.reshape(-1, 2)[::3] = 0.0
        v.reshape(-1, 2)[1::7] = -0.0
        track = r + rng.normal(size=shape)
        got = gls.plot_rows(net, model, t, radar, r, e1, e2, v, track)
        with reference():
            want = gls.plot_rows(net, model, t, radar, r, e1, e2, v, track)
        for g, w in zip(got, want):
            assert g.shape == w.shape and g.dtype == w.dtype
            assert np.array_equal(g.view(np.int64), w.view(np.int64))


def test_window_starts_kernel():
    """kernels.window_starts: np.searchsorted(t, t − window, "left") of each run, ties and runs of one plot included."""
    rng = np.random.default_rng(7)
    lengths = rng.integers(1, 60, size=40)
    bounds = np.concatenate(([0], np.cumsum(lengths)))
    time = np.concatenate([np.sort(np.round(rng.uniform(0, 100, n) * 2) / 2) + 1e9 for n in lengths])
    for window in (0.5, 12.0, 1e3):
        want = np.concatenate([np.searchsorted(t, t - window, side="left") for t in np.split(time, bounds[1:-1])])
        assert np.array_equal(kernels.window_starts(time, bounds, window), want)


@pytest.mark.parametrize("kinds,settled", [(PAPER, False), (DEFAULT_ESTIMATE, False), (DEFAULT_ESTIMATE, True)],
                         ids=["paper", "all_kinds_free", "all_kinds_settled"])
@pytest.mark.parametrize("tight", [False, True], ids=["default", "tight"])
def test_split_kernel_equal_reference(monkeypatch, traffic, kinds, settled, tight):
    """split_kernel against run_splitter._RunSplitter (its reference) on the same batches: every
    piece (run, bounds, reason, sums and spans bit for bit), the dropped plots, the sums left and
    every counter, on turning traffic with gross errors, with the paper's test model, the
    four-kind free one (λ, b, τ) and the settled one; "tight" makes the outlier, window and trim
    branches frequent (short windows, a loose gate, a long look-ahead)."""
    import copy

    from radar_bias_ros.core.model import BiasModel
    from radar_bias_ros.core.segmenter import Segmenter, SegmenterConfig
    from radar_bias_ros.core.split_batch import _SplitBatch
    net, batches = traffic
    config = SegmenterConfig(manoeuvre_window=6.0, window_significance=0.05, outlier_gate=1e-2,
                             outlier_lookahead=6, min_duration=10.0, min_plots_per_radar=3) if tight else None
    compiled, seen = _SplitBatch._compiled_pieces, []

    def both(batch):
        twin = copy.copy(batch)
        twin.seg = copy.copy(batch.seg)
        twin.seg.stats = copy.copy(batch.seg.stats)
        for name in ("cum", "keep", "chi", "dof", "ok"):
            setattr(twin, name, getattr(batch, name).copy())
        want = twin._reference_pieces()
        got = compiled(batch)
        seen.append(len(got))
        assert [p[:4] for p in got] == [p[:4] for p in want]
        assert all(g[4].tobytes() == w[4].tobytes() and g[5:] == w[5:] for g, w in zip(got, want))
        assert batch.seg.stats == twin.seg.stats
        for name in ("cum", "keep"):
            assert np.array_equal(getattr(batch, name), getattr(twin, name))
        return got
    monkeypatch.setattr(_SplitBatch, "_compiled_pieces", both)
    seg = Segmenter(net, config, BiasModel(len(net), kinds))
    for b in batches:
        seg.add(b, settled=settled)
    seg.flush()
    assert sum(seen) >= 40 and seg.stats["manoeuvre"] > 0 and seg.stats["outlier"] > 0
    assert seg.stats["trimmed"] > 0 or not tight


def test_paper_residual_kernel():
    """kernels.paper_residual: fit_chi2's χ² and dof of the paper's model as gls.fit_residual gives
    them, bit for bit (χ² clipped at 0; -0.0 and NaN as np.maximum gives them)."""
    rng = np.random.default_rng(2)
    counts = rng.integers(0, 6, size=(500, 4)) * (rng.random((500, 4)) < 0.6)
    wsq = rng.uniform(0, 100, 500)
    quadratic = wsq - rng.normal(size=500) * 5.0
    quadratic[:5] = wsq[:5]  # χ² exactly 0 ...
    wsq[5], quadratic[5] = -0.0, 0.0  # ... and -0.0
    quadratic[6] = np.nan
    seen = (counts > 0.5).sum(axis=1)
    want = gls.fit_residual(wsq, quadratic, counts.astype(float), gls.MOTION + np.where(seen >= 2, seen, 0))
    got = kernels.paper_residual(wsq, quadratic, counts.astype(float), gls.MOTION)
    assert np.array_equal(got[0].view(np.int64), want[0].view(np.int64))
    assert got[1].dtype == want[1].dtype and np.array_equal(got[1], want[1])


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
