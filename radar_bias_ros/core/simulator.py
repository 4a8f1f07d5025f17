"""Synthetic air traffic seen by a network of rotating radars, with ground truth.

Backs the ``synthetic_radars`` node and ``radar-bias simulate``. Everything is seeded: the same
Scenario gives the same plots, whatever the chunk length used to generate them.

Model (brief, "The method"):
- Aircraft fly straight legs at constant speed joined by coordinated (constant rate) turns;
  heading ψ is clockwise from north, velocity = s (sin ψ, cos ψ).
- Radar k's beam azimuth is φ_k(t) = phase_k + 2π (t − t0)/T_k (clockwise). A target is plotted
  when the beam crosses its true azimuth a_k(t): the crossing time solves
  2π(t − t_m)/T_k − ã_k(t) = 2πn inside each revolution [t_m, t_m+1) (fixed-point iteration).
- The plot is the exact polar measurement: range = (1 + g_k) r + b_k + σr w1, azimuth =
  (a + λ_k + σφ w2) mod 2π, so a positive λ_k turns plots clockwise (interfaces.md); it is
  stamped τ_k after the instant it was measured (the truth keeps the measurement instant).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from .geometry import plane_to_polar, unit_vectors
from .network import Network
from .plots import PlotBatch

STRAIGHT, TURN = 0, 1
KIND_NAMES = ("straight", "turn")
TWO_PI = 2.0 * np.pi

# columns of a leg table row
_TS, _TE, _KIND, _X, _Y, _PSI, _SPEED, _OMEGA, _ID = range(9)


@dataclass
class Scenario:
    """A synthetic scenario.

    network: the radars (Radar.max_range limits detection);
    azimuth_bias: (M,) true λ_k [rad]; range_bias (M,) b_k [m], range_gain (M,) g_k [1],
    time_bias (M,) τ_k [s] (None: zeros); n_targets: aircraft count; duration: [s];
    area: (xmin, xmax, ymin, ymax) [m] where aircraft start and steer to (None: the sites'
    bounding box widened by 50 km); speed: (min, max) [m/s]; leg_duration: (min, max) of a
    straight leg [s]; turn_fraction: fraction of flight time spent in turns (0: legs meet
    at instantaneous heading changes); turn_rate: (min, max) [rad/s];
    detection_probability: P_D per beam crossing; gross_error_probability: chance a plot gets
    a gross error, which adds gross_error_magnitude·σ·w (w ~ N(0,1)) to range and azimuth;
    seed: master seed; t0: start time [s, epoch].
    """

    network: Network
    azimuth_bias: np.ndarray
    n_targets: int = 10
    duration: float = 600.0
    area: tuple[float, float, float, float] | None = None
    speed: tuple[float, float] = (200.0, 260.0)
    leg_duration: tuple[float, float] = (120.0, 300.0)
    turn_fraction: float = 0.0
    turn_rate: tuple[float, float] = (np.radians(1.5), np.radians(3.0))
    detection_probability: float = 1.0
    gross_error_probability: float = 0.0
    gross_error_magnitude: float = 30.0
    seed: int = 0
    t0: float = 1.7e9
    range_bias: np.ndarray | None = None
    range_gain: np.ndarray | None = None
    time_bias: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = len(self.network)
        for name in ("azimuth_bias", "range_bias", "range_gain", "time_bias"):
            value = getattr(self, name)
            value = np.zeros(m) if value is None else np.asarray(value, dtype=float).reshape(-1)
            if value.shape != (m,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be {m} finite values, got {value}")
            setattr(self, name, value)
        if np.any(self.range_gain <= -1.0):
            raise ValueError(f"range_gain must be > -1, got {self.range_gain}")
        if self.area is None:
            lo, hi = self.network.sites.min(axis=0) - 50e3, self.network.sites.max(axis=0) + 50e3
            self.area = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        _check_range("area x", self.area[:2], strict=True)
        _check_range("area y", self.area[2:], strict=True)
        _check_range("speed", self.speed, positive=True)
        _check_range("leg_duration", self.leg_duration, positive=True)
        _check_range("turn_rate", self.turn_rate, positive=True)
        if not 0.0 <= self.turn_fraction < 1.0:
            raise ValueError(f"turn_fraction must be in [0, 1), got {self.turn_fraction}")
        for name in ("detection_probability", "gross_error_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.n_targets < 0 or not self.duration >= 0:
            raise ValueError("n_targets and duration must be non-negative")


def _check_range(name: str, pair, strict: bool = False, positive: bool = False) -> None:
    a, b = pair
    if not (np.isfinite(a) and np.isfinite(b) and (a < b if strict else a <= b)) or (positive and a <= 0):
        raise ValueError(f"{name} must be an ordered finite (min, max), got {pair}")


@dataclass
class GroundTruth:
    """Truth for N plots (same order as the PlotBatch) and the flown legs.

    position: (N, 2) true position at the instant of measurement (the stamp minus the radar's
    time bias) [m]; kind: (N,) STRAIGHT or TURN;
    leg: (N,) leg number within its target; gross: (N,) plot carries a gross error;
    legs: target_id -> {leg number: (t_start, t_end, kind name)} [s, epoch].
    """

    position: np.ndarray
    kind: np.ndarray
    leg: np.ndarray
    gross: np.ndarray
    legs: dict[str, dict[int, tuple[float, float, str]]] = field(default_factory=dict)

    @staticmethod
    def concatenate(parts: "list[GroundTruth]") -> "GroundTruth":
        legs: dict[str, dict[int, tuple[float, float, str]]] = {}
        for p in parts:
            for tid, tl in p.legs.items():
                legs.setdefault(tid, {}).update(tl)
        if not parts:
            return GroundTruth(np.empty((0, 2)), np.empty(0, np.int8), np.empty(0, np.int64), np.empty(0, bool))
        cat = lambda f: np.concatenate([getattr(p, f) for p in parts])  # noqa: E731
        return GroundTruth(cat("position"), cat("kind"), cat("leg"), cat("gross"), legs)


class _Track:
    """One aircraft's legs, generated lazily from its own random stream (chunk-independent)."""

    def __init__(self, sc: Scenario, rng: np.random.Generator) -> None:
        self.sc, self.rng = sc, rng
        xmin, xmax, ymin, ymax = sc.area
        p = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        psi, speed = rng.uniform(0.0, TWO_PI), rng.uniform(*sc.speed)
        self.rows: list[list[float]] = []
        self.count = 0
        first = rng.uniform(*sc.leg_duration) * rng.uniform(0.2, 1.0)  # desynchronise the fleet
        self._straight(0.0, p, psi, speed, first)

    def _straight(self, ts: float, p: np.ndarray, psi: float, speed: float, length: float) -> None:
        v = speed * unit_vectors(psi)[0]  # heading ψ clockwise from north, as an azimuth
        length = max(min(length, _time_to_exit(p, v, self.sc.area)), 10.0)
        self._append(ts, ts + length, STRAIGHT, p, psi, speed, 0.0)

    def _append(self, ts, te, kind, p, psi, speed, omega) -> None:
        self.rows.append([ts, te, kind, p[0], p[1], psi, speed, omega, self.count])
        self.count += 1

    def extend_to(self, tau: float) -> None:
        """Generate legs until the last one ends after tau [s, relative to t0]."""
        sc, rng = self.sc, self.rng
        while self.rows[-1][_TE] <= tau:
            last = self.rows[-1]
            p, psi = _leg_positions(np.array([last]), np.array([last[_TE]]))
            p, psi, speed = p[0], float(psi[0]), last[_SPEED]
            xmin, xmax, ymin, ymax = sc.area
            goal = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)]) - p
            want = np.arctan2(goal[0], goal[1])
            omega, duration = rng.uniform(*sc.turn_rate), sc.turn_fraction / (1 - sc.turn_fraction) * (last[_TE] - last[_TS])
            ts = last[_TE]
            if duration > 0.0:
                ends = psi + np.array([1.0, -1.0]) * omega * duration
                sign = 1.0 if np.cos(ends[0] - want) >= np.cos(ends[1] - want) else -1.0
                self._append(ts, ts + duration, TURN, p, psi, speed, sign * omega)
                p, psi = _leg_positions(np.array([self.rows[-1]]), np.array([ts + duration]))
                p, psi, ts = p[0], float(psi[0]), ts + duration
            else:
                psi = want
            self._straight(ts, p, float(np.mod(psi, TWO_PI)), speed, rng.uniform(*sc.leg_duration))

    def table(self, ta: float, tb: float) -> np.ndarray:
        """(L, 9) legs overlapping [ta, tb]; older legs are dropped (bounded memory)."""
        self.extend_to(tb)
        keep = [r for r in self.rows if r[_TE] >= ta]
        self.rows = keep  # legs before ta are never needed again (time only advances)
        return np.array([r for r in keep if r[_TS] <= tb], dtype=float)


def _time_to_exit(p: np.ndarray, v: np.ndarray, area) -> float:
    """Time [s] until p + v t leaves the area (0 if already outside)."""
    lo, hi = np.array([area[0], area[2]]), np.array([area[1], area[3]])
    if np.any(p < lo) or np.any(p > hi):
        return 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(v > 0, (hi - p) / v, np.where(v < 0, (lo - p) / v, np.inf))
    return float(np.min(t))


def _leg_positions(legs: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (Q, 2) [m] and heading (Q,) [rad] at times tau (Q,) on legs (Q, 9).

    straight: p + s τ (sin ψ, cos ψ); turn (rate ω): ψ(τ) = ψ0 + ωτ,
    p + (s/ω)(cos ψ0 − cos ψ(τ), sin ψ(τ) − sin ψ0), τ = t − t_start.
    """
    dt = tau - legs[:, _TS]
    psi0, s, w = legs[:, _PSI], legs[:, _SPEED], legs[:, _OMEGA]
    psi = psi0 + w * dt
    turn = w != 0.0
    ws = np.where(turn, w, 1.0)
    dx = np.where(turn, s / ws * (np.cos(psi0) - np.cos(psi)), s * dt * np.sin(psi0))
    dy = np.where(turn, s / ws * (np.sin(psi) - np.sin(psi0)), s * dt * np.cos(psi0))
    return np.stack([legs[:, _X] + dx, legs[:, _Y] + dy], axis=1), psi


class _Fleet:
    """All tracks' legs over a time span as a padded (n_targets, L, 9) table for vector look-ups."""

    def __init__(self, tracks: list[_Track], ta: float, tb: float) -> None:
        tables = [t.table(ta, tb) for t in tracks]
        width = max((len(t) for t in tables), default=1)
        self.legs = np.full((len(tracks), width, 9), np.nan)
        self.legs[:, :, _TS] = np.inf
        for i, t in enumerate(tables):
            self.legs[i, : len(t)] = t

    def at(self, target: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (Q, 2), leg row (Q, 9) of targets (Q,) at times tau (Q,)."""
        starts = self.legs[target, :, _TS]
        j = np.maximum(np.sum(starts <= tau[:, None], axis=1) - 1, 0)
        rows = self.legs[target, j]
        return _leg_positions(rows, tau)[0], rows


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angle wrapped into [−π, π)."""
    return np.mod(a + np.pi, TWO_PI) - np.pi


class Simulator:
    """Streams a Scenario in time chunks at bounded memory (chunk results are chunk-length free)."""

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        root = np.random.SeedSequence(scenario.seed)
        s_setup, s_tracks, s_radars = root.spawn(3)
        setup = np.random.default_rng(s_setup)
        m = len(scenario.network)
        self.phase = setup.uniform(0.0, TWO_PI, m)
        self.target_ids = _mode_s_ids(setup, scenario.n_targets)
        self.tracks = [_Track(scenario, np.random.default_rng(s)) for s in s_tracks.spawn(scenario.n_targets)]
        self.noise = [np.random.default_rng(s) for s in s_radars.spawn(m)]
        self.period = scenario.network.rotation_period
        if np.any(~(self.period > 0)):
            raise ValueError("every radar needs a positive rotation_period to be simulated")
        self._next = 0.0

    def chunks(self, chunk_duration: float = 60.0, until: float | None = None) -> Iterator[tuple[PlotBatch, GroundTruth]]:
        """Yield (plots, truth) for consecutive chunks from t0 on, sorted by time.

        until: end [s after t0]; None runs forever (a node's stream). Generation resumes where
        a previous call stopped.
        """
        if not chunk_duration > 0:
            raise ValueError("chunk_duration must be positive")
        while until is None or self._next < until:
            ta = self._next
            tb = ta + chunk_duration if until is None else min(ta + chunk_duration, until)
            self._next = tb
            yield self._chunk(ta, tb)

    def _chunk(self, ta: float, tb: float) -> tuple[PlotBatch, GroundTruth]:
        n = self.sc.n_targets
        pad = float(np.max(self.period)) if len(self.period) else 0.0
        fleet = _Fleet(self.tracks, max(ta - pad, 0.0), tb + pad)
        parts = [self._radar_plots(k, fleet, ta, tb) for k in range(len(self.sc.network))] if n else []
        parts = [p for p in parts if p is not None]
        if not parts:
            return PlotBatch.empty(), GroundTruth.concatenate([])
        cols = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        order = np.lexsort((cols["target"], cols["radar"], cols["stamp"]))
        cols = {key: v[order] for key, v in cols.items()}
        plots = PlotBatch(self.sc.t0 + cols["stamp"], cols["radar"].astype(np.int64),
                          self.target_ids[cols["target"]], cols["range"], cols["azimuth"])
        legs = {self.target_ids[i]: {int(r[_ID]): (self.sc.t0 + r[_TS], self.sc.t0 + r[_TE], KIND_NAMES[int(r[_KIND])])
                                     for r in fleet.legs[i] if np.isfinite(r[_ID]) and r[_TE] >= ta and r[_TS] < tb}
                for i in range(n)}
        truth = GroundTruth(cols["position"], cols["kind"].astype(np.int8), cols["leg"].astype(np.int64),
                            cols["gross"].astype(bool), legs)
        return plots, truth

    def _crossings(self, k: int, fleet: _Fleet, ta: float, tb: float) -> tuple[np.ndarray, np.ndarray]:
        """(target, tau) of every beam crossing of radar k with tau in [ta, tb).

        Revolution m spans [t_m, t_m+1), t_m = (m − phase/2π) T. With a_m = a(t_m) in [0, 2π) and
        d = wrap(a(t_m+1) − a_m), the relative angle g = beam − ã goes from −a_m to −a_m + 2π − d;
        each integer n with 2πn in (−a_m, −a_m + 2π − d] is one crossing (0, 1, rarely 2).
        """
        period, site = self.period[k], self.sc.network.sites[k]
        off = self.phase[k] / TWO_PI
        m = np.arange(np.floor(ta / period + off) - 1, np.floor(tb / period + off) + 1)
        t_m = (m - off) * period
        n_t, n_m = self.sc.n_targets, len(m)
        tgt = np.repeat(np.arange(n_t), n_m + 1)
        tau = np.tile(np.append(t_m, t_m[-1] + period), n_t)
        _, a = plane_to_polar(site, fleet.at(tgt, np.maximum(tau, 0.0))[0])
        a = a.reshape(n_t, n_m + 1)
        a_m, d = a[:, :-1], _wrap(a[:, 1:] - a[:, :-1])
        gain = TWO_PI - d
        n_lo = np.floor(-a_m / TWO_PI) + 1
        count = np.floor((gain - a_m) / TWO_PI) - n_lo + 1
        targets, taus = [], []
        for extra in (0, 1):
            i, j = np.nonzero(count > extra)
            n = n_lo[i, j] + extra
            t = t_m[j] + period * (TWO_PI * n + a_m[i, j]) / gain[i, j]
            for _ in range(2):  # fixed point t = t_m + T (2πn + ã(t)) / 2π
                _, az = plane_to_polar(site, fleet.at(i, np.maximum(t, 0.0))[0])
                t = t_m[j] + period * (TWO_PI * n + a_m[i, j] + _wrap(az - a_m[i, j])) / TWO_PI
            targets.append(i)
            taus.append(t)
        targets, taus = np.concatenate(targets), np.concatenate(taus)
        keep = (taus >= ta) & (taus < tb) & (taus >= 0.0)
        return targets[keep], taus[keep]

    def _radar_plots(self, k: int, fleet: _Fleet, ta: float, tb: float) -> dict | None:
        from scipy.special import ndtr  # here, not with the module: see chi2_threshold

        sc, radar = self.sc, self.sc.network.radars[k]
        target, tau = self._crossings(k, fleet, ta, tb)
        order = np.lexsort((target, tau))  # noise is drawn in time order: chunk-length independent
        target, tau = target[order], tau[order]
        w = self.noise[k].standard_normal((len(tau), 6))
        pos, rows = fleet.at(target, tau)
        r, a = plane_to_polar(sc.network.sites[k], pos)
        gross = ndtr(w[:, 3]) < sc.gross_error_probability
        rng_meas = (1.0 + sc.range_gain[k]) * r + sc.range_bias[k] \
            + radar.sigma_range * (w[:, 0] + gross * sc.gross_error_magnitude * w[:, 4])
        az_meas = a + sc.azimuth_bias[k] + radar.sigma_azimuth * (w[:, 1] + gross * sc.gross_error_magnitude * w[:, 5])
        seen = (ndtr(w[:, 2]) < sc.detection_probability) & (r <= radar.max_range) & (rng_meas > 0.0)
        if not np.any(seen):
            return None
        return {"tau": tau[seen], "stamp": tau[seen] + sc.time_bias[k], "radar": np.full(int(seen.sum()), k), "target": target[seen],
                "range": rng_meas[seen], "azimuth": np.mod(az_meas[seen], TWO_PI), "position": pos[seen],
                "kind": rows[seen, _KIND], "leg": rows[seen, _ID], "gross": gross[seen]}


def _mode_s_ids(rng: np.random.Generator, n: int) -> np.ndarray:
    """n distinct Mode S addresses as 6-digit upper-case hex strings ("3C660C")."""
    ids: list[int] = []
    while len(ids) < n:
        ids = list(dict.fromkeys(ids + [int(v) for v in rng.integers(1, 1 << 24, n - len(ids))]))
    return np.array([f"{v:06X}" for v in ids], dtype="<U6")


def simulate(scenario: Scenario, chunk_duration: float = 60.0) -> tuple[PlotBatch, GroundTruth]:
    """All plots of the scenario over [t0, t0 + duration), sorted by time, and their truth."""
    parts = list(Simulator(scenario).chunks(chunk_duration, until=scenario.duration))
    truth = GroundTruth.concatenate([p[1] for p in parts])
    return PlotBatch.concatenate([p[0] for p in parts]), truth


def scan_batches(plots: PlotBatch, network: Network, sectors_per_scan: int = 8) -> Iterator[tuple[int, PlotBatch]]:
    """Split time-sorted plots into what radars send: one batch per radar per scan sector.

    A radar's batch is a run of its plots in one azimuth sector (2π/sectors_per_scan) within one
    revolution (a new batch starts when the sector changes or a gap of T_k/sectors passes).
    Batches come in the order they would be sent: by their last plot's time, then radar index.
    Yields (radar_index, PlotBatch).
    """
    if sectors_per_scan < 1:
        raise ValueError("sectors_per_scan must be at least 1")
    order = np.argsort(plots.time, kind="stable")
    plots = plots[order]
    ends, radars, starts, stops = [], [], [], []
    for k in range(len(network)):
        idx = np.nonzero(plots.radar == k)[0]
        if len(idx) == 0:
            continue
        sector = np.minimum((plots.azimuth[idx] * sectors_per_scan / TWO_PI).astype(np.int64), sectors_per_scan - 1)
        gap = np.diff(plots.time[idx]) > network.radars[k].rotation_period / sectors_per_scan
        new = np.concatenate([[True], (np.diff(sector) != 0) | gap])
        first = np.nonzero(new)[0]
        last = np.append(first[1:], len(idx)) - 1
        ends.append(plots.time[idx[last]])
        radars.append(np.full(len(first), k))
        starts.append(first)
        stops.append(last + 1)
    if not ends:
        return
    per_radar = [np.nonzero(plots.radar == k)[0] for k in range(len(network))]
    ends, radars, starts, stops = map(np.concatenate, (ends, radars, starts, stops))
    for b in np.lexsort((radars, ends)):
        k = int(radars[b])
        yield k, plots[per_radar[k][starts[b]:stops[b]]]


def reference_information(network: Network, plots: PlotBatch, truth: GroundTruth, t_from: float, t_to: float,
                          reference_bias=None, kinds=("azimuth_bias",), time_bias_prior: float = 1.0):
    """The yardstick: GLS over the TRUE straight legs with plots in [t_from, t_to), one segment each.

    Each leg (target, leg number) gets its own x0, v0 (gls.segment_information, eq. 5); the legs'
    λ information adds (information form). Gross-error plots are left out (a perfect outlier
    filter). kinds: the biases estimated (model.BiasModel), time_bias_prior: the gauge σ [s]
    (information.solve_information). Returns information.BiasSolution, the σ the estimator's
    report is judged against.
    """
    from .gls import segment_information
    from .information import solve_information
    from .model import BiasModel

    model = BiasModel(len(network), kinds)

    sel = (plots.time >= t_from) & (plots.time < t_to) & (truth.kind == STRAIGHT) & ~truth.gross
    p, leg = plots[sel], truth.leg[sel]
    m = len(network)
    info, vec, segments = np.zeros((model.size, model.size)), np.zeros(model.size), 0
    if len(p):
        _, group = np.unique(np.char.add(np.char.add(p.target.astype(str), ":"), leg.astype(str)), return_inverse=True)
        order = np.argsort(group, kind="stable")
        bounds = np.flatnonzero(np.r_[True, np.diff(group[order]) != 0, True])
        for a, b in zip(bounds[:-1], bounds[1:]):
            s = segment_information(network, p[order[a:b]], reference_bias, model)
            if np.any(s.information):
                info, vec, segments = info + s.information, vec + s.vector, segments + 1
    return solve_information(info, vec, network.radar_ids, segments, int(len(p)), model.kinds, time_bias_prior)
