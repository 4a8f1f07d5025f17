"""Synthetic ADS-B: reference reports of a simulated fleet (core.simulator), with ground truth.

A share of the aircraft (chosen once per scenario from the seed) broadcast their position at
`rate` [Hz], each from its own phase; a report is the true position at its time plus
σ·w (w ~ N(0, I₂)) per coordinate, on GNSS time (no time bias). Faults for robustness tests:
a gross error (probability `gross_probability` per report) adds `gross_magnitude` [m] in a
random direction; `offset_targets` aircraft report positions steadily off by `offset` [m] in
a fixed direction of their own (a wrong antenna offset or a spoofed feed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import unit_vectors
from .reference import ReferenceBatch
from .simulator import Simulator, _Fleet


@dataclass
class AdsbSettings:
    """share of aircraft equipped [0, 1]; rate [Hz]; sigma [m] per coordinate; gross_probability
    per report, gross_magnitude [m]; offset_targets (count of equipped aircraft steadily wrong),
    offset [m]; source_id of the reports; seed (with the scenario's, it fixes everything)."""

    share: float = 1.0
    rate: float = 1.0
    sigma: float = 30.0
    gross_probability: float = 0.0
    gross_magnitude: float = 2000.0
    offset_targets: int = 0
    offset: float = 500.0
    source_id: str = "ADSB"
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0 or not 0.0 <= self.gross_probability <= 1.0:
            raise ValueError("ADS-B share and gross_probability must be in [0, 1]")
        if not (self.rate > 0 and np.isfinite(self.rate)) or not (self.sigma > 0 and np.isfinite(self.sigma)):
            raise ValueError(f"ADS-B rate and sigma must be positive, got {self.rate}, {self.sigma}")
        if self.offset_targets < 0:
            raise ValueError("ADS-B offset_targets must be >= 0")


@dataclass
class AdsbTruth:
    """Per report: true position (N, 2) [m], gross (N,) bool, offset (N,) bool (a wrong aircraft)."""

    position: np.ndarray
    gross: np.ndarray
    offset: np.ndarray


class AdsbSimulator:
    """ADS-B reports of a Simulator's fleet over consecutive time spans (see module docstring)."""

    def __init__(self, sim: Simulator, settings: AdsbSettings | None = None) -> None:
        self.sim, self.settings = sim, settings or AdsbSettings()
        s = self.settings
        rng = np.random.default_rng([s.seed, sim.sc.seed, 21])
        n = sim.sc.n_targets
        self.equipped = np.flatnonzero(rng.uniform(size=n) < s.share)
        self.phase = rng.uniform(0.0, 1.0 / s.rate, n)
        wrong = rng.permutation(self.equipped)[:s.offset_targets]
        heading = rng.uniform(0.0, 2 * np.pi, n)
        self.offset_vector = np.zeros((n, 2))
        self.offset_vector[wrong] = s.offset * unit_vectors(heading[wrong])[0]

    def reports(self, ta: float, tb: float) -> tuple[ReferenceBatch, AdsbTruth]:
        """Reports with time in [t0 + ta, t0 + tb) [s after the scenario's t0], time-sorted."""
        s = self.settings
        period = 1.0 / s.rate
        k0 = np.ceil((ta - self.phase[self.equipped]) / period)
        k1 = np.ceil((tb - self.phase[self.equipped]) / period)
        counts = np.maximum(k1 - k0, 0).astype(np.int64)
        target = np.repeat(self.equipped, counts)
        if not len(target):
            return ReferenceBatch.empty(), AdsbTruth(np.empty((0, 2)), np.empty(0, bool), np.empty(0, bool))
        first = np.repeat(np.cumsum(counts) - counts, counts)
        step = np.arange(len(target)) - first + np.repeat(k0, counts)
        tau = self.phase[target] + step * period
        order = np.lexsort((target, tau))
        target, tau, step = target[order], tau[order], step[order]
        position, _ = _Fleet(self.sim.tracks, max(ta - period, 0.0), tb + period).at(target, tau)
        # noise of each report from its own identity (target, step): any split into spans gives
        # the same reports (counter-based, vectorised)
        key = _mix(np.uint64(s.seed) * np.uint64(1_000_003) + np.uint64(self.sim.sc.seed))
        ident = _mix(key ^ (target.astype(np.uint64) << np.uint64(40)) ^ step.astype(np.int64).astype(np.uint64))
        u = [_uniform(ident, j) for j in range(4)]
        radius = np.sqrt(-2.0 * np.log(u[0]))
        noise = np.column_stack([radius * np.cos(2 * np.pi * u[1]), radius * np.sin(2 * np.pi * u[1])])
        z = position + s.sigma * noise + self.offset_vector[target]
        gross = u[2] < s.gross_probability
        angle = 2 * np.pi * u[3]
        z[gross] += s.gross_magnitude * unit_vectors(angle[gross])[0]
        batch = ReferenceBatch(self.sim.sc.t0 + tau, np.zeros(len(tau), np.int64), self.sim.target_ids[target],
                               z[:, 0].copy(), z[:, 1].copy(), np.full(len(tau), s.sigma))
        wrong = np.any(self.offset_vector[target] != 0, axis=1)
        return batch, AdsbTruth(position, gross, wrong)


def _mix(x) -> np.ndarray:
    """splitmix64 finaliser of uint64 values (a counter-based random stream)."""
    with np.errstate(over="ignore"):
        x = np.asarray(x, np.uint64) + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def _uniform(ident: np.ndarray, j: int) -> np.ndarray:
    """The j-th uniform in (0, 1) of each identity: 53 bits of mix(ident + j)."""
    with np.errstate(over="ignore"):
        bits = _mix(ident + np.uint64(j + 1)) >> np.uint64(11)
    return (bits.astype(np.float64) + 0.5) / float(1 << 53)
