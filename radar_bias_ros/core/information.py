"""The bias estimate from summed segment information, and the sliding window that holds it.

Segments share λ but not their motion, so after eliminating each segment's motion
(gls.NormalEquations.eliminate) the joint GLS of all segments is exactly

    I = Σ_s I_s,   v = Σ_s v_s,   λ̂ = I⁺ v,   P_λλ = I⁺   (on the estimable radars).

λ_k is observable iff e_k ∈ range(I) (gls.estimable_solve: null space of the diagonally
scaled I with a relative tolerance). Units: I [rad⁻²], v [rad⁻¹], λ [rad], P [rad²].

With more kinds estimated (model.BiasModel) the same holds for θ = (λ, b, g, τ) (units of
each parameter). From radars alone a time bias common to all radars is not observable (it is
a shift of every track along its velocity): the information has the null direction
u = (1, …, 1) over the τ of the radars with time information. It is fixed by a weak
zero-mean prior on their mean, information uuᵀ/(|u|²·σ²) with σ = time_bias_prior [s]:
it acts on u alone, so every estimable quantity (λ, b, g, τ_k − τ_l) is exactly what it
would be under any other σ or gauge, and τ_k is reported as τ_k − mean(τ) (± σ along u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .gls import SegmentInformation, estimable_solve
from .model import DEFAULT_TIME_BIAS_PRIOR, KINDS, PAPER, BiasModel
from .segment_store import SegmentStore

STATE_FORMAT = "radar_bias_ros.InformationWindow"
STATE_VERSION = 1


def fill_paper_model(est) -> None:
    """Complete an estimate (BiasSolution, BiasEstimateMsg) whose extended fields are None as the
    paper's model (interfaces.md): parameters = λ of every radar, full_covariance = covariance,
    range_bias/range_gain/time_bias NaN; a full_covariance still missing is NaN."""
    m = len(est.radar_ids)
    if est.parameters is None:
        est.parameters = [f"{rid}/azimuth_bias" for rid in est.radar_ids]
        if est.full_covariance is None:
            est.full_covariance = np.asarray(est.covariance, float)
    for name in ("range_bias", "range_gain", "time_bias"):
        if getattr(est, name) is None:
            setattr(est, name, np.full(m, np.nan))
    if est.full_covariance is None:
        est.full_covariance = np.full((len(est.parameters),) * 2, np.nan)


@dataclass(kw_only=True)
class BeyondPaperFields:
    """The fields of an estimate beyond the paper's model (interfaces.md), keyword-only, shared by
    BiasSolution and io.messages.BiasEstimateMsg: parameters, range_bias, range_gain, time_bias,
    full_covariance; None until __post_init__ fills them (fill_paper_model)."""

    parameters: list | None = None
    range_bias: np.ndarray | None = None
    range_gain: np.ndarray | None = None
    time_bias: np.ndarray | None = None
    full_covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        fill_paper_model(self)


@dataclass
class BiasSolution(BeyondPaperFields):
    """The bias estimate.

    radar_ids (M); azimuth_bias (M,) λ̂ [rad], NaN where not observable; covariance (M, M) P_λλ
    [rad²], NaN rows/columns where not observable; observable (M,) bool; accuracy J = trace of
    P_λλ over the observable radars [rad²] (inf if none is); segment_count; plot_count.
    parameters: every estimated quantity `<radar_id>/<kind>` (the order of full_covariance);
    range_bias [m], range_gain [1], time_bias [s] (M,) NaN where not estimated or not
    observable. Left out, they describe the paper's model: λ only, full_covariance = covariance.
    """

    radar_ids: list
    azimuth_bias: np.ndarray
    covariance: np.ndarray
    observable: np.ndarray
    accuracy: float
    segment_count: int
    plot_count: int

    def sigma(self, kind: str) -> np.ndarray:
        """(M,) standard deviations of kind's estimates (units of kind), NaN where not estimated."""
        m = len(self.radar_ids)
        names = [f"{rid}/{kind}" for rid in self.radar_ids]
        out = np.full(m, np.nan)
        diag = np.diag(np.asarray(self.full_covariance, float))
        index = {p: i for i, p in enumerate(self.parameters)}
        for k, name in enumerate(names):
            if name in index:
                out[k] = np.sqrt(diag[index[name]]) if diag[index[name]] >= 0 else np.nan
        return out

    def relative_time_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """(τ̂_k − mean τ̂, its σ) (M,) [s] over the radars with a finite τ̂: what radars alone
        observe, free of the prior on the mean (information.py). NaN where τ is not estimated."""
        m = len(self.radar_ids)
        tau = np.asarray(self.time_bias, float)
        ok = np.isfinite(tau)
        if not ok.any():
            return np.full(m, np.nan), np.full(m, np.nan)
        index = {p: i for i, p in enumerate(self.parameters)}
        idx = np.array([index[f"{rid}/time_bias"] for rid, o in zip(self.radar_ids, ok) if o])
        cov = np.asarray(self.full_covariance, float)[np.ix_(idx, idx)]
        n = len(idx)
        c = np.eye(n) - 1.0 / n  # rows: e_k − 1/n
        rel, sd = np.full(m, np.nan), np.full(m, np.nan)
        rel[ok] = c @ tau[ok]
        sd[ok] = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", c, cov, c), 0.0))
        return rel, sd

    def observability(self, time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> dict[str, str]:
        """What the data determine, per estimated kind (for /diagnostics): `<kind>` = the radars
        whose parameter is estimable, comma-separated, or "none"; with time_bias also
        `time_bias.mean`: "prior" when the radars' mean τ is held by the prior of σ =
        time_bias_prior (radars alone observe only τ_k − τ_l), "observed" when data (an unbiased
        reference) pin it to under half that σ."""
        index = {p: i for i, p in enumerate(self.parameters)}
        diag = np.diag(np.asarray(self.full_covariance, float))
        out = {}
        for kind in KINDS:
            names = [(rid, f"{rid}/{kind}") for rid in self.radar_ids]
            if not any(n in index for _, n in names):
                continue
            ok = [rid for rid, n in names if n in index and np.isfinite(diag[index[n]])]
            out[kind] = ",".join(ok) or "none"
        if "time_bias" in out and out["time_bias"] != "none":
            idx = [index[f"{rid}/time_bias"] for rid in out["time_bias"].split(",")]
            cov = np.asarray(self.full_covariance, float)[np.ix_(idx, idx)]
            sd_mean = math.sqrt(max(float(cov.mean()), 0.0))  # σ of the mean τ̂ over those radars
            out["time_bias.mean"] = "observed" if sd_mean < 0.5 * time_bias_prior else "prior"
        return out

    def to_json_dict(self) -> dict:
        """The `estimate --json` object of interfaces.md, null where not observable."""
        def num(v):
            return float(v) if np.isfinite(v) else None
        return {"radar_ids": list(self.radar_ids),
                "azimuth_bias": [num(v) for v in self.azimuth_bias],
                "covariance": [[num(v) for v in row] for row in self.covariance],
                "observable": [bool(o) for o in self.observable],
                "segment_count": int(self.segment_count), "plot_count": int(self.plot_count),
                "accuracy": num(self.accuracy),
                "parameters": list(self.parameters),
                "range_bias": [num(v) for v in self.range_bias],
                "range_gain": [num(v) for v in self.range_gain],
                "time_bias": [num(v) for v in self.time_bias],
                "full_covariance": [[num(v) for v in row] for row in self.full_covariance]}


def time_prior(information: np.ndarray, model: BiasModel, sigma: float) -> np.ndarray:
    """(P, P) information of the weak prior mean(τ over radars with τ information) ~ N(0, σ²)."""
    prior = np.zeros_like(information)
    if not model.has("time_bias"):
        return prior
    tb = model.block("time_bias")
    u = np.zeros(model.size)
    u[tb] = np.diag(information)[tb] > 0
    n = u.sum()
    if n:
        prior += np.outer(u, u) / (n * n * sigma * sigma)
    return prior


def solve_information(information, vector, radar_ids, segment_count: int = 0,
                      plot_count: int = 0, kinds=PAPER,
                      time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> BiasSolution:
    """θ̂ = I⁺ v and P = I⁺ on the estimable parameters (e_k ∈ range(I)); NaN elsewhere.

    information (P, P) symmetric PSD, vector (P,) in the units of θ (model.BiasModel of kinds;
    λ only: [rad⁻²], [rad⁻¹]); ValueError on bad shapes or NaN. The common time bias gets the
    weak prior of time_prior (module docstring).
    """
    ids = list(radar_ids)
    m = len(ids)
    model = BiasModel(m, kinds)
    p = model.size
    info = np.asarray(information, dtype=float)
    vec = np.asarray(vector, dtype=float)
    if info.shape != (p, p) or vec.shape != (p,):
        raise ValueError(f"information must be {p}×{p} and vector {p} long for radars {ids} and {list(model.kinds)}")
    if not (np.all(np.isfinite(info)) and np.all(np.isfinite(vec))):
        raise ValueError("information or vector holds NaN/inf")
    if model.is_paper:
        est = estimable_solve(info, vec)
        obs = est.estimable
        return BiasSolution(ids, est.solution, est.covariance, obs, estimate_accuracy(est.covariance, obs),
                            int(segment_count), int(plot_count))
    if not (time_bias_prior > 0 and math.isfinite(time_bias_prior)):
        raise ValueError(f"time_bias_prior must be a positive number of seconds, got {time_bias_prior}")
    est = estimable_solve(info + time_prior(info, model, time_bias_prior), vec)
    lam = model.block("azimuth_bias")
    obs = est.estimable[lam]
    cov = est.covariance[lam, lam]
    per_kind = {kind: (est.solution[model.block(kind)] if model.has(kind) else np.full(m, np.nan))
                for kind in ("range_bias", "range_gain", "time_bias")}
    return BiasSolution(ids, est.solution[lam], cov, obs, estimate_accuracy(cov, obs), int(segment_count),
                        int(plot_count), parameters=model.parameters(ids), full_covariance=est.covariance, **per_kind)


def estimate_accuracy(covariance: np.ndarray, observable: np.ndarray) -> float:
    """J = tr P_λλ over the observable radars [rad²] (P_λλ (M, M)); inf when none is observable."""
    obs = np.asarray(observable, bool)
    return float(np.trace(covariance[np.ix_(obs, obs)])) if obs.any() else math.inf


def _two_sum(total: np.ndarray, comp: np.ndarray, x: np.ndarray) -> None:
    """total + comp += x in place, double-double style: Knuth's TwoSum keeps the exact rounding
    error of total + x in comp, so adding then subtracting a segment restores the totals."""
    s = total + x
    bb = s - total
    comp += (total - (s - bb)) + (x - bb)
    total[...] = s


class InformationWindow:
    """Segments whose t_end lies within `length` seconds of now, and their summed information.

    Totals are kept incrementally (add/subtract with exact error terms, TwoSum); an exact re-sum (math.fsum) runs
    once the removals since the last one reach `resum_every` and the number of held segments
    (so its cost per removal stays O(P²) however long the window), and whenever a radar loses
    its last informative segment, so its rows return to exact zeros.
    """

    def __init__(self, radar_ids, length: float, resum_every: int = 256, kinds=PAPER,
                 time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> None:
        self.radar_ids = list(radar_ids)
        self.model = BiasModel(len(self.radar_ids), kinds)
        self.time_bias_prior = float(time_bias_prior)
        self.length = self._checked_length(length)
        self.resum_every = int(resum_every)
        self._store = SegmentStore(self.model.size, len(self.radar_ids), self._informs)
        self._oldest_end = math.inf  # min t_end of the held segments: expire() has nothing to do before it
        self._reset_totals()

    @staticmethod
    def _checked_length(length: float) -> float:
        try:
            length = float(length)
        except (TypeError, ValueError):
            raise ValueError(f"window length must be a number of seconds, got {length!r}") from None
        if not (length > 0 and math.isfinite(length)):
            raise ValueError(f"window length must be a positive number of seconds, got {length}")
        return length

    def _reset_totals(self) -> None:
        m, p = len(self.radar_ids), self.model.size
        self._info, self._info_c = np.zeros((p, p)), np.zeros((p, p))
        self._vec, self._vec_c = np.zeros(p), np.zeros(p)
        self._plots = np.zeros(m, dtype=np.int64)
        self._informative = np.zeros(m, dtype=np.int64)
        self._removals = 0

    def _check(self, segment: SegmentInformation) -> None:
        m, p = len(self.radar_ids), self.model.size
        if segment.information.shape != (p, p) or segment.vector.shape != (p,) or segment.plot_count.shape != (m,):
            raise ValueError(f"segment is for {segment.plot_count.shape[0]} radars and {segment.vector.shape[0]} "
                             f"biases, the window for {m} radars and {p} biases ({', '.join(self.model.kinds)})")
        if not (np.all(np.isfinite(segment.information)) and np.all(np.isfinite(segment.vector))):
            raise ValueError("segment information holds NaN/inf")
        if not math.isfinite(segment.t_end):
            raise ValueError("segment t_end is not finite")

    def _accumulate(self, slots: np.ndarray, sign: float) -> None:
        """Add (sign +1) or subtract (−1) the held slots' segments, one after another in their order."""
        st = self._store
        info, vec = st.matrices(slots)
        if kernels.ENABLED:
            kernels.two_sum_rows(self._info.reshape(-1), self._info_c.reshape(-1), info, sign)
            kernels.two_sum_rows(self._vec, self._vec_c, vec, sign)
        else:
            for a, b in zip(info, vec):
                _two_sum(self._info, self._info_c, sign * a.reshape(self._info.shape))
                _two_sum(self._vec, self._vec_c, sign * b)
        self._plots += int(sign) * st.plots[slots].sum(axis=0)
        self._informative += int(sign) * st.informs[slots].sum(axis=0)

    def _informs(self, segment: SegmentInformation) -> np.ndarray:
        """(M,) the segment informs the radar's biases."""
        d = np.diag(segment.information) > 0
        return d if self.model.is_paper else d.reshape(len(self.model.kinds), -1).any(axis=0)

    def add(self, segment: SegmentInformation) -> None:
        """Add one segment's information (ValueError if its radar count differs or it holds NaN)."""
        self.add_many([segment])

    def add_many(self, segments: list[SegmentInformation]) -> None:
        """add() of each segment, in order, with the same sums to the bit (the compensated sums
        run over the rows in the same order), in one pass; all are checked before any is added."""
        for segment in segments:
            self._check(segment)
        for segment in segments:
            self._store.add(segment)
        if segments:
            self._oldest_end = min(self._oldest_end, min(s.t_end for s in segments))
            used = self._store.used  # a compaction keeps the order: the new ones are the last slots
            self._accumulate(np.arange(used - len(segments), used), 1.0)

    def extend(self, segments: list[SegmentInformation]) -> None:
        """Add many segments, the totals then re-summed exactly (as add() each, then resum())."""
        for segment in segments:
            self._check(segment)
        for segment in segments:
            self._store.add(segment)
        self._oldest_end = self._store.oldest_end()
        self.resum()

    def holds(self, segment: SegmentInformation) -> bool:
        """This very segment object is in the window."""
        return self._store.slot(segment) is not None

    def replace(self, old: SegmentInformation, new: SegmentInformation) -> None:
        """Swap a held segment (the same object) for another of the same span (a rebuilt one)."""
        self._check(new)
        i = self._store.slot(old)
        if i is None:
            raise ValueError("replace: the segment is not in the window")
        self._accumulate(np.array([i]), -1.0)
        self._store.replace(i, new)
        self._accumulate(np.array([i]), 1.0)
        self._oldest_end = self._store.oldest_end()

    def expire(self, now: float) -> int:
        """Drop the segments with t_end < now − length; returns how many were dropped."""
        cutoff = float(now) - self.length
        if not self._oldest_end < cutoff:
            return 0
        drop = self._store.older_than(cutoff)
        had = self._informative > 0
        self._accumulate(drop, -1.0)
        self._store.drop(drop)
        self._oldest_end = self._store.oldest_end()
        self._removals += len(drop)
        due = self._removals >= max(self.resum_every, self._store.live)  # amortised: O(P²) per removal
        if due or np.any(had & (self._informative == 0)) or not self._store.live:
            self.resum()
        return len(drop)

    def set_length(self, length: float) -> None:
        """Change the window length [s]; takes effect at the next expire()."""
        self.length = self._checked_length(length)

    def resum(self) -> None:
        """Recompute the totals exactly (correctly rounded sums over the held segments)."""
        self._reset_totals()
        if not self._store.live:
            return
        infos, vecs, plots, informs = self._store.rows()
        p = self.model.size
        if kernels.ENABLED:  # the same correctly rounded sums, compiled
            self._info[...], self._vec[...] = kernels.column_fsums(infos).reshape(p, p), kernels.column_fsums(vecs)
        else:
            self._info[...] = np.array([math.fsum(c) for c in infos.T]).reshape(p, p)
            self._vec[...] = np.array([math.fsum(c) for c in vecs.T])
        self._plots[...] = plots.sum(axis=0)
        self._informative[...] = informs.sum(axis=0)

    @property
    def information(self) -> np.ndarray:
        """Σ I_s (P, P) over the held segments ([rad⁻²] for λ only)."""
        return self._info + self._info_c

    @property
    def vector(self) -> np.ndarray:
        """Σ v_s (P,) over the held segments ([rad⁻¹] for λ only)."""
        return self._vec + self._vec_c

    @property
    def segments(self) -> list[SegmentInformation]:
        return self._store.segments()

    @property
    def segment_count(self) -> int:
        return self._store.live

    @property
    def plot_count(self) -> int:
        return int(self._plots.sum())

    @property
    def plot_counts(self) -> np.ndarray:
        """(M,) plots per radar in the held segments."""
        return self._plots.copy()

    def solve(self) -> BiasSolution:
        """The estimate from the current totals (solve_information)."""
        return solve_information(self.information, self.vector, self.radar_ids, self.segment_count, self.plot_count,
                                 self.model.kinds, self.time_bias_prior)

    def to_state(self) -> dict:
        """JSON-safe state (plain lists; floats round-trip exactly)."""
        state = {"format": STATE_FORMAT, "version": STATE_VERSION, "radar_ids": list(self.radar_ids),
                 "length": self.length, "segments": [s.to_dict() for s in self._store.segments()]}
        if not self.model.is_paper:
            state["estimate"] = list(self.model.kinds)
        return state

    @classmethod
    def from_state(cls, d: dict, radar_ids, length: float | None = None, kinds=PAPER,
                   time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> "InformationWindow":
        """Rebuild a window from to_state() output for the configured radar_ids and kinds.

        The state's radars may be a subset of radar_ids in any order (their information is
        re-indexed; new radars start empty); its kinds must be the configured ones (a state
        without `estimate` is the paper's model). ValueError with the reason on anything else.
        """
        if not isinstance(d, dict) or d.get("format") != STATE_FORMAT:
            raise ValueError("not an InformationWindow state")
        if d.get("version") != STATE_VERSION:
            raise ValueError(f"unsupported state version {d.get('version')!r}")
        ids = list(radar_ids)
        old = d.get("radar_ids")
        if not isinstance(old, list) or len(set(map(str, old))) != len(old):
            raise ValueError("state radar_ids missing or duplicated")
        unknown = [r for r in old if r not in ids]
        if unknown:
            raise ValueError(f"state holds radars no longer configured: {unknown}")
        segs = d.get("segments")
        if not isinstance(segs, list):
            raise ValueError("state segments missing")
        window = cls(ids, d.get("length") if length is None else length, kinds=kinds,
                     time_bias_prior=time_bias_prior)
        saved = d.get("estimate", list(PAPER))
        if not isinstance(saved, list) or tuple(saved) != window.model.kinds:
            raise ValueError(f"state was estimated for {saved!r}, the estimator is set to estimate "
                             f"{list(window.model.kinds)}")
        where = np.array([ids.index(r) for r in old], dtype=np.int64)
        k = len(window.model.kinds)
        for i, sd in enumerate(segs):
            try:
                s = SegmentInformation.from_dict(sd, len(old), k * len(old))
            except ValueError as exc:
                raise ValueError(f"state segment {i}: {exc}") from None
            window.add(_reindex(s, where, len(ids), k))
        return window


def _reindex(s: SegmentInformation, where: np.ndarray, m: int, kinds: int = 1) -> SegmentInformation:
    """Place a segment of len(where) radars at indices `where` of an m-radar network (kinds
    blocks of unknowns, kind-major)."""
    if len(where) == m and np.array_equal(where, np.arange(m)):
        return s
    at = (np.arange(kinds)[:, None] * m + where[None, :]).reshape(-1)
    p = kinds * m
    info, vec, counts = np.zeros((p, p)), np.zeros(p), np.zeros(m, dtype=np.int64)
    info[np.ix_(at, at)] = s.information
    vec[at] = s.vector
    counts[where] = s.plot_count
    return SegmentInformation(info, vec, counts, s.t_start, s.t_end, s.chi2, s.dof)
