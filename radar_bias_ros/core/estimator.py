"""The online estimator: validation -> straight segments -> GLS information -> sliding window.

One class serves the live node (per received RadarPlotArray) and the offline tools (per
recorded message), so both give the same estimate for the same plots. Everything is driven
by plot time, never the wall clock: a replay at ×100 ends where the live run ended.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .information import BiasSolution, InformationWindow
from .model import DEFAULT_ESTIMATE, DEFAULT_TIME_BIAS_PRIOR, BiasModel, checked_kinds
from .network import Network
from .plots import PlotBatch, TimeJumpGuard
from .segmenter import ClosedSegment, Segmenter, SegmenterConfig
from .validation import checked_number, validate_plots

SEGMENT_KEYS = tuple(f.name for f in fields(SegmenterConfig) if f.name != "reference_bias")
PLOT_REJECTIONS = ("invalid", "duplicate", "out_of_order", "outlier", "aircraft_limit")  # Segmenter counters of plots
STATE_FORMAT = "radar_bias_ros.online_estimator"


@dataclass(frozen=True)
class EstimatorSettings:
    """window_length: sliding window [s of plot time]; segmenter: straight-segment detection;
    derotate: new segments are linearised about the current λ̂ (removes the small-angle bias
    of eq. 1 for λ of a degree or more, at no cost for small λ); max_time_jump, jump_confirm:
    one plot with a bogus future stamp must not expire the window nor make its aircraft's
    next plots look out of order, so plots more than a few scans ahead of the newest are
    rejected ("time_jump") unless a run of them shows the clock moved (a feed back after an
    outage). A stamp less than max_time_jump ahead cannot be told from a real plot.
    estimate: the bias kinds solved for, for every radar (model.KINDS; ("azimuth_bias",) is the
    paper's model); time_bias_prior: σ [s] of the weak zero-mean prior on the radars' mean time
    bias, which radars alone cannot observe (information.py)."""

    window_length: float = 3600.0
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    derotate: bool = True
    max_time_jump: float = 60.0    # plots this far [s] ahead of the newest are rejected ...
    jump_confirm: int = 200        # ... until this many in a row show the feed's clock really moved
    estimate: tuple = DEFAULT_ESTIMATE
    time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR

    def __post_init__(self) -> None:
        object.__setattr__(self, "estimate", checked_kinds(self.estimate))
        prior = float(self.time_bias_prior)
        if not (prior > 0 and math.isfinite(prior)):
            raise ValueError(f"time_bias_prior must be a positive number of seconds, got {self.time_bias_prior}")
        object.__setattr__(self, "time_bias_prior", prior)

    def with_updates(self, window_length: float | None = None, segmenter: dict | None = None,
                     derotate: bool | None = None) -> "EstimatorSettings":
        seg = replace(self.segmenter, **_typed(segmenter or {}))
        return replace(self, window_length=self.window_length if window_length is None else float(window_length),
                       segmenter=seg, derotate=self.derotate if derotate is None else bool(derotate))

    @classmethod
    def from_parameters(cls, params: dict) -> "EstimatorSettings":
        """From ROS-style parameters: window_length, derotate, segment: {epsilon, ...} (or segment.epsilon).

        The one check of these settings, for the node and the command line alike (check_parameters):
        ValueError naming the parameter on a wrong type, a value out of range or a typo."""
        params = check_parameters(params)
        seg = dict(params.get("segment") or {})
        seg.update({k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("segment.")})
        base = cls()
        for name in ("max_time_jump", "jump_confirm", "time_bias_prior"):
            if params.get(name) is not None:
                base = replace(base, **{name: params[name]})
        if params.get("estimate") is not None:
            base = replace(base, estimate=params["estimate"])
        return base.with_updates(params.get("window_length"), seg, params.get("derotate"))


# name: (type, exclusive minimum) of the estimator's own parameters
NUMBERS = {"window_length": (float, 0.0), "max_time_jump": (float, 0.0), "jump_confirm": (int, 0),
           "time_bias_prior": (float, 0.0)}


def check_parameters(params: dict) -> dict:
    """The estimator parameters checked and typed (a copy): numbers finite, of their type (a
    whole number for an int; 5 for 5.0 is fine) and in range, derotate a boolean, segment keys
    known and of their SegmenterConfig type, min_duration <= max_duration."""
    out = dict(params)
    for name, (kind, low) in NUMBERS.items():
        if out.get(name) is not None:
            out[name] = checked_number(name, out[name], kind, minimum=low)
    if out.get("derotate") is not None and not isinstance(out["derotate"], bool):
        raise ValueError(f"parameter derotate must be true or false, got {str(out['derotate'])[:40]!r}")
    seg = out.get("segment")
    if seg is not None and not isinstance(seg, dict):
        raise ValueError(f"parameter segment must be a mapping of {', '.join(SEGMENT_KEYS)}")
    flat = {f"segment.{k}": v for k, v in (seg or {}).items()}
    flat.update({k: v for k, v in out.items() if k.startswith("segment.")})
    unknown = sorted(k.split(".", 1)[1] for k in flat if k.split(".", 1)[1] not in SEGMENT_KEYS)
    if unknown:
        raise ValueError(f"unknown segment parameters {unknown} (known: {', '.join(SEGMENT_KEYS)})")
    kinds = {f.name: f.type for f in fields(SegmenterConfig)}
    typed = {k.split(".", 1)[1]: checked_number(k, v, int if kinds[k.split(".", 1)[1]] in (int, "int") else float)
             for k, v in flat.items()}
    lo = typed.get("min_duration", SegmenterConfig.min_duration)
    hi = typed.get("max_duration", SegmenterConfig.max_duration)
    if lo > hi:
        raise ValueError(f"parameter segment.min_duration ({lo:g} s) must not exceed segment.max_duration ({hi:g} s)")
    out = {k: v for k, v in out.items() if not k.startswith("segment")}
    out["segment"] = typed
    return out

def solution_vector(solution: BiasSolution, model: BiasModel) -> np.ndarray:
    """θ̂ (P,) of a solution in the model's order (λ̂ (M,) for the paper's); NaN where not estimable."""
    if model.is_paper:
        return np.where(solution.observable, solution.azimuth_bias, np.nan)
    parts = {"azimuth_bias": np.where(solution.observable, solution.azimuth_bias, np.nan),
             "range_bias": solution.range_bias, "range_gain": solution.range_gain, "time_bias": solution.time_bias}
    return np.concatenate([np.asarray(parts[k], dtype=float) for k in model.kinds])


def trusted_vector(solution: BiasSolution, model: BiasModel, network: Network) -> np.ndarray:
    """θ̂ (P,) where it may serve as the reference new runs are corrected by, NaN elsewhere.

    For λ only (the paper's model), λ̂ as soon as it is observable. Otherwise every estimate only
    once its σ is below what a plot can show: σ_λ·REFERENCE_RANGE < σr, σ_b < σr,
    σ_g·REFERENCE_RANGE < σr, σ_τ·REFERENCE_SPEED < σr (τ: its σ about the mean). Early on the
    biases are nearly degenerate (few segments, few ranges seen) and their estimates can be off
    by kilometres, λ̂ by 0.1 rad: correcting plots by them would spoil the χ² tests of the
    segmenter and the linearisation."""
    theta = solution_vector(solution, model)
    if model.is_paper:
        return theta
    sd = np.sqrt(np.abs(np.diagonal(solution.full_covariance)))
    if model.has("time_bias"):  # τ: its σ about the mean (the mean's own σ is the prior's)
        sd[model.block("time_bias")] = solution.relative_time_bias()[1]
    scale = {"azimuth_bias": REFERENCE_RANGE, "range_bias": 1.0, "range_gain": REFERENCE_RANGE,
             "time_bias": REFERENCE_SPEED}
    limit = np.concatenate([network.sigma_range / scale[k] for k in model.kinds])
    return np.where(sd < limit, theta, np.nan)


RELINEARISE_TOLERANCE = 10.0  # [m] plot displacement by a reference change worth rebuilding closing segments for
RELINEARISE_ROUNDS = 3
MAX_STALE = 5000  # closed segments whose plots are kept for rebuilding (the newest)


def displacement(delta: np.ndarray, model: BiasModel) -> np.ndarray:
    """Largest plot displacement [m] a change of θ makes, at REFERENCE_RANGE and REFERENCE_SPEED:
    delta (..., P) gives (...)."""
    scale = {"azimuth_bias": REFERENCE_RANGE, "range_bias": 1.0, "range_gain": REFERENCE_RANGE,
             "time_bias": REFERENCE_SPEED}
    delta = np.asarray(delta, float)
    if not model.radar_count:
        return np.zeros(delta.shape[:-1])
    per = np.repeat([scale[k] for k in model.kinds], model.radar_count)  # kind-major, as θ
    return np.max(np.abs(delta) * per, axis=-1)


REFERENCE_RANGE = 400e3  # [m] a far plot: ĝ must be good to σr there before plots are corrected by it
REFERENCE_SPEED = 300.0  # [m/s] a fast aircraft: likewise for τ̂


def _typed(values: dict) -> dict:
    """Coerce parameter values to the SegmenterConfig field types (YAML gives 5 for 5.0)."""
    kinds = {f.name: f.type for f in fields(SegmenterConfig)}
    return {k: (int(v) if kinds[k] in (int, "int") else float(v)) for k, v in values.items()}


class OnlineEstimator:
    """Feed plots with add()/add_columns(); read solve(). Plot-time driven and deterministic."""

    def __init__(self, network: Network, settings: EstimatorSettings | None = None) -> None:
        self.network = network
        self.settings = settings or EstimatorSettings()
        self.model = BiasModel(len(network), self.settings.estimate)
        self.segmenter = Segmenter(network, self.settings.segmenter, self.model)
        self.window = InformationWindow(network.radar_ids, self.settings.window_length, kinds=self.model.kinds,
                                        time_bias_prior=self.settings.time_bias_prior)
        self.reference = np.zeros(len(network) if self.model.is_paper else self.model.size)  # λ_ref, or θ_ref
        self.rejected: Counter = Counter()
        self.accepted = 0
        self.closed: Counter = Counter()  # segments that entered the window, by closing reason
        self.newest_time: float | None = None
        self.last_plot_time = np.full(len(network), -np.inf)  # per radar [s]: tells a radar that fell silent
        self._jump_guard = TimeJumpGuard()
        self._solution: BiasSolution | None = None
        self._stale: list[ClosedSegment] = []  # closed segments whose reference may still be far off
        self._settled = False  # every bias has a trusted estimate

    # -- input ------------------------------------------------------------------------------
    def add_columns(self, time, radar_id, target, range_, azimuth) -> list[ClosedSegment]:
        """Plots as columns (times [s], radar id strings, target strings, range [m], azimuth [rad])."""
        plots, rejected = validate_plots(self.network, time, radar_id, target, range_, azimuth)
        self.rejected.update(rejected)
        return self.add(plots)

    def add(self, plots: PlotBatch) -> list[ClosedSegment]:
        """Plots already mapped to radar indices; returns the segments that entered the window."""
        plots = self._admit(plots)
        ref = self.reference if self.settings.derotate else None
        settled = self._settled if self.settings.derotate else None
        return self._take(self.segmenter.add(plots, reference_bias=ref, settled=settled))

    def _admit(self, plots: PlotBatch) -> PlotBatch:
        """The plots past the time-jump guard, counted as accepted; the newest times updated."""
        lead = -math.inf if self.newest_time is None else self.newest_time
        plots = self._jump_guard(plots, lead, self.settings.max_time_jump, self.settings.jump_confirm, self.rejected)
        self.accepted += len(plots)
        if len(plots):
            newest = float(np.max(plots.time))
            self.newest_time = newest if self.newest_time is None else max(self.newest_time, newest)
            np.maximum.at(self.last_plot_time, plots.radar, plots.time)
        return plots

    def flush(self) -> list[ClosedSegment]:
        """Close every open segment (end of a log)."""
        return self._take(self.segmenter.flush())

    def _take(self, closed: list[ClosedSegment]) -> list[ClosedSegment]:
        self.window.add_many([c.information for c in closed])
        for c in closed:
            self.closed[c.reason] += 1
        expired = self.expire()
        if closed or expired:
            self._solution = None
            if self.settings.derotate:
                theta = trusted_vector(self.solve(), self.model, self.network)
                self._settled = bool(np.all(np.isfinite(theta)))
                self.reference = np.where(np.isfinite(theta), theta, self.reference)
                if not self.model.is_paper:
                    self._stale += [c for c in closed if c.source is not None]
                    self._refresh()
        return closed

    def _refresh(self) -> None:
        """Rebuild the window's recent segments about the current reference while it moves a plot
        by more than RELINEARISE_TOLERANCE from the reference they were built about.

        Early on the reference is far off (0 at the start, and the first segments alone cannot
        determine every bias); a segment linearised about it carries r·δλ²/2 in its range rows
        and δv̄·δτ in its τ column, metres that the well-determined range offsets b + g·r of
        co-located radars resolve to decimetres. Measured over 40 Monte Carlo runs: NEES 24 for
        15 parameters without this, 14.5 with the truth as reference from the start. A segment's
        plots are kept until every bias has a trusted estimate and its reference is within the
        tolerance (at most MAX_STALE segments, the newest)."""
        self._stale = [c for c in self._stale if self.window.holds(c.information)][-MAX_STALE:]
        for _ in range(RELINEARISE_ROUNDS):
            far = self._far(self._stale).tolist()
            if not any(far):
                break
            old = [c for c, f in zip(self._stale, far) if f]
            fresh = self.segmenter.rebuild(old, self.reference)
            for o, n in zip(old, fresh):
                self.window.replace(o.information, n.information)
            self._stale = [c for c, f in zip(self._stale, far) if not f] + fresh
            self._solution = None
            theta = trusted_vector(self.solve(), self.model, self.network)
            self._settled = bool(np.all(np.isfinite(theta)))
            self.reference = np.where(np.isfinite(theta), theta, self.reference)
        if self._settled:
            self._stale = [c for c, f in zip(self._stale, self._far(self._stale).tolist()) if f]

    def _far(self, segments: list[ClosedSegment]) -> np.ndarray:
        """(S,) bool: the current reference moves the segment's plots by more than RELINEARISE_TOLERANCE."""
        if not segments:
            return np.zeros(0, bool)
        built = np.array([c.reference for c in segments])
        return displacement(self.reference - built, self.model) > RELINEARISE_TOLERANCE

    def count_rejected(self, reason: str, n: int = 1) -> None:
        """Count plots or messages rejected before they reached the estimator (e.g. undecodable)."""
        self.rejected[reason] += int(n)

    # -- window -----------------------------------------------------------------------------
    def expire(self) -> int:
        """Drop segments older than the window behind the newest plot; returns how many."""
        if self.newest_time is None:
            return 0
        n = self.window.expire(self.newest_time)
        if n:
            self._solution = None
        return n

    def set_window_length(self, length: float) -> None:
        self.window.set_length(length)
        self.settings = replace(self.settings, window_length=float(length))
        self.expire()

    # -- output -----------------------------------------------------------------------------
    def solve(self) -> BiasSolution:
        if self._solution is None:
            self._solution = self.window.solve()
        return self._solution

    @property
    def segment_count(self) -> int:
        return self.window.segment_count

    def silent_for(self) -> np.ndarray:
        """(M,) plot time [s] since each radar's last accepted plot, behind the newest of any radar
        (inf for a radar never heard): a radar that fell silent while the others go on."""
        if self.newest_time is None:
            return np.full(len(self.network), np.inf)
        return self.newest_time - self.last_plot_time

    def statistics(self) -> dict:
        """Counters for diagnostics: plots accepted/rejected by reason, open and closed segments."""
        seg = self.segmenter.stats
        rejected = self.rejected + Counter({k: seg[k] for k in PLOT_REJECTIONS if seg.get(k)})
        return {"accepted": self.accepted - sum(seg.get(k, 0) for k in PLOT_REJECTIONS),
                "rejected": rejected, "open_segments": self.segmenter.open_count,
                "segments": Counter({"accepted": seg.get("accepted", 0), "too_short": seg.get("too_short", 0),
                                     "manoeuvre": seg.get("manoeuvre", 0),
                                     "evicted": seg.get("evicted", 0)})}

    # -- persistence ------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """JSON-safe state of the closed segments (open segments are not kept: they restart)."""
        return {"format": STATE_FORMAT, "radar_ids": self.network.radar_ids, "window": self.window.to_state(),
                "reference": self.reference.tolist(), "newest_time": self.newest_time,
                "closed": dict(self.closed)}

    def restore(self, state: dict) -> None:
        """Resume from snapshot(); ValueError (state untouched) when it does not fit this network
        or holds content of the wrong shape (whatever the checksum says)."""
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise ValueError("not an estimator state")
        try:
            self._restore(state)
        except ValueError:
            raise
        except (TypeError, KeyError, AttributeError, IndexError, OverflowError, RecursionError) as exc:
            raise ValueError(f"estimator state malformed ({type(exc).__name__}: {str(exc)[:80]})") from None

    def _restore(self, state: dict) -> None:
        window = InformationWindow.from_state(state.get("window"), self.network.radar_ids,
                                              self.settings.window_length, self.model.kinds,
                                              self.settings.time_bias_prior)
        old_ids = state.get("radar_ids") or []
        kinds = len(self.model.kinds) if not self.model.is_paper else 1
        ref = np.zeros((kinds, len(self.network)))
        old_ref = np.asarray(state.get("reference", []), dtype=float)
        if old_ref.shape != (kinds * len(old_ids),) or not np.all(np.isfinite(old_ref)):
            raise ValueError("state reference bias malformed")
        for k, rid in enumerate(old_ids):
            if not isinstance(rid, str) or rid not in self.network.radar_ids:
                raise ValueError(f"state radar id {str(rid)[:40]!r} not in this network")
            ref[:, self.network.index(rid)] = old_ref.reshape(kinds, -1)[:, k]
        ref = ref.reshape(-1)
        newest = state.get("newest_time")
        if newest is not None and (isinstance(newest, bool) or not isinstance(newest, (int, float))
                                   or not math.isfinite(float(newest))):
            raise ValueError("state newest_time malformed")
        closed = state.get("closed") or {}
        if not isinstance(closed, dict) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                                                   for v in closed.values()):
            raise ValueError("state closed counters malformed")
        self.window, self.reference = window, ref
        self.newest_time = None if newest is None else float(newest)
        self.closed = Counter({str(k): int(v) for k, v in closed.items()})
        self._solution = None
