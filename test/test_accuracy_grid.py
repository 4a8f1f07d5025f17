"""Accuracy grid (core.accuracy_grid) and its disk cache (io.grid_cache): look-ups vs eq. 8.

Interpolation error bound used here: 2 × grid.error_bound (≤ 2 × tolerance). error_bound is
the largest relative miss of the log-J_k bilinear interpolant at every interpolated cell's
centre and edge midpoints (measured at build time). For a function locally quadratic over a
cell the bilinear error is a·s(1−s) + b·t(1−t), whose maximum is at most the sum of the two
edge-midpoint misses: hence the factor 2. Observed at 200 000 random points: max/error_bound
≈ 0.97–0.99 at 1, 2 and 5 km resolution (Novosibirsk network).
"""

from __future__ import annotations

import numpy as np
import pytest

from radar_bias_ros.core import closed_form
from radar_bias_ros.core.accuracy_grid import AccuracyGrid, GridSpec, build_grid, default_spec
from radar_bias_ros.core.grid_interpolator import GridInterpolator
from radar_bias_ros.core.grid_key import grid_key
from radar_bias_ros.core.occupancy import occupancy_levels
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.io import grid_cache

SITES_KM = [(0, 0), (1, -2), (225, 33), (25, 380)]  # the paper's Novosibirsk network


def novosibirsk(sigma_range: float = 70.0, n: int = 20) -> Network:
    return Network(tuple(Radar(f"R{k + 1}", x * 1e3, y * 1e3, sigma_range, 0.0014, plots_per_segment=n)
                         for k, (x, y) in enumerate(SITES_KM)))


@pytest.fixture(scope="module")
def net() -> Network:
    return novosibirsk()


@pytest.fixture(scope="module")
def grid(net) -> AccuracyGrid:
    return build_grid(net, default_spec(net, resolution=2000.0))


def random_points(spec: GridSpec, n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack((rng.uniform(spec.x_min, spec.x_max, n), rng.uniform(spec.y_min, spec.y_max, n)))


def test_spec_covers_sites_and_refuses_bad_bounds(net):
    spec = default_spec(net, margin=50e3, resolution=1000.0)
    assert spec.x_min <= -50e3 and spec.x[-1] >= 275e3 and spec.y_min <= -52e3 and spec.y[-1] >= 430e3
    assert np.allclose(np.diff(spec.x), 1000.0) and spec.x.size == spec.nx
    for bad in [(0, 0, 0, 1, 1), (0, 1, 0, 1, 0), (0, 1, 0, 1, -5), (0, np.nan, 0, 1, 1), (0, 1e9, 0, 1e9, 1)]:
        with pytest.raises(ValueError):
            GridSpec(*bad)


def test_nodes_are_eq8_exactly(net, grid):
    j, jk = closed_form.accuracy_grid(net, grid.spec.x, grid.spec.y)
    np.testing.assert_array_equal(grid.per_radar, jk)
    np.testing.assert_allclose(grid.accuracy, j, rtol=1e-12)


def test_interpolation_within_bound_at_random_points(net, grid):
    assert 0 < grid.error_bound <= grid.tolerance
    pts = random_points(grid.spec, 50_000)
    acc, per = GridInterpolator(grid, net)(pts)
    acc_exact, per_exact = closed_form.accuracy(net, pts)
    assert np.all(np.isfinite(acc))
    assert np.max(np.abs(per / per_exact - 1)) <= 2 * grid.error_bound
    assert np.max(np.abs(acc / acc_exact - 1)) <= 2 * grid.error_bound
    np.testing.assert_allclose(acc, per.sum(axis=1), rtol=1e-12)  # J = Σ J_k


def test_log_interpolation_beats_linear(net, grid):
    """Why log J_k: on the same cells, linear interpolation of J_k misses ≈ 10× more."""
    lookup = GridInterpolator(grid, net)
    pts = random_points(grid.spec, 20_000, seed=3)
    i, j, s, t = lookup.locate(pts)
    cell = (i >= 0) & ~grid.exact_cell[j, np.maximum(i, 0)]
    i, j, s, t = i[cell], j[cell], s[cell, None], t[cell, None]
    c = grid.per_radar
    linear = (1 - t) * ((1 - s) * c[j, i] + s * c[j, i + 1]) + t * ((1 - s) * c[j + 1, i] + s * c[j + 1, i + 1])
    exact = closed_form.accuracy(net, pts[cell])[1]
    log_err = np.max(np.abs(lookup(pts[cell])[1] / exact - 1))
    assert np.max(np.abs(linear / exact - 1)) > 3 * log_err


def test_outside_grid_and_near_sites_are_exact(net, grid):
    lookup = GridInterpolator(grid, net)
    pts = np.array([[-500e3, 0.0], [1e6, 1e6], [30.0, 40.0], [225e3 + 150.0, 33e3], [25e3, 380e3 - 90.0]])
    acc, per = lookup(pts)
    acc_exact, per_exact = closed_form.accuracy(net, pts)
    np.testing.assert_array_equal(acc, acc_exact)
    np.testing.assert_array_equal(per, per_exact)
    assert grid.exact_cell[0:60, 45:56].any()  # the cells around the airport pair are evaluated exactly


def test_unobservable_is_inf_never_nan():
    """Two radars: λ is not observable on the line through both sites (u = 0)."""
    net = Network((Radar("A", 0.0, 0.0, 70.0, 0.0014), Radar("B", 100e3, 0.0, 70.0, 0.0014)))
    grid = build_grid(net, GridSpec(-50e3, 150e3, -40e3, 40e3, 2000.0))
    assert np.isinf(grid.accuracy[grid.spec.y == 0.0]).all()
    lookup = GridInterpolator(grid, net)
    pts = np.array([[37e3, 0.0], [0.0, 0.0], [180e3, 0.0], [37e3, 500.0], [37e3, 30e3]])
    acc, per = lookup(pts)
    assert not np.isnan(acc).any() and not np.isnan(per).any()
    assert np.isinf(acc[:3]).all() and np.isinf(per[:3]).all()
    acc_exact, _ = closed_form.accuracy(net, pts[3:])
    np.testing.assert_allclose(acc[3:], acc_exact, rtol=2 * grid.error_bound)
    levels, lo, hi = occupancy_levels(grid.accuracy)
    assert lo == pytest.approx(np.sqrt(np.min(grid.accuracy)), rel=1e-12) and hi > lo
    assert (levels[grid.spec.y == 0.0] == -1).all() and levels.max() <= 100 and levels[levels >= 0].min() == 0


def test_plots_per_segment_override(net):
    spec = GridSpec(50e3, 100e3, 50e3, 100e3, 5000.0)
    base = build_grid(net, spec)
    more = build_grid(net, spec, plots_per_segment=[80, 80, 80, 80])
    np.testing.assert_allclose(more.accuracy, base.accuracy / 4, rtol=1e-9)  # J ∝ 1/N when all N_k scale
    with pytest.raises(ValueError):
        build_grid(net, spec, plots_per_segment=[20, 20])
    assert grid_key(net, spec) != grid_key(net, spec, [80, 80, 80, 80])


def test_key_depends_on_every_input(net):
    spec = GridSpec(0, 10e3, 0, 10e3, 1000.0)
    key = grid_key(net, spec)
    assert key == grid_key(novosibirsk(), spec)
    assert key != grid_key(novosibirsk(sigma_range=71.0), spec)
    assert key != grid_key(novosibirsk(n=21), spec)
    assert key != grid_key(net, GridSpec(0, 10e3, 0, 10e3, 500.0))
    assert key != grid_key(net, spec, tolerance=2e-3)


# ------------------------------------------------------------------------------------ cache


def test_cache_round_trip_and_hit(net, tmp_path):
    spec = GridSpec(-20e3, 60e3, -20e3, 60e3, 4000.0)
    grid, status = grid_cache.load_or_build_grid(net, spec, tmp_path)
    assert status.startswith("built") and "cached at" in status
    again, status = grid_cache.load_or_build_grid(net, spec, tmp_path, build=_must_not_build)
    assert status.startswith("cache hit")
    np.testing.assert_array_equal(again.per_radar, grid.per_radar)
    np.testing.assert_array_equal(again.exact_cell, grid.exact_cell)
    assert again.error_bound == grid.error_bound and again.radar_ids == grid.radar_ids
    assert [p.name for p in tmp_path.iterdir()] == [grid_cache.cache_path(tmp_path, grid_key(net, spec)).name]


def test_changed_config_recomputes(net, tmp_path):
    spec = GridSpec(0, 40e3, 0, 40e3, 4000.0)
    grid_cache.load_or_build_grid(net, spec, tmp_path)
    other, status = grid_cache.load_or_build_grid(novosibirsk(sigma_range=100.0), spec, tmp_path)
    assert status.startswith("built")
    assert len(list(tmp_path.glob("*.npz"))) == 2


def _must_not_build(*args, **kwargs):
    raise AssertionError("the cache should have been used")


def _corrupt_cases(path, key):
    data = path.read_bytes()
    yield "truncated", data[: len(data) // 2]
    yield "garbage", b"not a zip file at all"
    yield "empty", b""
    arrays = grid_cache.load(path, key)
    arrays["per_radar"] = arrays["per_radar"] * 1.01  # content changed, stored hash kept
    import io
    buf = io.BytesIO()
    with np.load(path) as npz:
        np.savez(buf, **arrays, _key=npz["_key"], _sha256=npz["_sha256"])
    yield "tampered", buf.getvalue()
    buf = io.BytesIO()
    np.savez(buf, **grid_cache.load(path, key), _key=np.array("0" * 64),
             _sha256=np.array(grid_cache.content_sha256(grid_cache.load(path, key))))
    yield "other key", buf.getvalue()


def test_corrupt_cache_is_detected_and_rebuilt(net, tmp_path):
    spec = GridSpec(0, 40e3, 0, 40e3, 4000.0)
    key = grid_key(net, spec)
    path = grid_cache.cache_path(tmp_path, key)
    good, _ = grid_cache.load_or_build_grid(net, spec, tmp_path)
    for what, content in list(_corrupt_cases(path, key)):
        path.write_bytes(content)
        with pytest.raises(grid_cache.CacheCorrupt):
            grid_cache.load(path, key)
        grid, status = grid_cache.load_or_build_grid(net, spec, tmp_path)
        assert status.startswith("rebuilt (cache corrupt"), (what, status)
        np.testing.assert_array_equal(grid.per_radar, good.per_radar)
        assert grid_cache.load_or_build_grid(net, spec, tmp_path, build=_must_not_build)[1].startswith("cache hit")
    assert not list(tmp_path.glob("*.tmp"))  # atomic writes leave no temporaries


def test_unwritable_or_disabled_cache_still_serves(net, tmp_path):
    spec = GridSpec(0, 40e3, 0, 40e3, 4000.0)
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache dir should be")
    grid, status = grid_cache.load_or_build_grid(net, spec, blocker / "cache")
    assert "not cached" in status and grid.per_radar.shape == (spec.ny, spec.nx, 4)
    assert grid_cache.load_or_build_grid(net, spec, "")[1].endswith("cache disabled")
