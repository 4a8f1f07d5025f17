"""Full radar registration: λ, range bias b, range gain g and time-stamp bias τ estimated together
(issue 9). Data from the simulator with fixed seeds; judged against the truth and against the
oracle of the same model (GLS over the simulator's TRUE straight legs)."""

from __future__ import annotations

import numpy as np
import pytest
from _oracle import true_leg_sigma

from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
from radar_bias_ros.core.gls import segment_information
from radar_bias_ros.core.information import InformationWindow, solve_information
from radar_bias_ros.core.model import KINDS, PAPER, BiasModel, checked_kinds
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.simulator import STRAIGHT, TURN, Scenario, reference_information, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
LAM = np.radians([0.3, -0.2, 0.25, -0.35])
B = np.array([200.0, -150.0, 100.0, -200.0])      # up to ±200 m
G = np.array([2e-4, -1e-4, 1.5e-4, -2e-4])        # up to ±2·10⁻⁴
TAU = np.array([1.0, -0.5, 0.3, -1.0])            # up to ±1 s


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p)
                         for i, (x, y, p) in enumerate(SITES_KM)))


def run(net, plots, kinds=KINDS, **settings):
    est = OnlineEstimator(net, EstimatorSettings(estimate=kinds, **settings))
    for _, b in scan_batches(plots, net):
        est.add(b)
    est.flush()
    return est


@pytest.fixture(scope="module")
def biased():
    net = novosibirsk()
    sc = Scenario(net, LAM, n_targets=40, duration=1500.0, seed=5, range_bias=B, range_gain=G, time_bias=TAU)
    plots, truth = simulate(sc)
    return net, plots, truth, run(net, plots)


def _tau_differences(sol):
    """τ_k − τ_1 (k = 2..M) and their σ from the full covariance."""
    idx = [sol.parameters.index(f"{rid}/time_bias") for rid in sol.radar_ids]
    c = sol.full_covariance[np.ix_(idx, idx)]
    d = sol.time_bias[1:] - sol.time_bias[0]
    sd = np.sqrt(np.diag(c)[1:] + c[0, 0] - 2 * c[0, 1:])
    return d, sd


def test_every_bias_within_3_sigma_of_the_truth(biased):
    net, _, _, est = biased
    sol = est.solve()
    assert sol.parameters == [f"{rid}/{k}" for k in KINDS for rid in net.radar_ids]
    assert sol.observable.all()
    for kind, truth in (("azimuth_bias", LAM), ("range_bias", B), ("range_gain", G)):
        z = (getattr(sol, kind) - truth) / sol.sigma(kind)
        assert np.all(np.abs(z) < 3.0), (kind, z)
    d, sd = _tau_differences(sol)
    z = (d - (TAU[1:] - TAU[0])) / sd
    assert np.all(np.abs(z) < 3.0), z
    # honest and small: b to a few metres, g to a few 10⁻⁵, τ differences to a few ms
    assert np.all(sol.sigma("range_bias") < 10.0) and np.all(sol.sigma("range_gain") < 5e-5) and np.all(sd < 0.02)


def test_sigma_of_lambda_against_the_true_legs_oracle(biased):
    net, plots, truth, est = biased
    sol = est.solve()
    ratio = np.sqrt(np.diag(sol.covariance)) / true_leg_sigma(net, plots, truth, kinds=KINDS, time_bias=TAU)
    assert np.all((ratio >= 0.95) & (ratio <= 1.15)), ratio
    oracle = reference_information(net, plots, truth, -np.inf, np.inf, LAM, KINDS)  # the core's true-leg GLS
    # the oracle itself is right: every parameter of the true legs within 3σ too
    assert np.all(np.abs((oracle.azimuth_bias - LAM) / oracle.sigma("azimuth_bias")) < 3.0)
    assert np.all(np.abs((oracle.range_bias - B) / oracle.sigma("range_bias")) < 3.0)


def test_the_paper_model_is_fooled_by_range_and_time_biases(biased):
    """Why the default estimates more than λ: on the same plots λ alone is off by many σ."""
    net, plots, _, _ = biased
    sol = run(net, plots, PAPER).solve()
    assert np.max(np.abs((sol.azimuth_bias - LAM) / np.sqrt(np.diag(sol.covariance)))) > 5.0
    assert sol.parameters == [f"{rid}/azimuth_bias" for rid in net.radar_ids]
    assert np.all(np.isnan(sol.range_bias)) and np.all(np.isnan(sol.time_bias))
    assert np.array_equal(sol.full_covariance, sol.covariance)


def test_the_common_time_bias_is_a_null_direction_and_the_prior_changes_nothing_estimable(biased):
    net, _, _, est = biased
    window = est.window
    m = len(net)
    u = np.zeros(4 * m)
    u[3 * m:] = 1.0
    info = window.information
    assert np.linalg.norm(info @ u) < 1e-9 * np.linalg.norm(info[3 * m:, 3 * m:]) * np.linalg.norm(u)
    a = solve_information(info, window.vector, net.radar_ids, kinds=KINDS, time_bias_prior=0.1)
    b = solve_information(info, window.vector, net.radar_ids, kinds=KINDS, time_bias_prior=10.0)
    for kind in ("azimuth_bias", "range_bias", "range_gain"):
        np.testing.assert_allclose(getattr(a, kind), getattr(b, kind), rtol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7)
    np.testing.assert_allclose(_tau_differences(a)[0], _tau_differences(b)[0], rtol=0, atol=1e-7)  # σ ≈ 5 ms
    np.testing.assert_allclose(_tau_differences(a)[1], _tau_differences(b)[1], rtol=1e-6)
    np.testing.assert_allclose(a.relative_time_bias()[0], b.relative_time_bias()[0], rtol=0, atol=1e-7)
    # the mean is the prior's: 0 ± σ
    assert abs(np.mean(a.time_bias)) < 1e-9 and abs(np.mean(b.time_bias)) < 1e-6
    assert np.sqrt(a.full_covariance[3 * m:, 3 * m:].mean()) == pytest.approx(0.1, rel=1e-3)


def test_range_bias_and_gain_need_a_spread_of_ranges():
    """One straight leg seen by two radars: b and g of a radar are nearly one direction, and the
    estimate says so with a σ far larger than what many legs give."""
    net = novosibirsk()
    sc = Scenario(net, LAM, n_targets=1, duration=200.0, seed=2, range_bias=B, range_gain=G, time_bias=TAU,
                  leg_duration=(1000.0, 1000.0))
    plots, truth = simulate(sc)
    one = segment_information(net, plots[truth.kind == STRAIGHT], LAM, BiasModel(len(net), KINDS))
    sol = solve_information(one.information, one.vector, net.radar_ids, 1, len(plots), KINDS)
    seen = np.unique(plots.radar)
    sd_g = sol.sigma("range_gain")[seen]
    assert np.all(~np.isfinite(sd_g) | (sd_g > 1e-3)), sd_g  # > 5× the largest gain: not separable


def _turn_share(net, kinds, biased: bool, seed: int = 12):
    """(share of turn plots in the accepted segments' spans, plots used, straight plots flown)."""
    kw = dict(range_bias=B, range_gain=G, time_bias=TAU) if biased else {}
    plots, truth = simulate(Scenario(net, LAM, n_targets=16, duration=900.0, seed=seed, turn_fraction=0.3, **kw))
    est = OnlineEstimator(net, EstimatorSettings(estimate=kinds))
    closed = [c for _, b in scan_batches(plots, net) for c in est.add(b)] + est.flush()
    in_turn = sum(int(np.sum(truth.kind[(plots.target == c.target_id) & (plots.time >= c.information.t_start)
                                        & (plots.time <= c.information.t_end)] == TURN)) for c in closed)
    used = est.segmenter.stats["used"]
    assert est.segmenter.stats["manoeuvre"] > 0
    return in_turn / used, used, int(np.sum(truth.kind == STRAIGHT))


def test_turns_are_found_and_straight_legs_kept_with_biases_present():
    """Measured: the paper's model on bias-free plots keeps 2.9 % turn plots in its segments;
    with b, g, τ present and all four estimated, 2.9 % too, and it uses 92 % as many plots as
    straight plots were flown. The paper's model on the biased plots cuts the straight legs
    (15 %): the tests must model the biases."""
    net = novosibirsk()
    base, _, _ = _turn_share(net, PAPER, False)
    share, used, straight = _turn_share(net, KINDS, True)
    assert share < 1.3 * base, (share, base)
    assert used > 0.85 * straight, (used, straight)
    _, used_paper, _ = _turn_share(net, PAPER, True)
    assert used_paper < 0.5 * straight


def test_state_round_trip_and_a_state_of_other_kinds_is_refused(biased):
    net, _, _, est = biased
    state = est.snapshot()
    again = OnlineEstimator(net, EstimatorSettings(estimate=KINDS))
    again.restore(state)
    a, b = est.solve(), again.solve()
    assert np.array_equal(a.full_covariance, b.full_covariance) and np.array_equal(a.range_gain, b.range_gain)
    other = OnlineEstimator(net, EstimatorSettings(estimate=PAPER))
    with pytest.raises(ValueError, match="estimated for"):
        other.restore(state)
    window = InformationWindow.from_state(state["window"], net.radar_ids, kinds=KINDS)
    assert window.segment_count == est.window.segment_count


def test_kinds_are_checked():
    assert checked_kinds(["time_bias", "azimuth_bias"]) == ("azimuth_bias", "time_bias")
    for bad, text in ((["range_bias"], "azimuth_bias"), (["azimuth_bias", "range_bais"], "unknown"),
                      (["azimuth_bias", "azimuth_bias"], "twice")):
        with pytest.raises(ValueError, match=text):
            checked_kinds(bad)
    with pytest.raises(ValueError, match="time_bias_prior"):
        EstimatorSettings(time_bias_prior=0.0)


def test_reference_rows_pin_the_common_time_bias():
    """Rows of an unbiased reference (no bias columns) added to a segment's plots: the common
    time bias becomes observable (the API ADS-B references build on)."""
    from radar_bias_ros.core.gls import NormalEquations, normal_equations, normal_from_rows, reference_rows

    net = novosibirsk()
    model = BiasModel(len(net), ("azimuth_bias", "time_bias"))
    sc = Scenario(net, LAM, n_targets=1, duration=240.0, seed=2, time_bias=TAU, leg_duration=(1000.0, 1000.0))
    plots, truth = simulate(sc)
    t0 = float(plots.time.mean())
    v = np.diff(truth.position[[0, -1]], axis=0)[0] / (plots.time[-1] - plots.time[0] - 0.0)
    eq = normal_equations(net, plots, t0, LAM, model, velocity=v)
    t_ref = np.linspace(plots.time.min(), plots.time.max(), 50)
    pos = np.array([np.interp(t_ref, plots.time - TAU[plots.radar], truth.position[:, i]) for i in (0, 1)]).T
    h, y = reference_rows(t_ref, pos, 30.0, t0, model.size)
    info, vec, wsq = normal_from_rows(h.reshape(-1, h.shape[-1]), y.reshape(-1))
    both = eq + NormalEquations(info, vec, float(wsq), np.zeros(len(net), np.int64), float(t_ref.min()),
                                float(t_ref.max()), t0, LAM, model.kinds, referenced=True)
    plain = eq.eliminate().information[4:, 4:]
    pinned = both.eliminate().information[4:, 4:]
    u = np.ones(4) / 2.0
    assert u @ plain @ u < 1e-9 * np.trace(plain) and u @ pinned @ u > 1e-3 * np.trace(pinned)
    # and the observability report says which holds the mean τ (what the node's /diagnostics shows)
    for eq_, held in ((eq, "prior"), (both, "observed")):
        s = eq_.eliminate()
        report = solve_information(s.information, s.vector, net.radar_ids, 1, 1, model.kinds).observability(1.0)
        assert report["time_bias.mean"] == held and set(report) == {"azimuth_bias", "time_bias", "time_bias.mean"}
        assert report["azimuth_bias"] == ",".join(np.array(net.radar_ids)[np.unique(plots.radar)])
