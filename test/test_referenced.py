"""ADS-B as the unbiased reference (issue 11 acceptance, fixed seeds): one radar alone gets λ, b
and τ with an honest σ; four radars get absolute τ; gross and steady ADS-B errors are caught."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from radar_bias_ros.core.model import BiasModel
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.reference import ReferenceBatch
from radar_bias_ros.core.reference_sim import AdsbSettings, AdsbSimulator
from radar_bias_ros.core.referenced import (ReferenceLegSettings, _close, eliminate_referenced,
                                            inconsistent_targets, reference_legs, referenced_segment,
                                            referenced_solution, segment_equations)
from radar_bias_ros.core.information import solve_information
from radar_bias_ros.core.simulator import STRAIGHT, Scenario, Simulator, reference_information
from radar_bias_ros.io.config import load_network
from conftest import ROOT

KINDS = ("azimuth_bias", "range_bias", "time_bias")
ONE = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 4.0, 20),))
DURATION = 1800.0


def scenario(network, lam, b, tau, seed, n_targets, **adsb):
    area = (-150e3, 150e3, -150e3, 150e3) if len(network) == 1 else None
    sc = Scenario(network, lam, n_targets=n_targets, duration=DURATION, area=area, seed=seed, range_bias=b,
                  time_bias=tau)
    sim = Simulator(sc)
    plots, truth = next(sim.chunks(DURATION, until=DURATION))
    refs, rtruth = AdsbSimulator(sim, AdsbSettings(sigma=30.0, rate=1.0, seed=seed, **adsb)).reports(0.0, DURATION)
    return sc, plots, truth, refs, rtruth


def parameters(sol) -> np.ndarray:
    return np.concatenate([sol.azimuth_bias, sol.range_bias, sol.time_bias])


def oracle(network, model, plots, truth, refs, reference_bias):
    """GLS over the TRUE straight legs: the plots of each leg and the reports inside it."""
    info, vec = np.zeros((model.size, model.size)), np.zeros(model.size)
    loose = ReferenceLegSettings(min_duration=0.0, min_reports=3)
    for tid, table in truth.legs.items():
        for leg, (ts, te, kind) in table.items():
            sel = np.flatnonzero((refs.target == tid) & (refs.time >= ts) & (refs.time < te))
            if kind != "straight" or len(sel) < 5:
                continue
            r, legs = refs[sel], []
            _close(legs, list(range(len(r))), r, 1.0 / r.sigma ** 2, loose)
            p = plots[np.flatnonzero((plots.target == tid) & (truth.leg == leg) & (truth.kind == STRAIGHT))]
            i, v, w, count = segment_equations(network, model, legs[0], r, p, reference_bias)
            s = eliminate_referenced(model, i, v, w, count, legs[0].t_first, legs[0].t_last, reference_bias)
            info, vec = info + s.information, vec + s.vector
    return solve_information(info, vec, list(network.radar_ids), kinds=KINDS)


def test_one_radar_with_adsb_gets_every_bias_with_an_honest_sigma():
    lam, b, tau = [np.radians(0.3)], [150.0], [0.5]
    _, plots, truth, refs, _ = scenario(ONE, lam, b, tau, 1, 10)
    model = BiasModel(1, KINDS)
    res = referenced_solution(ONE, model, plots, refs)
    sol = res.solution
    sigma = np.sqrt(np.diag(sol.full_covariance))
    assert sol.parameters == ["R1/azimuth_bias", "R1/range_bias", "R1/time_bias"] and bool(sol.observable[0])
    z = (parameters(sol) - np.concatenate([lam, b, tau])) / sigma
    assert np.all(np.abs(z) < 3), z
    best = oracle(ONE, model, plots, truth, refs, sol.azimuth_bias)
    ratio = sigma / np.sqrt(np.diag(best.full_covariance))
    assert np.all((0.95 <= ratio) & (ratio <= 1.15)), ratio
    assert res.counts["legs"] > 50 and not res.set_aside


NOVOSIBIRSK = None


def four():
    return load_network(ROOT / "config" / "novosibirsk.yaml")


LAM4 = np.array([0.005236, -0.003491, 0.004363, -0.006109])
B4 = np.array([120.0, -80.0, 60.0, -150.0])
TAU4 = np.array([0.4, -0.3, 0.8, 0.2])  # mean 0.275 s: invisible to the radars alone


def test_four_radars_with_adsb_see_absolute_time_biases():
    net = four()
    sc, plots, truth, refs, _ = scenario(net, LAM4, B4, TAU4, 1, 20)
    model = BiasModel(4, KINDS)
    sol = referenced_solution(net, model, plots, refs).solution
    sigma = np.sqrt(np.diag(sol.full_covariance))
    z = (parameters(sol) - np.concatenate([LAM4, B4, TAU4])) / sigma
    assert np.all(np.abs(z) < 3), z
    assert np.all(np.isfinite(sol.time_bias)) and np.all(sigma[8:] < 0.02)  # τ_k itself, ± 10 ms
    assert abs(np.mean(sol.time_bias) - TAU4.mean()) < 3 * np.sqrt(np.mean(sigma[8:] ** 2))
    # without ADS-B (true legs, the radars' plots only) τ is known up to the common shift, and λ worse
    plain = reference_information(net, plots, truth, sc.t0, sc.t0 + DURATION, kinds=KINDS)
    assert np.all(np.sqrt(np.diag(sol.covariance)) <= np.sqrt(np.diag(plain.covariance)))


def test_adsb_gross_errors_and_one_wrong_aircraft_are_caught():
    net = four()
    _, plots, _, refs, rtruth = scenario(net, LAM4, B4, TAU4, 2, 20, gross_probability=0.01, offset_targets=1)
    res = referenced_solution(net, BiasModel(4, KINDS), plots, refs)
    sol = res.solution
    sigma = np.sqrt(np.diag(sol.full_covariance))
    z = (parameters(sol) - np.concatenate([LAM4, B4, TAU4])) / sigma
    assert np.all(np.abs(z) < 3), z
    n_gross = int(rtruth.gross.sum())
    # gross errors are caught; some good reports near leg ends go too (≤ 0.3 % of all)
    assert 0.9 * n_gross <= res.counts["reference_gate"] <= n_gross + 0.003 * len(refs), (res.counts, n_gross)
    wrong = set(refs.target[rtruth.offset].tolist())
    assert set(res.set_aside) == wrong and res.counts["reference_inconsistent"] == int(rtruth.offset.sum())


@pytest.mark.parametrize("degrees, plots", [(0.3, 3), (3.0, 10)])
def test_a_leg_with_few_plots_keeps_an_honest_information(degrees, plots):
    """A leg whose first plots went elsewhere (the live node routes an aircraft's plots to the plot
    segmenter until its reports arrive) has few plots, and the window knows nothing yet. Its
    information must still fit the truth as χ²: d² = (v − Iθ)ᵀI⁺(v − Iθ) over 80 legs sums to
    about their ranks (2–3). The plots are de-rotated about the inverse-variance mean of the
    leg's own λ̂ and the prior (referenced.linearisation_point):
      - 0.3°, 3 plots (own σ ≈ 0.08 rad): about the own λ̂ alone the range rows moved by km, d² up
        to 7·10⁴; none may exceed χ²₃ at 1 − 1e-4;
      - 3°, 10 plots: about 0 alone (the own λ̂ too poor to be trusted by a fixed bound) 3° of
        bias stayed in the rows, Σd²/Σrank 6.8 and 30 % of the legs beyond χ²₃ at 1 − 1e-4."""
    net = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 5.0, 20),))
    model, lam = BiasModel(1, ("azimuth_bias", "range_bias", "range_gain", "time_bias")), np.radians(degrees)
    sc = Scenario(net, [lam], n_targets=15, duration=900.0, area=(-150e3, 150e3, -150e3, 150e3), seed=1,
                  turn_fraction=0.0)
    sim = Simulator(sc)
    all_plots, _ = next(sim.chunks(900.0, until=900.0))
    refs, _ = AdsbSimulator(sim, AdsbSettings(sigma=30.0, rate=1.0, seed=1)).reports(0.0, 900.0)
    theta, d2 = np.array([lam, 0.0, 0.0, 0.0]), []
    for tid in np.unique(refs.target):
        r = refs[np.flatnonzero(refs.target == tid)]
        p = all_plots[np.flatnonzero(all_plots.target == tid)]
        for leg in reference_legs(r, ReferenceLegSettings(), Counter()):
            last = np.flatnonzero((p.time >= leg.t_first) & (p.time <= leg.t_last))[-plots:]
            s = referenced_segment(net, model, leg, r, p[last])
            w, q = np.linalg.eigh(s.information)
            keep = w > 1e-9 * w.max()
            proj = q[:, keep].T @ (s.vector - s.information @ theta)
            d2.append((float(np.sum(proj ** 2 / w[keep])), int(keep.sum())))
    values, ranks = np.array(d2).T
    beyond = int(np.sum(values > 21.1))  # χ²₃ at 1 − 1e-4
    assert len(values) == 80 and set(ranks) <= {2.0, 3.0}
    assert 0.8 < values.sum() / ranks.sum() < 1.2 and beyond <= (0 if degrees < 1 else 1), np.sort(values)[-5:]


def test_reference_legs_cut_at_heading_changes():
    """A straight, a 25° turn at t = 100 s, then straight: two legs, the turn trimmed off."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 240.0)
    v1, v2 = np.array([230.0, 0.0]), 230.0 * np.array([np.cos(np.radians(25)), np.sin(np.radians(25))])
    pos = np.where(t[:, None] < 100, t[:, None] * v1, 100 * v1 + (t[:, None] - 100) * v2)
    pos = pos + rng.normal(size=pos.shape) * 30
    refs = ReferenceBatch(t, np.zeros(len(t), np.int64), np.full(len(t), "A"), pos[:, 0], pos[:, 1],
                          np.full(len(t), 30.0))
    counts = Counter()
    legs = reference_legs(refs, ReferenceLegSettings(), counts)
    assert len(legs) == 2
    assert legs[0].t_first == 0 and 90 <= legs[0].t_last < 100 and 100 <= legs[1].t_first <= 106
    np.testing.assert_allclose(legs[1].state[2:], v2, atol=3.0)


def test_consistency_needs_three_aircraft_and_sets_aside_the_worst():
    good = (np.eye(2) * 1e6, np.eye(2) @ np.array([1.0, 2.0]) * 1e6)
    bad = (np.eye(2) * 1e6, np.array([1.5, 2.0]) * 1e6)
    assert inconsistent_targets({"a": good, "b": bad}) == {}
    out = inconsistent_targets({"a": good, "b": good, "c": bad, "d": good})
    assert list(out) == ["c"]


def test_online_estimator_with_references_gives_the_offline_estimate():
    """Plots per scan sector and reports per second, interleaved as a live feed: the same legs and
    the same estimate as the offline route; plots of aircraft without ADS-B still use the plot
    segmenter."""
    from radar_bias_ros.core.estimator import EstimatorSettings
    from radar_bias_ros.core.referenced_online import ReferencedEstimator
    from radar_bias_ros.core.simulator import scan_batches

    _, plots, _, refs, _ = scenario(ONE, [np.radians(0.3)], [0.0], [0.0], 1, 10)
    offline = referenced_solution(ONE, BiasModel(1), plots, refs).solution
    est = ReferencedEstimator(ONE, EstimatorSettings(estimate=("azimuth_bias",)))
    refs = refs[np.argsort(refs.time, kind="stable")]
    sent = 0
    for _, batch in scan_batches(plots, ONE, 8):
        upto = int(np.searchsorted(refs.time, batch.time.max()))
        if upto > sent:
            est.add_reference_columns(refs.time[sent:upto], np.full(upto - sent, "ADSB"), refs.target[sent:upto],
                                      refs.x[sent:upto], refs.y[sent:upto], refs.sigma[sent:upto])
            sent = upto
        est.add(batch)
    est.add_references(refs[np.arange(sent, len(refs))])
    est.flush()
    sol = est.solve()
    assert sol.segment_count == offline.segment_count > 50
    # linearised about the running λ̂ (online) or a second pass (offline): equal to 1e-4 of σ
    assert abs(sol.azimuth_bias[0] - offline.azimuth_bias[0]) < 1e-4 * np.sqrt(offline.covariance[0, 0])
    np.testing.assert_allclose(sol.covariance, offline.covariance, rtol=1e-6)
    stats = est.statistics()
    assert stats["references"]["received"] == len(refs) and stats["failing_sources"] == []
    r = stats["references"]
    assert r["used"] + r["unused"] + r["reference_gate"] == len(refs)
    bad = est.add_reference_columns([1.0, 2.0], ["ADSB", "OTHER"], ["A", "B"], [0.0, 0.0], [0.0, 0.0], [0.0, 30.0])
    assert bad == [] and est.reference_counts["bad_sigma"] == 1 and est.reference_counts["unknown_source"] == 1


def test_a_source_whose_reports_keep_failing_is_named():
    """Half the aircraft report through a second source with 25 % gross errors: it is named as
    failing, the good source is not, and the estimate stays within 3σ."""
    from radar_bias_ros.core.estimator import EstimatorSettings
    from radar_bias_ros.core.referenced_online import ReferencedEstimator

    lam = [np.radians(0.3)]
    _, plots, _, refs, _ = scenario(ONE, lam, [0.0], [0.0], 1, 10)
    _, _, _, noisy, _ = scenario(ONE, lam, [0.0], [0.0], 1, 10, gross_probability=0.25)
    second = np.unique(refs.target)[5:]
    both = ReferenceBatch.concatenate([refs[np.flatnonzero(~np.isin(refs.target, second))],
                                       noisy[np.flatnonzero(np.isin(noisy.target, second))]])
    source = np.where(np.isin(both.target, second), "MLAT", "ADSB")
    est = ReferencedEstimator(ONE, EstimatorSettings(estimate=("azimuth_bias",)), ["ADSB", "MLAT"])
    est.add_reference_columns(both.time, source, both.target, both.x, both.y, both.sigma)
    est.add(plots)
    est.flush()
    stats = est.statistics()
    assert stats["failing_sources"] == ["MLAT"] and est.health.rejected_share()[0] < 0.01
    sol = est.solve()
    assert abs(sol.azimuth_bias[0] - lam[0]) < 3 * np.sqrt(sol.covariance[0, 0])


def test_half_the_fleet_with_adsb_online_and_gross_plots():
    """Four radars, half the aircraft with ADS-B, 1 % gross plots, the live estimator: plots of
    aircraft without ADS-B go through the plot segmenter, the others join their reference legs
    (gross plots gated there), one window; every bias within 3σ, τ absolute."""
    from radar_bias_ros.core.estimator import EstimatorSettings
    from radar_bias_ros.core.referenced_online import ReferencedEstimator
    from radar_bias_ros.core.simulator import scan_batches

    net = four()
    sc = Scenario(net, LAM4, n_targets=20, duration=DURATION, seed=3, range_bias=B4, time_bias=TAU4,
                  gross_error_probability=0.01)
    sim = Simulator(sc)
    plots, truth = next(sim.chunks(DURATION, until=DURATION))
    refs, _ = AdsbSimulator(sim, AdsbSettings(share=0.5, seed=3)).reports(0.0, DURATION)
    refs = refs[np.argsort(refs.time, kind="stable")]
    est = ReferencedEstimator(net, EstimatorSettings(estimate=KINDS))
    sent = 0
    for _, batch in scan_batches(plots, net, 8):
        upto = int(np.searchsorted(refs.time, batch.time.max()))
        if upto > sent:
            est.add_references(refs[np.arange(sent, upto)])
            sent = upto
        est.add(batch)
    est.add_references(refs[np.arange(sent, len(refs))])
    est.flush()
    sol = est.solve()
    sigma = np.sqrt(np.diag(sol.full_covariance))
    z = (parameters(sol) - np.concatenate([LAM4, B4, TAU4])) / sigma
    assert np.all(np.abs(z) < 3), z
    assert est.closed["referenced"] > 50 and sum(v for k, v in est.closed.items() if k != "referenced") > 50
    equipped = np.isin(plots.target, np.unique(refs.target))
    gated = est.reference_counts["plot_gate"]
    assert 0.8 * truth.gross[equipped].sum() <= gated <= truth.gross[equipped].sum() + 10
    assert np.all(sigma[8:] < 0.02) and not est.set_aside
