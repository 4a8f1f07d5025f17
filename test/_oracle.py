"""The yardstick of the σ an estimator reports, computed here and not by the code under test.

GLS over the simulator's TRUE straight legs (GroundTruth.kind/leg: what was flown, not what a
segmenter found), one leg = one segment with its own x0, v0, gross-error plots left out, the
legs' λ information added. Written from the paper's equations with plain numpy, so it shares
no code with core.gls, core.information or core.segmenter:

    z_i = x0 + v0 t_i + σr e1 w1 + σφ r e2 w2 + r λ_k e2,   (D Dᵀ)⁻¹ = e1 e1ᵀ/σr² + e2 e2ᵀ/(σφ r)²,

so each plot gives two whitened rows of C = [I | t I | r e2 in column k]: e1ᵀC/σr = [e1, t e1, 0]/σr
and e2ᵀC/(σφ r) = [e2, t e2, r δ_k]/(σφ r). A leg's λ information is the Schur complement of its
motion block in Σ CᵀWC; P_λλ is the inverse of the sum over legs.
"""

from __future__ import annotations

import numpy as np

STRAIGHT = 0  # GroundTruth.kind of a straight leg


def leg_information(network, time, radar, rng, azimuth) -> np.ndarray:
    """(M, M) λ information [rad⁻²] of one straight leg's plots, its motion (x0, v0) eliminated."""
    m = len(network)
    sr = np.array([r.sigma_range for r in network.radars])[radar]
    sf = np.array([r.sigma_azimuth for r in network.radars])[radar]
    t = time - time.mean()
    e1 = np.stack((np.sin(azimuth), np.cos(azimuth)), axis=1)
    e2 = np.stack((np.cos(azimuth), -np.sin(azimuth)), axis=1)
    rows = np.zeros((2 * len(t), 4 + m))
    rows[0::2, 0:2], rows[0::2, 2:4] = e1 / sr[:, None], e1 * (t / sr)[:, None]
    w = 1.0 / (sf * rng)
    rows[1::2, 0:2], rows[1::2, 2:4] = e2 * w[:, None], e2 * (t * w)[:, None]
    rows[1::2, 4:][np.arange(len(t)), radar] = rng * w
    info = rows.T @ rows
    mm, ml, ll = info[:4, :4], info[:4, 4:], info[4:, 4:]
    return ll - ml.T @ np.linalg.pinv(mm, rcond=1e-12, hermitian=True) @ ml


def true_leg_covariance(network, plots, truth, t_from=-np.inf, t_to=np.inf, ended_by=np.inf,
                        ended_after=-np.inf) -> np.ndarray:
    """(M, M) P_λλ [rad²] of the GLS over the true straight legs, plots with t_from ≤ t < t_to.

    Only the legs whose true end lies in [ended_after, ended_by] [s]: ended_by leaves out the
    legs still being flown when a live estimate is taken (not closed yet), ended_after the
    legs a sliding window has dropped (it keeps the segments that end inside it).
    """
    sel = (plots.time >= t_from) & (plots.time < t_to) & (truth.kind == STRAIGHT) & ~truth.gross
    target, leg = plots.target[sel].astype(str), truth.leg[sel]
    m = len(network)
    info = np.zeros((m, m))
    for key in {(a, int(b)) for a, b in zip(target, leg)}:
        if not ended_after <= truth.legs[key[0]][key[1]][1] <= ended_by:
            continue
        one = np.flatnonzero(sel)[(target == key[0]) & (leg == key[1])]
        info += leg_information(network, plots.time[one], plots.radar[one], plots.range[one], plots.azimuth[one])
    return np.linalg.inv(info)


def true_leg_sigma(network, plots, truth, t_from=-np.inf, t_to=np.inf, ended_by=np.inf,
                   ended_after=-np.inf) -> np.ndarray:
    """(M,) σ_k [rad] of the GLS over the true straight legs (true_leg_covariance)."""
    return np.sqrt(np.diag(true_leg_covariance(network, plots, truth, t_from, t_to, ended_by, ended_after)))
