"""Offline pipeline: same result as a live-style loop, estimate sequences, window, iterations."""

import math

import numpy as np
import pytest

from radar_bias_ros.core.information import InformationWindow
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.model import DEFAULT_ESTIMATE, BiasModel
from radar_bias_ros.core.pipeline import estimate, estimate_sequence
from radar_bias_ros.core.segmenter import Segmenter, SegmenterConfig
from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


@pytest.fixture(scope="module")
def data():
    net = novosibirsk()
    plots, _ = simulate(Scenario(net, BIAS, n_targets=12, duration=900.0, turn_fraction=0.2, seed=21))
    return net, [b for _, b in scan_batches(plots, net)]


def test_matches_a_live_style_loop(data):
    net, batches = data
    solution, stats = estimate(net, batches, window_length=600.0)
    model = BiasModel(len(net), DEFAULT_ESTIMATE)
    seg, window = Segmenter(net, model=model), InformationWindow(net.radar_ids, 600.0, kinds=model.kinds)
    newest = -math.inf
    for b in batches:
        newest = max(newest, float(b.time.max()))
        for c in seg.add(b):
            window.add(c.information)
        window.expire(newest)
    for c in seg.flush():
        window.add(c.information)
    window.expire(newest)
    live = window.solve()
    assert np.array_equal(solution.azimuth_bias, live.azimuth_bias)
    assert np.array_equal(solution.covariance, live.covariance)
    assert np.array_equal(solution.full_covariance, live.full_covariance)
    assert solution.segment_count == live.segment_count and stats == seg.stats


def test_sequence_ends_at_the_estimate(data):
    net, batches = data
    seq = list(estimate_sequence(net, batches))
    times = [t for t, _ in seq]
    assert len(seq) > 5 and times == sorted(times)
    counts = [s.segment_count for _, s in seq]
    assert counts == sorted(counts)
    final, _ = estimate(net, batches)
    assert np.array_equal(seq[-1][1].azimuth_bias, final.azimuth_bias)


def test_window_forgets_old_segments(data):
    net, batches = data
    whole, _ = estimate(net, batches)
    short, _ = estimate(net, batches, window_length=300.0)
    assert 0 < short.segment_count < whole.segment_count
    assert short.accuracy > whole.accuracy


def test_iterations_fix_a_large_bias():
    net = novosibirsk()
    lam = np.radians([1.5, -1.5, 1.2, -1.0])
    plots, _ = simulate(Scenario(net, lam, n_targets=16, duration=900.0, seed=5))
    batches = [b for _, b in scan_batches(plots, net)]
    once, _ = estimate(net, batches, estimate=("azimuth_bias",))  # the paper's model: nothing absorbs it
    twice, _ = estimate(net, batches, iterations=2, estimate=("azimuth_bias",))
    z1 = np.abs(once.azimuth_bias - lam) / np.sqrt(np.diag(once.covariance))
    z2 = np.abs(twice.azimuth_bias - lam) / np.sqrt(np.diag(twice.covariance))
    assert np.max(z1) > 3  # the small-angle model alone is biased at 1.5°
    assert np.all(z2 < 3)


def test_no_plots_gives_an_unobservable_estimate():
    net = novosibirsk()
    solution, stats = estimate(net, [])
    assert not solution.observable.any() and math.isinf(solution.accuracy) and stats["plots"] == 0


def test_bad_arguments():
    net = novosibirsk()
    with pytest.raises(ValueError):
        estimate(net, [], iterations=0)
    with pytest.raises(ValueError):
        estimate(net, [], window_length=-1.0)
    with pytest.raises(ValueError):
        estimate(net, [], SegmenterConfig(), reference_bias=[0.0])
