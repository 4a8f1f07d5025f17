"""The yardstick of the σ an estimator reports, computed here and not by the code under test.

GLS over the simulator's TRUE straight legs (GroundTruth.kind/leg: what was flown, not what a
segmenter found), one leg = one segment with its own x0, v0, gross-error plots left out, the
legs' λ information added. Written from the paper's equations with plain numpy, so it shares
no code with core.gls, core.information or core.segmenter:

    z_i = x0 + v0 t_i + σr e1 w1 + σφ r e2 w2 + r λ_k e2,   (D Dᵀ)⁻¹ = e1 e1ᵀ/σr² + e2 e2ᵀ/(σφ r)²,

so each plot gives two whitened rows of C = [I | t I | r e2 in column k]: e1ᵀC/σr = [e1, t e1, 0]/σr
and e2ᵀC/(σφ r) = [e2, t e2, r δ_k]/(σφ r). A leg's λ information is the Schur complement of its
motion block in Σ CᵀWC; P_λλ is the inverse of the sum over legs.

With more kinds (issue 9: range bias b, range gain g, time bias τ), each plot of radar k gets
the columns of the measurement model, taken at the TRUE track (no linearisation needed here):
1/σr (b) and r_true/σr (g) in the range row, −(e·v_true)/σ in both rows (τ); v_true is the
leg's velocity from the true positions at the measurement times. The common time bias is a
null direction; P_λλ is the λ block of the pseudo-inverse (λ is estimable: gauge-free).
"""

from __future__ import annotations

import numpy as np

STRAIGHT = 0  # GroundTruth.kind of a straight leg


KINDS = ("azimuth_bias", "range_bias", "range_gain", "time_bias")


def leg_information(network, time, radar, rng, azimuth, kinds=("azimuth_bias",), velocity=None,
                    true_range=None) -> np.ndarray:
    """(P, P) bias information of one straight leg's plots, its motion (x0, v0) eliminated
    (λ only: (M, M) [rad⁻²]); velocity (2,) [m/s] and true_range (N,) [m] for the τ and g columns."""
    m, n = len(network), len(time)
    sr = np.array([r.sigma_range for r in network.radars])[radar]
    sf = np.array([r.sigma_azimuth for r in network.radars])[radar]
    t = time - time.mean()
    e1 = np.stack((np.sin(azimuth), np.cos(azimuth)), axis=1)
    e2 = np.stack((np.cos(azimuth), -np.sin(azimuth)), axis=1)
    w = 1.0 / (sf * rng)
    kinds = [k for k in KINDS if k in kinds]
    rows = np.zeros((2 * n, 4 + m * len(kinds)))
    rows[0::2, 0:2], rows[0::2, 2:4] = e1 / sr[:, None], e1 * (t / sr)[:, None]
    rows[1::2, 0:2], rows[1::2, 2:4] = e2 * w[:, None], e2 * (t * w)[:, None]
    i = np.arange(n)
    for j, kind in enumerate(kinds):
        col = 4 + j * m + radar
        if kind == "azimuth_bias":
            rows[2 * i + 1, col] = rng * w
        elif kind == "range_bias":
            rows[2 * i, col] = 1.0 / sr
        elif kind == "range_gain":
            rows[2 * i, col] = true_range / sr
        else:
            rows[2 * i, col] = -(e1 @ velocity) / sr
            rows[2 * i + 1, col] = -(e2 @ velocity) * w
    info = rows.T @ rows
    mm, ml, ll = info[:4, :4], info[:4, 4:], info[4:, 4:]
    return ll - ml.T @ np.linalg.pinv(mm, rcond=1e-12, hermitian=True) @ ml


def true_leg_covariance(network, plots, truth, t_from=-np.inf, t_to=np.inf, ended_by=np.inf,
                        ended_after=-np.inf, kinds=("azimuth_bias",), time_bias=None) -> np.ndarray:
    """(M, M) P_λλ [rad²] of the GLS over the true straight legs, plots with t_from ≤ t < t_to.

    Only the legs whose true end lies in [ended_after, ended_by] [s]: ended_by leaves out the
    legs still being flown when a live estimate is taken (not closed yet), ended_after the
    legs a sliding window has dropped (it keeps the segments that end inside it). kinds: the
    biases estimated beside λ (module docstring); time_bias (M,) [s]: the simulated τ_k, to
    place the true positions at their measurement times (None: 0). Returns P_λλ (M, M).
    """
    sel = (plots.time >= t_from) & (plots.time < t_to) & (truth.kind == STRAIGHT) & ~truth.gross
    target, leg = plots.target[sel].astype(str), truth.leg[sel]
    m = len(network)
    paper = tuple(kinds) == ("azimuth_bias",)
    p = m * len(set(kinds))
    info = np.zeros((p, p))
    tau = np.zeros(m) if time_bias is None else np.asarray(time_bias, dtype=float)
    sites = np.array([[r.x, r.y] for r in network.radars])
    for key in sorted({(a, int(b)) for a, b in zip(target, leg)}):
        if not ended_after <= truth.legs[key[0]][key[1]][1] <= ended_by:
            continue
        one = np.flatnonzero(sel)[(target == key[0]) & (leg == key[1])]
        velocity = true_range = None
        if not paper:
            measured_at = plots.time[one] - tau[plots.radar[one]]
            pos = truth.position[one]
            if len(one) > 1 and np.ptp(measured_at) > 0:
                velocity = np.polyfit(measured_at - measured_at.mean(), pos, 1)[0]
            else:
                velocity = np.zeros(2)
            true_range = np.hypot(*(pos - sites[plots.radar[one]]).T)
        info += leg_information(network, plots.time[one], plots.radar[one], plots.range[one], plots.azimuth[one],
                                kinds, velocity, true_range)
    if paper:
        return np.linalg.inv(info)
    return np.linalg.pinv(info, rcond=1e-13, hermitian=True)[:m, :m]


def true_leg_sigma(network, plots, truth, t_from=-np.inf, t_to=np.inf, ended_by=np.inf,
                   ended_after=-np.inf, kinds=("azimuth_bias",), time_bias=None) -> np.ndarray:
    """(M,) σ_k [rad] of λ from the GLS over the true straight legs (true_leg_covariance)."""
    return np.sqrt(np.diag(true_leg_covariance(network, plots, truth, t_from, t_to, ended_by, ended_after,
                                               kinds, time_bias)))


SIGMA_RATIO = (0.95, 1.15)  # reported σ / true-leg σ: below, turns taken as straight; above, legs lost


def check_against_truth(solution, bias, oracle_sigma) -> np.ndarray:
    """λ̂ within 3σ of the true λ (M,) [rad] on every radar, all observable, and the reported σ
    within SIGMA_RATIO of oracle_sigma (M,) [rad]; returns the σ ratios."""
    sd = np.sqrt(np.diag(solution.covariance))
    assert np.all(solution.observable), solution.observable
    assert np.all(np.abs(solution.azimuth_bias - bias) < 3 * sd), (solution.azimuth_bias - bias) / sd
    ratio = sd / oracle_sigma
    assert np.all((ratio >= SIGMA_RATIO[0]) & (ratio <= SIGMA_RATIO[1])), ratio
    return ratio
