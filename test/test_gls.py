"""Segment GLS (eq. 5), its information form, the sign of λ̂ and the large-λ iteration."""

import json

import numpy as np
import pytest

from _scenario import batch, leg_times, network, polar_plots
from radar_bias_ros.core.gls import (NormalEquations, SegmentInformation, normal_equations,
                                     segment_information)
from radar_bias_ros.core.information import solve_information

NET = network([(0, 0), (1, -2), (225, 33)], periods=[4.0, 6.0, 10.0])
X0, V = np.array([6e4, 1e5]), np.array([230.0, -60.0])


def leg(bias, t_start=0.0, duration=120.0, x0=X0, v=V, rng=None, radars=None, net=NET):
    t, k = leg_times(net, t_start, duration, radars)
    r, az = polar_plots(net, t, k, x0, v, bias, t_ref=t_start, rng=rng)
    return batch(t, k, r, az)


def test_sign_positive_bias_recovered_from_exact_polar_plots():
    bias = np.array([0.0, 0.005, 0.0])  # R2 reads azimuths 0.29° too large (turned clockwise)
    sol = normal_equations(NET, leg(bias, rng=np.random.default_rng(11)), 60.0).solve()
    sigma = np.sqrt(np.diag(sol.bias_covariance))
    assert sol.azimuth_bias[1] > 0
    assert np.all(np.abs(sol.azimuth_bias - bias) < 4 * sigma)
    exact = normal_equations(NET, leg(bias), 60.0).solve().azimuth_bias
    assert np.allclose(exact, bias, atol=2e-5)  # noise-free: only the small-angle term remains


def test_flipping_e2_flips_lambda_hat_but_not_its_covariance():
    """C' = C T with T = diag(1,1,1,1,−1..): the design with −e2. P'_λλ = P_λλ, λ̂' = −λ̂."""
    ne = normal_equations(NET, leg(np.array([0.003, -0.002, 0.004]), rng=np.random.default_rng(1)), 60.0)
    t = np.diag(np.r_[np.ones(4), -np.ones(3)])
    flipped = NormalEquations(t @ ne.information @ t, t @ ne.vector, ne.weighted_sq, ne.plot_count,
                              ne.t_min, ne.t_max, ne.t0)
    a, b = ne.solve(), flipped.solve()
    assert np.allclose(a.bias_covariance, b.bias_covariance, rtol=1e-12)
    assert np.allclose(a.azimuth_bias, -b.azimuth_bias, rtol=1e-10)
    assert np.isclose(a.chi2, b.chi2, rtol=1e-9)


def test_batches_add_to_the_whole_segment():
    plots = leg(np.array([0.003, -0.002, 0.004]), rng=np.random.default_rng(2))
    whole = normal_equations(NET, plots, 60.0)
    parts = [normal_equations(NET, plots[i:i + 17], 60.0) for i in range(0, len(plots), 17)]
    acc = sum(parts)
    assert np.allclose(acc.information, whole.information, rtol=1e-12)
    assert np.allclose(acc.vector, whole.vector, rtol=1e-12)
    assert acc.t_min == plots.time.min() and acc.t_max == plots.time.max()
    assert np.array_equal(acc.plot_count, whole.plot_count)
    acc2 = NormalEquations.zeros(3, 60.0) + parts[0]
    assert np.array_equal(acc2.information, parts[0].information)
    with pytest.raises(ValueError):
        _ = parts[0] + normal_equations(NET, plots[:5], 61.0)


def test_dof_and_chi2():
    plots = leg(np.zeros(3), rng=np.random.default_rng(3))
    ne = normal_equations(NET, plots, 60.0)
    assert ne.dof() == 2 * len(plots) - 4 - 3
    sol = ne.solve()
    assert sol.dof == ne.dof() and np.isclose(sol.chi2, ne.chi2())
    assert 0.5 * sol.dof < sol.chi2 < 1.5 * sol.dof


@pytest.mark.parametrize("kinds", [("azimuth_bias",), ("azimuth_bias", "range_bias", "range_gain", "time_bias")])
def test_a_segment_gets_the_same_bits_alone_and_in_any_batch(kinds):
    """eliminate_batch lays every segment's blocks out alike for any batch size (gls._block), so
    the node, `estimate` and its --jobs shares, which batch segments differently, agree exactly;
    its χ², dof are the fit's (fit_residual), as NormalEquations and the segmenter's fit_chi2 say."""
    from radar_bias_ros.core.gls import eliminate_batch, fit_chi2
    from radar_bias_ros.core.model import BiasModel

    model = BiasModel(3, kinds)
    rng = np.random.default_rng(11)
    nes = []
    for i in range(5):
        plots = leg(np.array([1e-3, -2e-3, 5e-4]), t_start=200.0 * i, rng=rng,
                    radars=None if i % 2 else [0, 1])
        nes.append(normal_equations(NET, plots, 200.0 * i + 60.0, model=model,
                                    velocity=V if model.has("time_bias") else None))
    stack = [np.stack([getattr(ne, f) for ne in nes]) for f in ("information", "vector", "plot_count",
                                                               "t_min", "t_max")]
    wsq = np.array([ne.weighted_sq for ne in nes])
    ref = np.zeros((len(nes), model.size))
    together = eliminate_batch(stack[0], stack[1], wsq, stack[2], stack[3], stack[4], ref, model)
    for ne, seg in zip(nes, together):
        alone = ne.eliminate()
        assert np.array_equal(alone.information, seg.information) and np.array_equal(alone.vector, seg.vector)
        assert (alone.chi2, alone.dof) == (seg.chi2, seg.dof)
        assert seg.dof == ne.dof() and np.isclose(seg.chi2, ne.chi2(), rtol=1e-9)
    if model.is_paper:  # the segmenter's batched fits: the same χ², dof counted by rule
        chi2, dof = fit_chi2(stack[0], stack[1], wsq, stack[2])
        assert dof.tolist() == [ne.dof() for ne in nes]
        np.testing.assert_allclose(chi2, [ne.chi2() for ne in nes], rtol=1e-5)  # its ridge: ~1e-6


def joint_gls(nes):
    """All segments at once: state (x0,v0 per segment, shared λ) from the segments' own sums."""
    s, m = len(nes), nes[0].radar_count
    n = 4 * s + m
    big, vec = np.zeros((n, n)), np.zeros(n)
    lam = slice(4 * s, n)
    for i, ne in enumerate(nes):
        mo = slice(4 * i, 4 * i + 4)
        a, b = ne.information, ne.vector
        big[mo, mo] += a[:4, :4]
        big[mo, lam] += a[:4, 4:]
        big[lam, mo] += a[4:, :4]
        big[lam, lam] += a[4:, 4:]
        vec[mo] += b[:4]
        vec[lam] += b[4:]
    p = np.linalg.inv(big)
    return (p @ vec)[lam], p[lam, lam]


def test_sum_of_segment_informations_equals_joint_gls():
    bias = np.array([0.004, -0.003, 0.002])
    g = np.random.default_rng(4)
    legs = [leg(bias, 0.0, 120.0, X0, V, g), leg(bias, 300.0, 90.0, [-5e4, 2e5], [10.0, -240.0], g),
            leg(bias, 500.0, 150.0, [1.5e5, -5e4], [-180.0, 150.0], g)]
    nes = [normal_equations(NET, p, float(np.mean(p.time))) for p in legs]
    infos = [ne.eliminate() for ne in nes]
    sol = solve_information(sum(i.information for i in infos), sum(i.vector for i in infos), NET.radar_ids)
    lam, p = joint_gls(nes)
    assert sol.observable.all()
    assert np.allclose(sol.azimuth_bias, lam, rtol=1e-9, atol=1e-9 * np.abs(lam).max())
    assert np.allclose(sol.covariance, p, rtol=1e-9, atol=1e-9 * np.abs(p).max())
    one = nes[0].solve()  # one segment: the Schur complement is the inverse of the GLS P_λλ
    assert np.allclose(np.linalg.inv(infos[0].information), one.bias_covariance, rtol=1e-9)
    assert np.allclose(np.linalg.solve(infos[0].information, infos[0].vector), one.azimuth_bias, rtol=1e-9)


def iterate(plots, passes):
    """λ̂ after each pass, the plots de-rotated by the previous λ̂ (the first pass about 0)."""
    ref, out = np.zeros(3), []
    for _ in range(passes):
        seg = segment_information(NET, plots, ref)
        ref = np.linalg.solve(seg.information, seg.vector)
        out.append(ref)
    return out


def test_large_bias_one_pass_is_biased_iteration_converges():
    bias = np.array([0.026, -0.026, 0.018])  # 1.5°
    plots = leg(bias)  # noise-free exact polar plots
    sigma = np.sqrt(np.diag(normal_equations(NET, plots, 60.0, bias).solve().bias_covariance))
    passes = iterate(plots, 4)
    assert np.all(np.abs(passes[0] - bias) > 0.3 * sigma)  # one pass: biased by ~0.7–1 σ
    assert np.abs(passes[1] - bias).max() < 1e-3 * sigma.min()
    assert np.abs(passes[-1] - bias).max() < 1e-12


def test_segments_about_different_references_add():
    bias = np.array([0.026, -0.026, 0.018])
    legs = [leg(bias, 0.0), leg(bias, 300.0, 90.0, [-5e4, 2e5], [10.0, -240.0])]
    a = segment_information(NET, legs[0], bias + 2e-4)
    b = segment_information(NET, legs[1], bias - 3e-4)
    lam = np.linalg.solve(a.information + b.information, a.vector + b.vector)
    assert np.abs(lam - bias).max() < 1e-6  # error is second order in λ − λ_ref
    c = segment_information(NET, legs[0], np.zeros(3))
    assert np.abs(np.linalg.solve(c.information + b.information, c.vector + b.vector) - bias).max() > 1e-5


def test_lone_radar_segment_informs_nothing_but_fits_its_track():
    plots = leg(np.array([0.01, 0.0, 0.0]), radars=[0], rng=np.random.default_rng(5))
    ne = normal_equations(NET, plots, 60.0)
    seg = ne.eliminate()
    assert np.all(seg.information == 0) and np.all(seg.vector == 0)
    sol = ne.solve()
    assert not sol.observable.any() and np.all(np.isnan(sol.azimuth_bias))
    assert np.all(np.isfinite(sol.state[:4])) and ne.dof() == 2 * len(plots) - 4
    two = normal_equations(NET, leg(np.zeros(3), radars=[0, 2], rng=np.random.default_rng(6)), 60.0).solve()
    assert list(two.observable) == [True, False, True] and np.isnan(two.bias_covariance[1]).all()


def test_segment_information_json_round_trip_is_exact():
    seg = segment_information(NET, leg(np.array([0.003, 0.001, -0.002]), rng=np.random.default_rng(8)))
    back = SegmentInformation.from_dict(json.loads(json.dumps(seg.to_dict())))
    assert np.array_equal(back.information, seg.information) and np.array_equal(back.vector, seg.vector)
    assert (back.t_start, back.t_end, back.chi2, back.dof) == (seg.t_start, seg.t_end, seg.chi2, seg.dof)
    bad = seg.to_dict()
    bad["information"][0][1] = float("nan")
    for d in (bad, {"vector": [1.0]}, {**seg.to_dict(), "vector": [1.0, 2.0]}, "x"):
        with pytest.raises(ValueError):
            SegmentInformation.from_dict(d)


def test_bad_plots_and_references_are_errors():
    plots = leg(np.zeros(3))
    for field, value in (("range", 0.0), ("azimuth", np.nan), ("radar", 7)):
        broken = plots[np.arange(len(plots))]  # a copy
        getattr(broken, field)[3] = value
        with pytest.raises(ValueError):
            normal_equations(NET, broken, 0.0)
    with pytest.raises(ValueError):
        normal_equations(NET, plots, 0.0, np.zeros(2))
    with pytest.raises(ValueError):
        normal_equations(NET, plots, 0.0).eliminate(np.ones(3))


def test_lu_quadratic_is_the_linear_solve():
    """fit_chi2's bᵀΛ⁻¹b by its own LU (gls._lu_quadratic, the kernel's order) against LAPACK's
    solve, on systems that need pivoting (zero leading diagonal, rows swapped) and not."""
    from radar_bias_ros.core.gls import _lu_quadratic
    rng = np.random.default_rng(8)
    for d in (1, 5, 20):
        g = rng.normal(size=(50, d, d))
        a = g @ np.swapaxes(g, 1, 2) + d * np.eye(d)
        a[:25] = g[:25] + 3 * d * np.eye(d)  # not symmetric
        a[:10, 0, 0] = 0.0 if d > 1 else 1.0  # the first pivot from another row
        b = rng.normal(size=(50, d))
        want = np.einsum("ki,ki->k", b, np.linalg.solve(a, b[..., None])[..., 0])
        np.testing.assert_allclose(_lu_quadratic(a, b), want, rtol=1e-10)
