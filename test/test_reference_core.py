"""Reference reports in the core: their rows, a lone radar made observable by them (Monte Carlo
against the reported σ, and an independent stacked least squares), the χ² gate, the buffer and
source health, and the synthetic ADS-B."""

from __future__ import annotations

import numpy as np
import pytest

from radar_bias_ros.core.gls import MOTION, estimable_solve, normal_equations
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.reference import SourceHealth, reference_equations, validate_references
from radar_bias_ros.core.reference_sim import AdsbSettings, AdsbSimulator
from radar_bias_ros.core.simulator import STRAIGHT, Scenario, Simulator

ONE = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 4.0, 20),))
LAMBDA = np.array([np.radians(0.3)])


def test_reference_rows_match_stacked_least_squares():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 120, 30))
    sigma = rng.uniform(10, 60, 30)
    x, y = 1e4 + 200 * t + rng.normal(size=30) * sigma, -5e3 + 50 * t + rng.normal(size=30) * sigma
    info, vec, wsq = reference_equations(t, x, y, sigma, 60.0, MOTION + 3)
    assert np.all(info[MOTION:] == 0) and np.all(vec[MOTION:] == 0)
    h = np.zeros((60, 4))
    h[0::2, 0] = h[1::2, 1] = 1.0
    h[0::2, 2] = h[1::2, 3] = t - 60.0
    w = np.repeat(1.0 / sigma, 2)
    z = np.column_stack([x, y]).reshape(-1)
    np.testing.assert_allclose(info[:4, :4], (h * w[:, None]).T @ (h * w[:, None]), rtol=1e-12)
    np.testing.assert_allclose(vec[:4], (h * w[:, None]).T @ (z * w), rtol=1e-12)
    assert wsq == pytest.approx(np.sum((z * w) ** 2), rel=1e-12)


def legs(network, plots, truth, refs):
    """(leg plots, leg references) of every true straight leg."""
    out = []
    for tid, table in truth.legs.items():
        for leg, (ts, te, kind) in table.items():
            sel = (plots.target == tid) & (truth.leg == leg) & (truth.kind == STRAIGHT)
            rsel = (refs.target == tid) & (refs.time >= ts) & (refs.time < te)
            if kind == "straight" and sel.sum() >= 5 and rsel.sum() >= 5:
                out.append((plots[sel], refs[rsel]))
    return out


def lone_radar_solution(seed):
    sc = Scenario(ONE, LAMBDA, n_targets=8, duration=900.0, area=(-150e3, 150e3, -150e3, 150e3), seed=seed)
    sim = Simulator(sc)
    plots, truth = next(sim.chunks(900.0, until=900.0))
    refs, _ = AdsbSimulator(sim, AdsbSettings(sigma=30.0, rate=1.0, seed=seed)).reports(0.0, 900.0)
    info, vec = np.zeros((1, 1)), np.zeros(1)
    for p, r in legs(ONE, plots, truth, refs):
        t0 = float(p.time.mean())
        ne = normal_equations(ONE, p, t0)
        ri, rv, _ = reference_equations(r.time, r.x, r.y, r.sigma, t0, MOTION + 1)
        lam, b = ne.information + ri, ne.vector + rv
        mm = lam[:MOTION, :MOTION]
        lm = lam[MOTION:, :MOTION]
        info += lam[MOTION:, MOTION:] - lm @ np.linalg.solve(mm, lm.T)
        vec += b[MOTION:] - lm @ np.linalg.solve(mm, b[:MOTION])
    est = estimable_solve(info, vec)
    return est.solution[0], np.sqrt(est.covariance[0, 0]), plots, truth, refs


def test_lone_radar_with_adsb_is_observable_and_its_sigma_honest():
    z = []
    for seed in range(30):
        lam, sigma, *_ = lone_radar_solution(seed)
        assert np.isfinite(lam) and np.isfinite(sigma)
        z.append((lam - LAMBDA[0]) / sigma)
    z = np.array(z)
    assert abs(z.mean()) < 3 / np.sqrt(len(z)) and 0.7 < z.std(ddof=1) < 1.3, z


def test_lone_radar_leg_agrees_with_stacked_whitened_least_squares():
    _, _, plots, truth, refs = lone_radar_solution(3)
    p, r = legs(ONE, plots, truth, refs)[0]
    t0 = float(p.time.mean())
    ne = normal_equations(ONE, p, t0)
    ri, rv, _ = reference_equations(r.time, r.x, r.y, r.sigma, t0, MOTION + 1)
    mine = np.linalg.solve(ne.information + ri, ne.vector + rv)
    # independent route: every plot as a Cartesian point with its polar covariance, linear in
    # y = (x0, y0, vx, vy, λ): z = x0 + v0 t + r λ e2 (λ small), whitened by the Cholesky factor
    rows, rhs = [], []
    for t, rng_, az in zip(p.time - t0, p.range, p.azimuth):
        e1 = np.array([np.sin(az), np.cos(az)])
        e2 = np.array([np.cos(az), -np.sin(az)])
        d = np.column_stack([e1 * 70.0, e2 * 0.0014 * rng_])
        c = np.column_stack([np.eye(2), t * np.eye(2), (rng_ * e2)[:, None]])
        wi = np.linalg.inv(d)
        rows.append(wi @ c)
        rhs.append(wi @ (rng_ * e1))
    for t, x, y, s in zip(r.time - t0, r.x, r.y, r.sigma):
        rows.append(np.column_stack([np.eye(2), t * np.eye(2), np.zeros((2, 1))]) / s)
        rhs.append(np.array([x, y]) / s)
    theirs = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    # the GLS linearises at the measured azimuth (de-rotation), the stacked route at λ = 0
    np.testing.assert_allclose(mine[:2], theirs[:2], atol=0.5)
    assert mine[4] == pytest.approx(theirs[4], abs=2e-5)


def test_validate_and_health():
    batch, rejected = validate_references(["ADSB", "MLAT"], [1.0, 2.0, np.nan, 4.0, 5.0, 6.0],
                                          ["ADSB", "MLAT", "ADSB", "ADSB", "X", "ADSB"],
                                          ["A", "B", "A", "A", "A", "C"], [0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 4, 5],
                                          [30, 30, 30, 0, 30, np.inf])
    assert list(batch.source) == [0, 1] and list(batch.target) == ["A", "B"]
    assert rejected == {"non_finite": 1, "bad_sigma": 2, "unknown_source": 1}
    health = SourceHealth(["ADSB", "MLAT"], window=50, min_reports=20, max_rejected=0.2)
    health.record(np.zeros(40, np.int64), np.arange(40) % 10 != 0)   # 10 % rejected: fine
    health.record(np.ones(30, np.int64), np.arange(30) % 2 == 0)     # 50 % rejected: failing
    assert health.failing() == ["MLAT"] and list(health.rejected) == [4, 15]


def test_synthetic_adsb_reports():
    net = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 4.0, 20),))
    sim = Simulator(Scenario(net, [0.0], n_targets=20, duration=300.0, seed=4))
    s = AdsbSettings(share=0.5, rate=2.0, sigma=25.0, gross_probability=0.01, offset_targets=1, seed=9)
    ads = AdsbSimulator(sim, s)
    batch, truth = ads.reports(0.0, 300.0)
    assert 0 < len(ads.equipped) < 20
    assert set(batch.target) <= set(sim.target_ids[ads.equipped])
    per = len(batch) / len(ads.equipped) / 300.0
    assert per == pytest.approx(2.0, abs=0.01) and np.all(np.diff(batch.time) >= 0)
    err = np.hypot(batch.x - truth.position[:, 0], batch.y - truth.position[:, 1])
    clean = ~truth.gross & ~truth.offset
    assert np.sqrt(np.mean(err[clean] ** 2) / 2) == pytest.approx(25.0, rel=0.05)
    assert np.all(err[truth.gross & ~truth.offset] > 1800) and 0.004 < truth.gross.mean() < 0.02
    assert len(set(batch.target[truth.offset])) == 1
    assert np.median(err[truth.offset & ~truth.gross]) == pytest.approx(500.0, rel=0.1)
    # consecutive spans give the reports of one long span, noise included
    a, _ = ads.reports(0.0, 100.0)
    b, _ = ads.reports(100.0, 300.0)
    np.testing.assert_allclose(np.concatenate([a.time, b.time]), batch.time)
    np.testing.assert_array_equal(np.concatenate([a.x, b.x]), batch.x)
