"""Segments led by a reference track: an aircraft with ADS-B gives its own straight legs.

For an aircraft with reference reports (core.reference: unbiased, σ ≈ 10–50 m, ≈ 1 Hz) the
straight legs are found on those reports, far more finely than on the radars' plots, and its
radar plots inside a leg join it (this works for a single radar too):

1. legs (reference_legs): the reports are taken in time order; each is predicted from the
   straight-line fit of the leg so far (per axis x = x0 + v t, weights 1/σ²) and tested with
   d² = rᵀS⁻¹r against the χ²₂ gate at 1 − gate (S = σ²I + prediction covariance). A failing
   report is a gross error (counted ``reference_gate``) when all but one of the next `lookahead`
   reports pass (after a slight heading change the misfit grows: most of them fail);
   otherwise a manoeuvre began there: the leg ends `trim` seconds before it (a turn's first
   seconds stay below the gate) and the next leg starts at it. A silence of max_gap or a leg of
   max_duration also ends it. Legs shorter than min_duration or with fewer than min_reports
   reports are dropped.
2. the segment (segment_equations): the plots of that aircraft inside [t_first, t_last] of the
   leg give their rows (gls.normal_equations_batch, with v̄ and r̄ of the τ and g columns taken
   from the reference fit, which is independent of the plots: no errors in variables); the
   leg's accepted reports add theirs (core.reference.reference_equations), no bias columns.
   The motion is then determined by the references alone, so every radar seen is free —
   a lone radar included, and the time bias common to the segment's radars too (absolute τ).
   The motion is eliminated (Schur complement) into SegmentInformation over θ. Gross plots are
   gated first, and the plots are de-rotated about the segment's own λ̂ (referenced_segment).
3. consistency (inconsistent_targets): a reference source steadily wrong for one aircraft
   (a wrong antenna offset: 500 m) shifts its legs' plots in a way their own biases absorb, so
   no per-report gate can see it. Across aircraft it shows: each aircraft's summed information
   is tested against the solution of all the others, d² = δᵀ(P_t + P_rest)⁺δ on the estimable
   parameters, χ²_rank at 1 − consistency; the worst failing aircraft is set aside and the test
   repeated, so one wrong aircraft cannot make good ones look wrong.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .chi2_threshold import gate_threshold
from .geometry import plane_range
from .gls import MOTION, SegmentInformation, _schur_lambda, estimable_solve, fit_residual, normal_equations_batch
from .model import BiasModel
from .network import Network
from .plots import PlotBatch
from .reference import ReferenceBatch, reference_equations


@dataclass
class ReferenceLegSettings:
    """gate: false-alarm probability of the per-report χ²₂ gate; lookahead: reports after a
    failing one, all but one of which must pass for it to be a gross error; trim [s] dropped
    before a manoeuvre;
    max_gap, max_duration, min_duration [s]; min_reports per leg; consistency: false-alarm
    probability of the per-aircraft consistency test."""

    gate: float = 1e-4
    lookahead: int = 5
    trim: float = 4.0
    max_gap: float = 30.0
    max_duration: float = 300.0
    min_duration: float = 30.0
    min_reports: int = 10
    consistency: float = 1e-4


@dataclass
class ReferenceLeg:
    """One straight leg of a reference track: indices of its accepted reports into the target's
    time-sorted reports, and its straight-line fit: t0 [s], state (x0, y0, vx, vy)."""

    index: np.ndarray
    t_first: float
    t_last: float
    t0: float
    state: np.ndarray

    def position(self, time: np.ndarray) -> np.ndarray:
        """(N, 2) position on the leg's line at time (N,) [s]: (x0, y0) + (vx, vy)(t − t0) [m]."""
        x0, y0, vx, vy = self.state
        return np.column_stack([x0 + vx * (time - self.t0), y0 + vy * (time - self.t0)])


def _line_fit(t, x, y, w) -> tuple[np.ndarray, np.ndarray]:
    """Weighted straight-line fit per axis about t0 = weighted mean time: state (x0, y0, vx, vy)
    at t0 and its covariance; t, x, y, w (n,). The sums of _Sums, taken at once."""
    ref = t[0]
    d = t - ref
    fit = _fit_from_sums(ref, [(w * a).sum() for a in (1.0, d, d * d, x, y, d * x, d * y)])
    return np.array(fit[:5]), np.diag([fit[5], fit[5], fit[6], fit[6]])


def _fit_from_sums(ref: float, s) -> tuple:
    """The straight-line fit (t0, x0, y0, vx, vy, var of x0, var of v) of the weighted sums
    s = Σw, Σw d, Σw d², Σw x, Σw y, Σw d x, Σw d y with d = t − ref [s]."""
    s0, s1, s2, sx, sy, sdx, sdy = s
    c = s1 / s0
    s2c = max(s2 - s1 * c, 1e-300)
    return (ref + c, sx / s0, sy / s0, (sdx - c * sx) / s2c, (sdy - c * sy) / s2c, 1.0 / s0, 1.0 / s2c)


def reference_legs(refs: ReferenceBatch, settings: ReferenceLegSettings, counts: Counter,
                   rejected: list | None = None) -> list[ReferenceLeg]:
    """Straight legs of ONE aircraft's time-sorted reports (module docstring, step 1).

    Gross errors found are counted in counts["reference_gate"]; their indices are absent from
    every leg (and appended to `rejected` when given)."""
    finder = LegFinder(settings)
    legs = finder.run(refs, final=True)
    counts["reference_gate"] += len(finder.rejected)
    if rejected is not None:
        rejected += finder.rejected
    return legs


class LegFinder:
    """The leg search of reference_legs, resumable: run() again after reports were appended goes
    on where it stopped (it waits for `lookahead` reports before judging one, unless final).
    The loop is per report with O(1) work each: running weighted sums, not refits."""

    def __init__(self, settings: ReferenceLegSettings) -> None:
        self.settings = settings
        self.gate = gate_threshold(settings.gate)
        self.legs: list[ReferenceLeg] = []
        self.rejected: list[int] = []
        self.leg: list[int] = []
        self.i = 0
        self.n_seen = -1
        self.sums = _Sums()  # of the open leg, kept across runs

    def run(self, refs: ReferenceBatch, final: bool = False) -> list[ReferenceLeg]:
        """Legs found so far (with final, the open one closed too); refs: the same reports as the
        previous call, maybe with more appended."""
        st = self.settings
        n = len(refs)
        if n == self.n_seen and not final:
            return list(self.legs)  # nothing new to judge
        self.n_seen = n
        t, x, y, s = (a.tolist() for a in (refs.time, refs.x, refs.y, refs.sigma))
        w = 1.0 / (refs.sigma * refs.sigma)
        sums = self.sums
        sums.bind(t, x, y, w.tolist())
        i, leg, gate = self.i, self.leg, self.gate
        while i < n and (final or i + st.lookahead < n):
            if leg and (t[i] - t[leg[-1]] > st.max_gap or t[i] - t[leg[0]] > st.max_duration):
                _close(self.legs, leg, refs, w, st)
                leg = []
            if len(leg) < 4:
                leg.append(i)
                i += 1
                if len(leg) == 4:
                    leg = _clean_start(leg, refs.time, refs.x, refs.y, refs.sigma, w, gate, self.rejected)
                    sums.reset(leg)
                continue
            fit = sums.fit()
            d2 = [_d2_one(fit, t[j], x[j], y[j], s[j]) for j in range(i, min(i + 1 + st.lookahead, n))]
            if d2[0] <= gate:
                leg.append(i)
                sums.add(i)
                i += 1
                continue
            if len(d2) > 1 and sum(v <= gate for v in d2[1:]) >= max(len(d2) - 2, 1):
                self.rejected.append(i)  # a gross error: the reports after it still fit
                i += 1
                continue
            # a manoeuvre starts at i: end the leg trim seconds before it, start the next at i
            _close(self.legs, [j for j in leg if t[j] <= t[i] - st.trim], refs, w, st)
            leg = []
        self.i, self.leg = i, leg
        if final and i >= n:
            out = list(self.legs)
            _close(out, leg, refs, w, st)
            return out
        return list(self.legs)


class _Sums:
    """Running weighted sums of a leg's reports (times about the leg's first report) and the
    straight-line fit they give: per axis x = x0 + v (t − t0), t0 the weighted mean time."""

    def __init__(self) -> None:
        self.ref = 0.0
        self.s = [0.0] * 7

    def bind(self, t, x, y, w) -> None:
        """The report columns (lists) the indices refer to."""
        self.t, self.x, self.y, self.w = t, x, y, w

    def reset(self, leg: list[int]) -> None:
        self.ref = self.t[leg[0]]
        self.s = [0.0] * 7
        for j in leg:
            self.add(j)

    def add(self, j: int) -> None:
        w, d, x, y = self.w[j], self.t[j] - self.ref, self.x[j], self.y[j]
        s = self.s
        s[0] += w
        s[1] += w * d
        s[2] += w * d * d
        s[3] += w * x
        s[4] += w * y
        s[5] += w * d * x
        s[6] += w * d * y

    def fit(self) -> tuple:
        """(t0, x0, y0, vx, vy, var of x0, var of v)."""
        return _fit_from_sums(self.ref, self.s)


def _d2_one(fit: tuple, t: float, x: float, y: float, sigma: float) -> float:
    """d² of a report against a line fit (t0, x0, y0, vx, vy, var of x0, var of v): σ²I plus the
    prediction's covariance per axis (axes independent)."""
    t0, x0, y0, vx, vy, p0, pv = fit
    d = t - t0
    return ((x - x0 - vx * d) ** 2 + (y - y0 - vy * d) ** 2) / (sigma * sigma + p0 + d * d * pv)


def _clean_start(leg: list[int], t, x, y, s, w, gate: float, rejected: list) -> list[int]:
    """The first four reports of a leg, less one that does not fit the other three (a gross
    error there would otherwise steer the predictions that judge every later report)."""
    idx = np.asarray(leg)
    worst, worst_d2 = -1, gate
    for j in range(4):
        rest = np.delete(idx, j)
        fit, cov = _line_fit(t[rest], x[rest], y[rest], w[rest])
        k = idx[j]
        d2 = float(_d2_one((*fit, cov[0, 0], cov[2, 2]), t[k], x[k], y[k], s[k]))
        if d2 > worst_d2:
            worst, worst_d2 = j, d2
    if worst < 0:
        return leg
    rejected.append(leg[worst])
    return [k for n, k in enumerate(leg) if n != worst]


def _close(legs: list, leg: list[int], refs: ReferenceBatch, w: np.ndarray, settings: ReferenceLegSettings) -> None:
    if len(leg) < max(settings.min_reports, 3):
        return
    idx = np.asarray(leg)
    t = refs.time[idx]
    if t[-1] - t[0] < settings.min_duration:
        return
    fit, _ = _line_fit(t, refs.x[idx], refs.y[idx], w[idx])
    legs.append(ReferenceLeg(idx, float(t[0]), float(t[-1]), float(fit[0]), fit[1:].copy()))


def segment_equations(network: Network, model: BiasModel, leg: ReferenceLeg, refs: ReferenceBatch,
                      plots: PlotBatch, reference_bias=None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Normal equations (4+P, 4+P), (4+P,), Σ zᵀWz and plot_count (M,) of a leg's plots and
    accepted reports (module docstring, step 2); plots: the aircraft's plots inside the leg."""
    m = len(network)
    size = MOTION + model.size
    info, vec, wsq = np.zeros((size, size)), np.zeros(size), 0.0
    count = np.bincount(np.asarray(plots.radar, np.int64), minlength=m) if len(plots) else np.zeros(m, np.int64)
    if len(plots):
        track_range = plane_range(network.sites[plots.radar], leg.position(plots.time))
        velocity = np.broadcast_to(leg.state[2:4], (len(plots), 2))
        info, vec, wsq = normal_equations_batch(network, plots.time, plots.radar, plots.range, plots.azimuth,
                                                leg.t0, reference_bias, model, velocity, track_range)
        wsq = float(wsq)
    r = refs[leg.index]
    ri, rv, rw = reference_equations(r.time, r.x, r.y, r.sigma, leg.t0, size)
    return info + ri, vec + rv, wsq + rw, count


def eliminate_referenced(model: BiasModel, info: np.ndarray, vec: np.ndarray, wsq: float, plot_count: np.ndarray,
                         t_first: float, t_last: float, reference_bias=None, n_references: int = 0
                         ) -> SegmentInformation:
    """SegmentInformation over θ of a referenced segment: the motion eliminated by the Schur
    complement, every radar with plots free (the references determine the motion). vector is
    about the absolute biases (reference_bias added back, as gls.eliminate_batch does)."""
    m = model.radar_count
    free = np.flatnonzero(np.isin(model.radar_of(), np.flatnonzero(plot_count > 0)))
    out_i, out_v = np.zeros((model.size, model.size)), np.zeros(model.size)
    if free.size:
        i_f, v_f = _schur_lambda(info[None], vec[None], MOTION + free)  # the one Schur complement
        out_i[np.ix_(free, free)], out_v[free] = i_f[0], v_f[0]
    ref = np.zeros(m) if reference_bias is None else np.asarray(reference_bias, float)
    out_v = out_v + out_i @ model.expand(ref)
    est = estimable_solve(info, vec)
    chi2, dof = fit_residual(wsq, est.quadratic, np.append(plot_count, n_references), est.rank)  # reports as plots
    return SegmentInformation(out_i, out_v, plot_count.astype(np.int64), float(t_first), float(t_last),
                              float(chi2), int(dof))


def referenced_segment(network: Network, model: BiasModel, leg: ReferenceLeg, refs: ReferenceBatch,
                       plots: PlotBatch, reference_bias=None, reference_sigma=None, plot_gate: float = 1e-4,
                       counts: Counter | None = None) -> SegmentInformation:
    """The SegmentInformation of a leg (segment_equations, eliminate_referenced), in two passes.

    First pass: the plots' and reports' fit; plots whose χ² at it exceeds the χ²₂ gate at
    1 − plot_gate are gross errors, dropped worst first with a refit each time (counted
    ``plot_gate``). Second pass: the plots de-rotated about linearisation_point: λ_ref (σ
    reference_sigma (M,), inf = unknown, 0 = exact) and the segment's OWN λ̂ (with the motion
    pinned by the references every radar seen has its λ from this segment alone) weighted by
    their inverse variances, with a prior. The rotation r λ e2 is linear
    in λ to first order only: linearised at λ₀ the range row is off by r (λ − λ₀)²/2, always the
    same sign, which b absorbs (at λ = 0.3° about 0 and 100 km: 1.4 m, about 1σ of b per segment).
    """
    m = len(network)
    ref = np.zeros(m) if reference_bias is None else np.asarray(reference_bias, float)[:m]
    ref_sd = np.full(m, np.inf) if reference_sigma is None else np.asarray(reference_sigma, float)[:m]
    if not len(plots):
        info, vec, wsq, count = segment_equations(network, model, leg, refs, plots, ref)
        return eliminate_referenced(model, info, vec, wsq, count, leg.t_first, leg.t_last, ref, len(leg.index))
    keep, own = _gate_plots(network, model, leg, refs, plots, ref, gate_threshold(plot_gate))
    if counts is not None and not keep.all():
        counts["plot_gate"] += int(np.count_nonzero(~keep))
    plots = plots[keep]
    sd = np.sqrt(np.abs(np.diagonal(own.covariance)))[MOTION:MOTION + m]
    mine = np.where(own.estimable[MOTION:MOTION + m], ref + np.nan_to_num(own.solution[MOTION:MOTION + m]), np.nan)
    ref = linearisation_point(ref, ref_sd, mine, sd)
    info, vec, wsq, count = segment_equations(network, model, leg, refs, plots, ref)
    return eliminate_referenced(model, info, vec, wsq, count, leg.t_first, leg.t_last, ref, len(leg.index))


BIAS_PRIOR_SIGMA = np.radians(2.0)  # [rad] how far from the reference an azimuth bias may be a priori


def linearisation_point(reference, reference_sigma, own, own_sigma) -> np.ndarray:
    """(M,) [rad] the λ a leg's plots are de-rotated about: the inverse-variance mean of what is
    known of each radar's λ: the reference (the window's λ̂ and its σ; where that is unknown, inf,
    the reference it was given with BIAS_PRIOR_SIGMA), a prior of 0 ± BIAS_PRIOR_SIGMA otherwise,
    and the leg's own λ̂ (σ own_sigma; NaN where it has none). The linearisation error is
    r (λ − λ₀)²/2: a 3-plot leg's own λ̂ (σ 0.08 rad) alone moved its range rows by km, the
    reference alone (0) left 3° of bias in them; the mean is nearer the truth than either."""
    ref, ref_sd = np.asarray(reference, float), np.asarray(reference_sigma, float)
    known = np.isfinite(ref_sd) & (ref_sd > 0)
    has = np.isfinite(own) & (own_sigma > 0)
    w0 = BIAS_PRIOR_SIGMA ** -2.0
    w1 = np.where(known, 1.0 / np.where(known, ref_sd, 1.0) ** 2, 0.0)
    w2 = np.where(has, 1.0 / np.where(has, own_sigma, 1.0) ** 2, 0.0)
    mean = (w0 * np.where(known, 0.0, ref) + w1 * ref + w2 * np.where(has, own, 0.0)) / (w0 + w1 + w2)
    return np.where(ref_sd == 0, ref, mean)  # σ 0: a reference given as exact (the truth, in tests)


def _gate_plots(network: Network, model: BiasModel, leg: ReferenceLeg, refs: ReferenceBatch, plots: PlotBatch,
                ref: np.ndarray, gate: float, max_rounds: int = 20):
    """(kept (N,) bool, EstimableSolution of the kept plots and the reports): each plot's normal
    equations once (plot sets of one, vectorised), then the worst plot above the gate dropped and
    the sums refitted until none is above (one gross plot must not condemn its neighbours)."""
    n = len(plots)
    info, vec, wsq = normal_equations_batch(
        network, plots.time[:, None], plots.radar[:, None], plots.range[:, None], plots.azimuth[:, None],
        np.full((n, 1), leg.t0), ref, model, np.broadcast_to(leg.state[2:4], (n, 1, 2)),
        plane_range(network.sites[plots.radar], leg.position(plots.time))[:, None])
    r = refs[leg.index]
    ri, rv, _ = reference_equations(r.time, r.x, r.y, r.sigma, leg.t0, info.shape[-1])
    keep = np.ones(n, bool)
    for _ in range(max_rounds):
        fit = estimable_solve(ri + info[keep].sum(axis=0), rv + vec[keep].sum(axis=0))
        if not np.all(fit.estimable[:MOTION]):
            break
        y = np.nan_to_num(fit.solution)
        chi2 = np.where(keep, wsq - 2.0 * vec @ y + np.einsum("i,nij,j->n", y, info, y), -np.inf)
        worst = int(np.argmax(chi2))
        if chi2[worst] <= gate:
            break
        keep[worst] = False
    return keep, fit


def inconsistent_targets(per_target: dict[str, tuple[np.ndarray, np.ndarray]], alpha: float = 1e-4,
                         prior: np.ndarray | None = None) -> dict[str, float]:
    """Aircraft whose summed segment information (I_t, v_t) disagrees with all the others'
    (module docstring, step 3): {target: d²} of those set aside, worst first.

    prior (P, P): information added to every solve (the gauge of a common time bias, if any).
    """
    names = list(per_target)
    if len(names) < 3:
        return {}
    info = np.array([per_target[n][0] for n in names])
    vec = np.array([per_target[n][1] for n in names])
    extra = 0.0 if prior is None else prior
    active = np.ones(len(names), bool)
    out: dict[str, float] = {}
    while active.sum() >= 3:
        total_i, total_v = info[active].sum(axis=0), vec[active].sum(axis=0)
        worst, worst_p, worst_d2 = -1, 1.0, 0.0
        for j in np.flatnonzero(active):
            rest = estimable_solve(total_i - info[j] + extra, total_v - vec[j])
            mine = estimable_solve(info[j] + extra, vec[j])
            ok = rest.estimable & mine.estimable
            if not ok.any():
                continue
            delta = mine.solution[ok] - rest.solution[ok]
            cov = mine.covariance[np.ix_(ok, ok)] + rest.covariance[np.ix_(ok, ok)]
            w, q = np.linalg.eigh(0.5 * (cov + cov.T))
            keep = w > 1e-12 * w.max()
            proj = q[:, keep].T @ delta
            d2 = float(np.sum(proj * proj / w[keep]))
            p = _chi2_sf(d2, int(keep.sum()))
            if p < worst_p or (p == worst_p and d2 > worst_d2):  # p underflows to 0: rank by d²
                worst, worst_p, worst_d2 = j, p, d2
        if worst < 0 or worst_p >= alpha:
            break
        active[worst] = False
        out[names[worst]] = worst_d2
    return out


def _chi2_sf(d2: float, dof: int) -> float:
    from scipy.special import chdtrc

    return float(chdtrc(max(dof, 1), d2))


def referenced_segments(network: Network, model: BiasModel, plots: PlotBatch, refs: ReferenceBatch,
                        settings: ReferenceLegSettings | None = None, reference_bias=None, reference_sigma=None
                        ) -> tuple[dict[str, list[SegmentInformation]], Counter]:
    """Offline: every referenced segment of every aircraft with reports, {target: [segments]},
    and the counts (reference_gate, legs, plots used). plots: all plots (those of aircraft
    without reports are left alone: the plot segmenter's)."""
    settings = settings or ReferenceLegSettings()
    counts: Counter = Counter()
    out: dict[str, list[SegmentInformation]] = {}
    if not len(refs):
        return out, counts
    order = np.lexsort((refs.time, refs.target))
    refs = refs[order]
    targets, starts = np.unique(refs.target, return_index=True)
    bounds = list(starts) + [len(refs)]
    porder = np.lexsort((plots.time, plots.target))
    sorted_plots = plots[porder]
    for tid, a, b in zip(targets.tolist(), bounds[:-1], bounds[1:]):
        mine = refs[np.arange(a, b)]
        lo = np.searchsorted(sorted_plots.target, tid, side="left")
        hi = np.searchsorted(sorted_plots.target, tid, side="right")
        tplots = sorted_plots[np.arange(lo, hi)]
        for leg in reference_legs(mine, settings, counts):
            inside = (tplots.time >= leg.t_first) & (tplots.time <= leg.t_last)
            p = tplots[inside]
            seg = referenced_segment(network, model, leg, mine, p, reference_bias, reference_sigma, counts=counts)
            out.setdefault(tid, []).append(seg)
            counts["legs"] += 1
            counts["plots"] += len(p)
            counts["references"] += len(leg.index)
    return out, counts


@dataclass
class ReferencedResult:
    """solution (information.BiasSolution); segments {target: [SegmentInformation]} used;
    set_aside {target: d²} of the aircraft failing the consistency test; counts: legs, plots,
    references used, reference_gate, reference_inconsistent (reports of set-aside aircraft)."""

    solution: object
    segments: dict
    set_aside: dict
    counts: Counter


def referenced_solution(network: Network, model: BiasModel, plots: PlotBatch, refs: ReferenceBatch,
                        settings: ReferenceLegSettings | None = None, iterations: int = 2,
                        extra: tuple[np.ndarray, np.ndarray] | None = None) -> ReferencedResult:
    """Offline bias estimate from the referenced segments of every aircraft with reports.

    iterations: passes; each after the first de-rotates the plots about the previous pass's λ̂
    where it is better known than a segment's own (referenced_segment).
    extra: (information, vector) of other segments (the plot segmenter's) to add before solving.
    """
    from .information import solve_information

    settings = settings or ReferenceLegSettings()
    ids = list(network.radar_ids)
    reference, reference_sd = np.zeros(len(network)), np.full(len(network), np.inf)
    for _ in range(max(iterations, 1)):
        segments, counts = referenced_segments(network, model, plots, refs, settings, reference, reference_sd)
        per_target = {t: (sum(s.information for s in v), sum(s.vector for s in v)) for t, v in segments.items()}
        aside = inconsistent_targets(per_target, settings.consistency)
        info, vec = np.zeros((model.size, model.size)), np.zeros(model.size)
        if extra is not None:
            info, vec = info + extra[0], vec + extra[1]
        used = [t for t in per_target if t not in aside]
        for t in used:
            info, vec = info + per_target[t][0], vec + per_target[t][1]
        n_seg = sum(len(segments[t]) for t in used)
        n_plots = int(sum(s.plot_count.sum() for t in used for s in segments[t]))
        solution = solve_information(info, vec, ids, n_seg, n_plots, kinds=model.kinds)
        lam = np.asarray(solution.azimuth_bias, float)
        reference = np.where(np.isfinite(lam), lam, reference)
        reference_sd = np.where(np.isfinite(lam), np.sqrt(np.abs(np.diag(solution.covariance))), np.inf)
    if aside:
        counts["reference_inconsistent"] = int(np.isin(refs.target, list(aside)).sum())
    return ReferencedResult(solution, {t: segments[t] for t in used}, aside, counts)
