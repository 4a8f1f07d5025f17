"""Simulator: reproducible, geometrically consistent with its truth, sign of λ, scan batches."""

import numpy as np
import pytest

from _oracle import true_leg_covariance
from radar_bias_ros.core.geometry import directions, polar_to_plane
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.simulator import (STRAIGHT, TURN, Scenario, Simulator, reference_information,
                                           scan_batches, simulate)

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS = np.radians([0.3, -0.2, 0.25, -0.35])


def novosibirsk(**kw) -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, p, **kw)
                         for i, (x, y, p) in enumerate(SITES_KM)))


@pytest.fixture(scope="module")
def run():
    sc = Scenario(novosibirsk(), BIAS, n_targets=12, duration=600.0, turn_fraction=0.3, seed=7)
    return sc, *simulate(sc)


def test_reproducible_and_chunk_independent(run):
    sc, plots, _ = run
    again, _ = simulate(sc, chunk_duration=23.0)
    for f in ("time", "radar", "target", "range", "azimuth"):
        assert np.array_equal(getattr(plots, f), getattr(again, f))
    other, _ = simulate(Scenario(sc.network, BIAS, n_targets=12, duration=600.0, turn_fraction=0.3, seed=8))
    assert len(other) != len(plots) or not np.array_equal(other.range, plots.range)


def test_sorted_ids_and_counts(run):
    sc, plots, truth = run
    assert np.all(np.diff(plots.time) >= 0)
    assert plots.time[0] >= sc.t0 and plots.time[-1] < sc.t0 + sc.duration
    ids = np.unique(plots.target)
    assert len(ids) == 12 and all(len(t) == 6 and set(t) <= set("0123456789ABCDEF") for t in ids)
    # one plot per revolution per radar and target (P_D = 1, unlimited range)
    for k, period in enumerate(sc.network.rotation_period):
        n = np.sum(plots.radar == k)
        assert abs(n - 12 * sc.duration / period) <= 2 * 12


def test_plot_errors_match_sigmas(run):
    sc, plots, truth = run
    site = sc.network.sites[plots.radar]
    r, e1, e2 = directions(site, truth.position)
    true_az = np.mod(np.arctan2(e1[:, 0], e1[:, 1]), 2 * np.pi)
    dr = plots.range - r
    da = np.mod(plots.azimuth - true_az - BIAS[plots.radar] + np.pi, 2 * np.pi) - np.pi
    n = len(plots)
    assert abs(dr.mean()) < 4 * 70 / np.sqrt(n) and abs(dr.std() / 70 - 1) < 0.05
    assert abs(da.mean()) < 4 * 0.0014 / np.sqrt(n) and abs(da.std() / 0.0014 - 1) < 0.05


def test_positive_bias_turns_plots_clockwise():
    lam = np.radians([1.0, 1.0, -1.0, 2.0])
    net = Network(tuple(Radar(r.radar_id, r.x, r.y, 1e-6, 1e-9, r.rotation_period) for r in novosibirsk().radars))
    plots, truth = simulate(Scenario(net, lam, n_targets=4, duration=60.0, seed=1))
    site = net.sites[plots.radar]
    r, _, e2 = directions(site, truth.position)
    shift = np.sum((polar_to_plane(site, plots.range, plots.azimuth) - truth.position) * e2, axis=1)
    # moved along e2 (direction of growing azimuth) by ≈ r λ
    assert np.allclose(shift, r * np.sin(lam[plots.radar]), rtol=1e-6, atol=1e-3)


def test_plot_time_is_beam_crossing(run):
    sc, plots, truth = run
    sim = Simulator(sc)
    site = sc.network.sites[plots.radar]
    d = truth.position - site
    true_az = np.arctan2(d[:, 0], d[:, 1])
    beam = sim.phase[plots.radar] + 2 * np.pi * (plots.time - sc.t0) / sc.network.rotation_period[plots.radar]
    assert np.max(np.abs(np.mod(beam - true_az + np.pi, 2 * np.pi) - np.pi)) < 1e-4


def test_legs_and_turn_fraction(run):
    sc, plots, truth = run
    turn_time = total = 0.0
    for tid, legs in truth.legs.items():
        ordered = [legs[i] for i in sorted(legs)]
        assert all(a[1] == pytest.approx(b[0]) for a, b in zip(ordered, ordered[1:]))  # contiguous
        for ts, te, kind in ordered:
            d = min(te, sc.t0 + sc.duration) - max(ts, sc.t0)
            total += max(d, 0.0)
            turn_time += max(d, 0.0) * (kind == "turn")
    assert 0.15 < turn_time / total < 0.45
    assert set(np.unique(truth.kind)) == {STRAIGHT, TURN}
    # each plot lies within its leg's time span
    for i in range(0, len(plots), 97):
        ts, te, kind = truth.legs[str(plots.target[i])][int(truth.leg[i])]
        assert ts <= plots.time[i] <= te and kind == ("turn" if truth.kind[i] == TURN else "straight")


def test_detection_probability_and_max_range():
    net = novosibirsk(max_range=150e3)
    sc = Scenario(net, BIAS, n_targets=10, duration=300.0, detection_probability=0.7, seed=2)
    plots, truth = simulate(sc)
    r, _, _ = directions(net.sites[plots.radar], truth.position)
    assert np.all(r <= 150e3)
    full, ft = simulate(Scenario(net, BIAS, n_targets=10, duration=300.0, seed=2))
    assert 0.6 < len(plots) / len(full) < 0.8


def test_gross_errors_are_marked():
    sc = Scenario(novosibirsk(), BIAS, n_targets=10, duration=300.0, gross_error_probability=0.05, seed=3)
    plots, truth = simulate(sc)
    assert 0.03 < truth.gross.mean() < 0.07
    r, _, _ = directions(sc.network.sites[plots.radar], truth.position)
    dr = np.abs(plots.range - r)
    assert np.median(dr[truth.gross]) > 5 * np.median(dr[~truth.gross])


def test_streaming_forever_at_bounded_memory():
    sim = Simulator(Scenario(novosibirsk(), BIAS, n_targets=5, duration=0.0, turn_fraction=0.3, seed=4))
    stream = sim.chunks(chunk_duration=300.0, until=None)
    last = -np.inf
    for _ in range(12):  # an hour of traffic
        plots, truth = next(stream)
        assert len(plots) and plots.time[0] >= last
        last = plots.time[-1]
    assert max(len(t.rows) for t in sim.tracks) < 10


def test_scan_batches_order_and_content(run):
    sc, plots, _ = run
    batches = list(scan_batches(plots, sc.network, sectors_per_scan=8))
    ends = np.array([b.time.max() for _, b in batches])
    assert np.all(np.diff(ends) >= 0)
    assert sum(len(b) for _, b in batches) == len(plots)
    for k, b in batches:
        assert np.all(b.radar == k)
        sector = np.floor(b.azimuth * 8 / (2 * np.pi))
        assert np.all(sector == sector[0])
        assert b.time.max() - b.time.min() <= sc.network.rotation_period[k] / 8
    # 8 sectors per revolution: about 8 batches per radar and revolution
    per_radar = np.bincount([k for k, _ in batches], minlength=4)
    assert np.all(per_radar <= 8 * (sc.duration / sc.network.rotation_period + 1))


def test_reference_information_uses_straight_legs(run):
    sc, plots, truth = run
    ref = reference_information(sc.network, plots, truth, -np.inf, np.inf)
    assert ref.observable.all() and ref.segment_count >= 12
    assert ref.plot_count == int(np.sum(truth.kind == STRAIGHT))
    err = (ref.azimuth_bias - BIAS) / np.sqrt(np.diag(ref.covariance))
    assert np.all(np.abs(err) < 3.5)
    # an independent route: the tests' own GLS over the true legs (no core code)
    np.testing.assert_allclose(ref.covariance, true_leg_covariance(sc.network, plots, truth), rtol=1e-9)


def test_bad_scenarios_are_refused():
    with pytest.raises(ValueError):
        Scenario(novosibirsk(), BIAS[:2])
    with pytest.raises(ValueError):
        Scenario(novosibirsk(), BIAS, turn_fraction=1.0)
    with pytest.raises(ValueError):
        Scenario(novosibirsk(), [np.nan] * 4)
