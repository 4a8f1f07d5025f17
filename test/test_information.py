"""Observability from summed information, the BiasSolution JSON, and the sliding window."""

import json

import numpy as np
import pytest

from _scenario import batch, leg_times, network, polar_plots
from radar_bias_ros.core.gls import SegmentInformation, segment_information
from radar_bias_ros.core.information import InformationWindow, solve_information

NET = network([(0, 0), (1, -2), (225, 33)], periods=[4.0, 6.0, 10.0])
IDS = NET.radar_ids
BIAS = np.array([0.004, -0.003, 0.002])


def seg(t_start, x0, v, radars=None, seed=0, net=NET, duration=120.0, bias=BIAS):
    t, k = leg_times(net, t_start, duration, radars)
    r, az = polar_plots(net, t, k, x0, v, bias[:len(net)], t_ref=t_start, rng=None if seed is None else np.random.default_rng(seed))
    return segment_information(net, batch(t, k, r, az))


def test_empty_information_is_not_observable():
    sol = solve_information(np.zeros((3, 3)), np.zeros(3), IDS)
    assert not sol.observable.any() and np.isinf(sol.accuracy)
    assert np.all(np.isnan(sol.azimuth_bias)) and np.all(np.isnan(sol.covariance))
    d = json.loads(json.dumps(sol.to_json_dict()))
    assert d["accuracy"] is None and d["azimuth_bias"] == [None] * 3 and d["covariance"][0] == [None] * 3


def test_one_radar_network_is_not_observable():
    net = network([(0, 0)])
    s = seg(0.0, [6e4, 1e5], [230.0, -60.0], net=net)
    sol = solve_information(s.information, s.vector, net.radar_ids)
    assert not sol.observable.any() and np.isinf(sol.accuracy)


def test_collinear_geometry_is_not_observable():
    """A target standing still on the line through both sites (frozen geometry, u = 0), exact plots.

    (With noisy plots the GLS sees weak second-order information, σ ≈ 2–3°, and reports it with
    a covariance that Monte Carlo confirms; exact collinearity must come out not observable.)
    """
    net = network([(0, 0), (30, 10)])
    s = seg(0.0, [9e4, 3e4], [0.0, 0.0], net=net, seed=None, bias=np.zeros(2))
    sol = solve_information(s.information, s.vector, net.radar_ids)
    assert not sol.observable.any() and np.all(np.isnan(sol.azimuth_bias)) and np.isinf(sol.accuracy)
    off = seg(0.0, [9e4, 3.5e4], [0.0, 0.0], net=net, seed=None, bias=np.zeros(2))  # 5 km off the line: observable
    assert solve_information(off.information, off.vector, net.radar_ids).observable.all()


def test_leg_along_the_baseline_is_weakly_observable():
    """Moving along the line through both sites: eq. 8's u = 0 at every point, yet the GLS
    separates λ_1, λ_2 through the change of r_k along the leg (perpendicular shifts λ_k(p − p_k)
    cannot both be absorbed by one straight track). Much weaker than a crossing leg."""
    net = network([(0, 0), (30, 10)])
    direction = np.array([3.0, 1.0]) / np.hypot(3.0, 1.0)
    along = seg(0.0, [-9e4, -3e4], 240.0 * direction, net=net)
    across = seg(0.0, [-9e4, 6e4], [240.0, 0.0], net=net)
    a, c = (solve_information(s.information, s.vector, net.radar_ids) for s in (along, across))
    assert a.observable.all() and a.accuracy > 100 * c.accuracy


def test_two_radars_in_general_position_observable_and_partial_observability():
    s = seg(0.0, [6e4, 1e5], [230.0, -60.0], radars=[0, 1])
    sol = solve_information(s.information, s.vector, IDS, 1, 40)
    assert list(sol.observable) == [True, True, False]
    assert np.isfinite(sol.accuracy) and np.isclose(sol.accuracy, np.trace(sol.covariance[:2, :2]))
    assert np.isnan(sol.covariance[2]).all() and np.isnan(sol.covariance[:, 2]).all()
    d = sol.to_json_dict()
    assert d["observable"] == [True, True, False] and d["azimuth_bias"][2] is None
    assert d["covariance"][0][2] is None and d["covariance"][0][0] is not None
    assert d["segment_count"] == 1 and d["plot_count"] == 40
    json.dumps(d, allow_nan=False)


def test_solve_information_rejects_bad_input():
    with pytest.raises(ValueError):
        solve_information(np.zeros((2, 2)), np.zeros(3), IDS)
    with pytest.raises(ValueError):
        solve_information(np.full((3, 3), np.nan), np.zeros(3), IDS)


def segments():
    return [seg(0.0, [6e4, 1e5], [230.0, -60.0], seed=1),
            seg(200.0, [-5e4, 2e5], [10.0, -240.0], seed=2),
            seg(400.0, [1.5e5, -5e4], [-180.0, 150.0], seed=3, radars=[0, 2]),
            seg(600.0, [1e5, 1e5], [200.0, 100.0], seed=4)]


def test_window_totals_equal_sums_and_solution():
    segs = segments()
    w = InformationWindow(IDS, 3600.0)
    for s in segs:
        w.add(s)
    total = sum(s.information for s in segs)
    assert np.allclose(w.information, total, rtol=1e-14)
    sol = w.solve()
    ref = solve_information(total, sum(s.vector for s in segs), IDS)
    assert np.allclose(sol.azimuth_bias, ref.azimuth_bias, rtol=1e-12)
    assert sol.segment_count == 4 and sol.plot_count == sum(int(s.plot_count.sum()) for s in segs)
    assert np.all(np.abs(sol.azimuth_bias - BIAS) < 4 * np.sqrt(np.diag(sol.covariance)))


def test_window_add_then_remove_returns_to_previous_totals():
    segs = segments()
    w = InformationWindow(IDS, 300.0, resum_every=10**6)  # no exact re-sum: incremental only
    for s in segs[1:]:
        w.add(s)
    before_i, before_v = w.information, w.vector
    early = SegmentInformation(segs[0].information * 1e3, segs[0].vector * 1e3, segs[0].plot_count,
                               -500.0, -400.0, segs[0].chi2, segs[0].dof)  # large, then expired
    w.add(early)
    assert w.expire(now=-400.0 + 300.0 + 1.0) == 1
    assert np.allclose(w.information, before_i, rtol=1e-15, atol=1e-15 * np.abs(before_i).max())
    assert np.allclose(w.vector, before_v, rtol=1e-15, atol=1e-15 * np.abs(before_v).max())
    w.resum()
    assert np.allclose(w.information, before_i, rtol=1e-15, atol=1e-15 * np.abs(before_i).max())


def test_add_many_gives_the_bits_of_add_one_by_one():
    """add_many (the estimator's per-call add) = add() of each in order, bit for bit, across
    expiries and the store's compaction (60 segments, a short window); a bad segment in a batch
    leaves the window as it was."""
    base = segments()
    stream = [SegmentInformation(s.information * (1 + 0.1 * i), s.vector * (1 + 0.1 * i), s.plot_count,
                                 s.t_start + 200.0 * i, s.t_end + 200.0 * i, s.chi2, s.dof)
              for i in range(15) for s in base]
    one, many = InformationWindow(IDS, 900.0), InformationWindow(IDS, 900.0)
    for k in range(0, len(stream), 7):
        batch_ = stream[k:k + 7]
        for s in batch_:
            one.add(s)
        many.add_many(batch_)
        now = max(s.t_end for s in batch_)
        assert one.expire(now) == many.expire(now)
        assert np.array_equal(one.information, many.information) and np.array_equal(one.vector, many.vector)
    assert one.segment_count == many.segment_count and one.plot_count == many.plot_count
    bad = SegmentInformation(base[0].information * np.nan, base[0].vector, base[0].plot_count, 0.0, 1e9, 0.0, 1)
    before = (many.information, many.segment_count)
    with pytest.raises(ValueError, match="NaN"):
        many.add_many([stream[-1], bad])
    assert np.array_equal(many.information, before[0]) and many.segment_count == before[1]


def test_window_expiry_and_length():
    segs = segments()  # t_end ≈ 120, 320, 520, 720
    w = InformationWindow(IDS, 1000.0)
    for s in segs:
        w.add(s)
    assert w.expire(900.0) == 0
    w.set_length(300.0)
    assert w.expire(900.0) == 3 and w.segment_count == 1
    assert w.plot_count == int(segs[3].plot_count.sum())
    assert w.expire(5000.0) == 1 and w.segment_count == 0
    assert np.array_equal(w.information, np.zeros((3, 3))) and not w.solve().observable.any()
    with pytest.raises(ValueError):
        w.set_length(-1.0)
    with pytest.raises(ValueError):
        w.add(seg(0.0, [6e4, 1e5], [230.0, -60.0], net=network([(0, 0), (1, -2)])))


def test_radar_losing_its_last_segment_returns_to_exact_zero():
    w = InformationWindow(IDS, 100.0)
    w.add(seg(0.0, [6e4, 1e5], [230.0, -60.0], radars=[0, 2], seed=5))  # t_end ≈ 120
    w.add(seg(200.0, [6e4, 1e5], [230.0, -60.0], radars=[0, 1], seed=6))
    assert w.expire(250.0) == 1
    assert np.all(w.information[2] == 0) and np.all(w.information[:, 2] == 0)
    assert list(w.solve().observable) == [True, True, False]


def test_state_round_trip_reindex_and_corruption():
    w = InformationWindow(IDS, 900.0)
    for s in segments():
        w.add(s)
    state = json.loads(json.dumps(w.to_state()))
    back = InformationWindow.from_state(state, IDS)
    assert back.length == 900.0 and back.segment_count == 4
    assert np.array_equal(back.solve().azimuth_bias, w.solve().azimuth_bias)
    moved = InformationWindow.from_state(state, ["R9", "R3", "R1", "R2"])  # reordered, one radar more
    sol = moved.solve()
    assert list(sol.observable) == [False, True, True, True]
    assert np.allclose(sol.azimuth_bias[[2, 3, 1]], w.solve().azimuth_bias, rtol=1e-12)
    bad_states = [{}, {**state, "version": 99}, {**state, "segments": "x"}, {**state, "length": None}]
    corrupt = json.loads(json.dumps(state))
    corrupt["segments"][1]["vector"] = [1.0]
    bad_states.append(corrupt)
    for bad in bad_states:
        with pytest.raises(ValueError):
            InformationWindow.from_state(bad, IDS)
    with pytest.raises(ValueError, match="no longer configured"):
        InformationWindow.from_state(state, ["R1", "R2"])
