"""Straight-segment detection: accuracy vs truth and vs the true-leg σ, rejections, determinism.

The σ yardstick is _oracle.true_leg_sigma: GLS over the simulator's true straight legs, computed
by the test. The estimator measures 1.02–1.06 of it here; 0.95–1.15 fails an estimator that
takes turns as straight (σ too good) or throws away half of its good segments (σ × ≈1.4).
"""

import numpy as np
import pytest

import _oracle
from _oracle import SIGMA_RATIO, true_leg_sigma
from radar_bias_ros.core.model import DEFAULT_ESTIMATE
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.pipeline import estimate
from radar_bias_ros.core.plots import PlotBatch
from radar_bias_ros.core.segmenter import Segmenter, SegmenterConfig
from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


def traffic(turn_fraction: float, seed: int, **kw):
    net = novosibirsk()
    sc = Scenario(net, BIAS, n_targets=16, duration=900.0, turn_fraction=turn_fraction, seed=seed, **kw)
    plots, truth = simulate(sc)
    return net, plots, truth, [b for _, b in scan_batches(plots, net)]


def run(net, batches, config=None):
    seg = Segmenter(net, config)
    out = [c for b in batches for c in seg.add(b)] + seg.flush()
    return seg, out


def check_against_truth(net, plots, truth, solution):
    """λ̂ within 3σ of the true λ and σ within SIGMA_RATIO of the true-leg oracle."""
    oracle = true_leg_sigma(net, plots, truth, kinds=DEFAULT_ESTIMATE)  # the estimator's model
    return _oracle.check_against_truth(solution, BIAS, oracle)


@pytest.fixture(scope="module")
def straight():
    return traffic(0.0, seed=11)


@pytest.fixture(scope="module")
def turning():
    return traffic(0.3, seed=12)


def test_straight_traffic_estimate_and_sigma(straight):
    net, plots, truth, batches = straight
    solution, stats = estimate(net, batches)
    check_against_truth(net, plots, truth, solution)
    assert stats["accepted"] >= 16 and stats["used"] > 0.8 * len(plots)


def test_turns_are_not_taken_as_straight(turning):
    net, plots, truth, batches = turning
    solution, stats = estimate(net, batches)
    check_against_truth(net, plots, truth, solution)  # σ is not optimistic
    assert stats["manoeuvre"] > 0 and stats["too_short"] > 0


def test_segments_hold_few_turn_plots(turning):
    net, plots, truth, batches = turning
    seg, closed = run(net, batches)
    assert closed
    in_turn = 0
    for c in closed:
        s = c.information
        sel = (plots.target == c.target_id) & (plots.time >= s.t_start) & (plots.time <= s.t_end)
        in_turn += int(np.sum(truth.kind[sel] == 1))
    assert in_turn < 0.1 * seg.stats["used"]


def test_deterministic(straight):
    net, _, _, batches = straight
    a = run(net, batches)[1]
    b = run(net, batches)[1]
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.target_id == y.target_id and x.reason == y.reason
        assert np.array_equal(x.information.information, y.information.information)
        assert np.array_equal(x.information.vector, y.information.vector)


def test_batching_does_not_change_segments(straight):
    net, plots, _, batches = straight
    coarse = [plots[i:i + 500] for i in range(0, len(plots), 500)]
    a, b = run(net, batches)[1], run(net, coarse)[1]
    key = lambda c: (str(c.target_id), c.information.t_start, c.information.t_end)  # noqa: E731
    assert sorted(map(key, a)) == sorted(map(key, b))


def test_duplicates_are_counted_and_harmless(straight):
    net, _, _, batches = straight
    base_seg, base = run(net, batches[:600])
    doubled = [b for batch in batches[:600] for b in (batch, batch)]
    seg, closed = run(net, doubled)
    assert seg.stats["duplicate"] == sum(len(b) for b in batches[:600])
    assert len(closed) == len(base)
    assert all(np.array_equal(x.information.vector, y.information.vector) for x, y in zip(closed, base))


def test_late_plots_are_out_of_order(straight):
    net, _, _, batches = straight
    seg = Segmenter(net, SegmenterConfig(reorder_window=2.0, release_step=1.0))
    for b in batches[:400]:
        seg.add(b)
    late = batches[100]
    late = PlotBatch(late.time - 0.5, late.radar, late.target, late.range, late.azimuth)  # not duplicates
    seg.add(late)
    for b in batches[400:420]:
        seg.add(b)
    assert seg.stats["out_of_order"] == len(late)
    assert seg.stats["duplicate"] == 0


def test_gross_errors_are_rejected_as_outliers():
    net, plots, truth, batches = traffic(0.0, seed=13, gross_error_probability=0.02)
    solution, stats = estimate(net, batches)
    assert stats["outlier"] > 0.5 * truth.gross.sum()
    assert np.all(np.isfinite(solution.azimuth_bias)) and np.all(np.isfinite(solution.covariance))
    check_against_truth(net, plots, truth, solution)


def test_invalid_plots_are_counted(straight):
    net, _, _, batches = straight
    b = batches[0]
    bad = PlotBatch(np.r_[b.time, np.nan, b.time[0]], np.r_[b.radar, 0, 9], np.concatenate([b.target, ["X", "Y"]]),
                    np.r_[b.range, 1e5, 1e5], np.r_[b.azimuth, 0.1, 0.1])
    seg = Segmenter(net)
    seg.add(bad)
    assert seg.stats["invalid"] == 2 and seg.stats["plots"] == len(b) + 2


def test_a_single_radar_gives_no_segment(straight):
    net, plots, _, _ = straight
    seg, closed = run(net, [plots[plots.radar == 0]])
    assert closed == [] and seg.stats["too_short"] > 0 and seg.open_count == 0


def test_open_runs_close_when_aircraft_fall_silent(straight):
    net, plots, _, batches = straight
    seg = Segmenter(net)
    for b in batches:
        seg.add(b)
    assert seg.open_count <= 16
    late = plots[plots.time > plots.time[-1] - 1.0]
    # a batch far in the future: every aircraft has been silent for longer than max_gap
    seg.add(PlotBatch(late.time[:1] + 1000.0, late.radar[:1], np.array(["FFFFFF"]), late.range[:1], late.azimuth[:1]))
    assert seg.open_count == 0


def test_reference_bias_is_latched_and_checked(straight):
    net, _, _, batches = straight
    with pytest.raises(ValueError):
        Segmenter(net).add(batches[0], reference_bias=[0.0, 0.0])
    seg, closed = run(net, batches[:800], SegmenterConfig(reference_bias=BIAS))
    assert closed


@pytest.mark.parametrize("bad", [{"epsilon": 0.0}, {"delta": -1.0}, {"significance": 1.0},
                                 {"min_radars": 0}, {"max_gap": float("nan")}])
def test_config_is_validated(bad):
    with pytest.raises(ValueError):
        SegmenterConfig(**bad)


def test_an_estimator_dropping_every_second_segment_fails_the_sigma_check(straight, monkeypatch):
    """The check above is tight enough to catch a wrong estimator: with every second closed
    segment silently dropped (here: inside the information window, below the segmenter) λ̂
    stays near the truth but σ grows by ≈ √2, and check_against_truth must fail."""
    from radar_bias_ros.core import information

    net, plots, truth, batches = straight
    add_many = information.InformationWindow.add_many  # how the estimator adds what a call closed
    calls = []

    def every_second(self, segments):
        kept = []
        for segment in segments:
            calls.append(None)
            if len(calls) % 2:
                kept.append(segment)
        return add_many(self, kept)

    monkeypatch.setattr(information.InformationWindow, "add_many", every_second)
    solution, _ = estimate(net, batches)
    assert len(calls) >= 16 and solution.segment_count == (len(calls) + 1) // 2
    with pytest.raises(AssertionError):
        check_against_truth(net, plots, truth, solution)
    ratio = np.sqrt(np.diag(solution.covariance)) / true_leg_sigma(net, plots, truth, kinds=DEFAULT_ESTIMATE)
    assert np.all(ratio > SIGMA_RATIO[1]), ratio
