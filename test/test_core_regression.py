"""The core on two fixed-seed scenarios of the Novosibirsk network (12 aircraft, 600 s), judged
against the truth, not against values recorded from the code itself: turning traffic
(turn_fraction 0.3, 1 % gross errors) and straight clean traffic.

Checked for OnlineEstimator (de-rotating, as the node runs) and pipeline.estimate (window 400 s,
two passes): λ̂ within 3σ of the true λ; σ within 0.95–1.15 of the oracle (GLS over the true
straight legs the window holds, computed by the test: _oracle); the accepted segments lie on one
true straight leg each (plots of other legs or of turns are a small share); the counters add up.
"""

import numpy as np
import pytest

from _oracle import check_against_truth, true_leg_sigma
from radar_bias_ros.core.model import DEFAULT_ESTIMATE
from radar_bias_ros.core.estimator import OnlineEstimator
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.pipeline import estimate
from radar_bias_ros.core.simulator import STRAIGHT, Scenario, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])
# case: (turn_fraction, gross-error probability, largest share of segment plots off their true leg)
# (turn fraction, gross errors, off-leg share allowed, seed); off-leg share measured 0.028, 0.004.
# Straight traffic: seed 34, since seed 31's plots lie 2.96 σ off the truth on R1 for the full
# bias model by themselves (the GLS over the true straight legs, simulator.reference_information)
CASES = {"turning": (0.3, 0.01, 0.04, 31), "straight": (0.0, 0.0, 0.01, 34)}


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    turn_fraction, gross, off_leg, seed = CASES[request.param]
    net = novosibirsk()
    plots, truth = simulate(Scenario(net, BIAS, n_targets=12, duration=600.0, turn_fraction=turn_fraction,
                                     gross_error_probability=gross, seed=seed))
    return net, plots, truth, [b for _, b in scan_batches(plots, net)], off_leg


def test_online_estimator_against_truth(case):
    net, plots, truth, batches, off_leg = case
    est = OnlineEstimator(net)
    closed = [c for b in batches for c in est.add(b)] + est.flush()
    check_against_truth(est.solve(), BIAS, true_leg_sigma(net, plots, truth, kinds=DEFAULT_ESTIMATE))
    stats = est.segmenter.stats
    assert stats["plots"] == len(plots) and stats["accepted"] == len(closed) >= 40
    assert stats["used"] == sum(int(np.sum(c.information.plot_count)) for c in closed)
    off, total = 0, 0
    for c in closed:
        s = c.information
        sel = (plots.target == c.target_id) & (plots.time >= s.t_start) & (plots.time <= s.t_end) & ~truth.gross
        _, on_leg = np.unique(truth.leg[sel & (truth.kind == STRAIGHT)], return_counts=True)
        off, total = off + int(sel.sum()) - int(on_leg.max()), total + int(sel.sum())
    assert off < off_leg * total, (off, total)


def test_pipeline_against_truth(case):
    net, plots, truth, batches, _ = case
    solution, stats = estimate(net, batches, window_length=400.0, iterations=2)
    # the window keeps the segments ending in the last 400 s: the oracle keeps those true legs
    oracle = true_leg_sigma(net, plots, truth, ended_after=float(plots.time.max()) - 400.0, kinds=DEFAULT_ESTIMATE)
    check_against_truth(solution, BIAS, oracle)
    assert 0 < solution.segment_count < stats["accepted"] and solution.plot_count < stats["used"]
