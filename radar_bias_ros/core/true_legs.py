"""The simulator's true straight legs as an oracle for the covariance the GLS reports.

Positions, stamps and legs are the simulator's truth; the range and azimuth noise is redrawn
as the simulator draws it (range (1 + g) r + b + σr w, azimuth φ + λ + σφ w), a leading Monte
Carlo axis through the core's GLS (normal_equations_batch, or linearised_normal_equations as the
estimator takes the g and τ columns), every leg one segment. Used by the covariance test and
bench/bench_registration.py (issue 9).
"""

from __future__ import annotations

import numpy as np

from .geometry import plane_to_polar
from .gls import eliminate_batch, linearised_normal_equations, normal_equations_batch
from .model import BiasModel
from .network import Network
from .plots import PlotBatch
from .simulator import STRAIGHT, GroundTruth


def true_legs(plots: PlotBatch, truth: GroundTruth, time_bias) -> list[tuple[np.ndarray, np.ndarray]]:
    """(plot indices, true velocity (2,) [m/s]) of every true straight leg seen by two radars or
    more; time_bias (M,) [s]: the stamps' τ, so the velocity is fitted at the measurement instants."""
    sel = np.flatnonzero((truth.kind == STRAIGHT) & ~truth.gross)
    key = np.char.add(np.char.add(plots.target[sel].astype(str), ":"), truth.leg[sel].astype(str))
    legs = []
    for k in np.unique(key):
        one = sel[key == k]
        if len(np.unique(plots.radar[one])) >= 2:
            t = plots.time[one] - np.asarray(time_bias)[plots.radar[one]]
            legs.append((one, np.polyfit(t - t.mean(), truth.position[one], 1)[0]))
    return legs


def redrawn_information(network: Network, model: BiasModel, plots: PlotBatch, truth: GroundTruth,
                        legs: list, azimuth_bias, range_bias, range_gain, runs: int,
                        rng: np.random.Generator, loo: bool) -> tuple[np.ndarray, np.ndarray]:
    """The window's information (runs, P, P) and vector (runs, P) over `legs` (true_legs) for
    `runs` noise draws; plots de-rotated by the true λ [rad], b [m] and g [1] biasing the ranges.
    loo: the g and τ columns about each run's leave-one-radar-out tracks (else the true track)."""
    m = len(network)
    info_sum, vec_sum = np.zeros((runs, model.size, model.size)), np.zeros((runs, model.size))
    for one, v in legs:
        k, n = plots.radar[one], len(one)
        r, a = plane_to_polar(network.sites[k], truth.position[one])
        w = rng.standard_normal((runs, n, 2))
        range_ = (1.0 + range_gain[k]) * r + range_bias[k] + network.sigma_range[k] * w[..., 0]
        az = np.mod(a + azimuth_bias[k] + network.sigma_azimuth[k] * w[..., 1], 2 * np.pi)
        t, kk, t0 = np.broadcast_to(plots.time[one], (runs, n)), np.broadcast_to(k, (runs, n)), plots.time[one].mean()
        if loo:
            info, vec, wsq = linearised_normal_equations(network, model, t.ravel(), kk.ravel(), range_.ravel(),
                                                         az.ravel(), np.full(runs * n, t0), azimuth_bias,
                                                         np.repeat(np.arange(runs), n))
            info, vec, wsq = (x.reshape((runs, n) + x.shape[1:]).sum(axis=1) for x in (info, vec, wsq))
        else:
            info, vec, wsq = normal_equations_batch(network, t, kk, range_, az, t0, azimuth_bias, model,
                                                    np.broadcast_to(v, (runs, n, 2)), np.broadcast_to(r, (runs, n)))
        segs = eliminate_batch(info, vec, wsq, np.broadcast_to(np.bincount(k, minlength=m), (runs, m)),
                               np.full(runs, t.min()), np.full(runs, t.max()),
                               np.broadcast_to(azimuth_bias, (runs, m)), model)
        info_sum += np.stack([s.information for s in segs])
        vec_sum += np.stack([s.vector for s in segs])
    return info_sum, vec_sum
