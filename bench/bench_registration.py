"""Full radar registration (λ, b, g, τ): honesty of the reported covariance, and what it costs.

Network: config/novosibirsk.yaml (4 radars). Truth: λ = (0.3, −0.2, 0.25, −0.35)°,
b = (150, −100, 200, −150) m, g = (1, −2, 0.5, 2)·10⁻⁴, τ = (0.5, −0.3, 0.8, 0) s.

Part 1 (--targets 40, --duration 1500, seed 3; the issue's scenario): for each set of kinds,
λ̂ error/σ, σ(λ) against the oracle of the same model (GLS over the simulator's TRUE straight
legs, simulator.reference_information), and the cost σ(λ; kinds)/σ(λ; λ only) on the oracle.
Also how optimistic the paper's eq. 8 accuracy map (λ only) is once b, g, τ are estimated too:
J = tr P_λλ of one segment per radar pair through a point, λ-only vs full model.

Part 2 (Monte Carlo, --runs, each a new seed, --mc-targets aircraft over --mc-duration s, on
--workers processes): the OnlineEstimator with all four kinds (as the node and `radar-bias
estimate` run it). For the estimable parameters θ_e = (λ, b, g, τ_k − τ_1) (15 of them): NEES
eᵀP⁻¹e averaged over runs against its 95 % band (χ²(15R)/R quantiles), per parameter the MSE
about the truth against the mean reported variance with the 95 % interval that ratio has by
sampling alone (χ²(R)/R), the eigenvalues of the covariance of the errors whitened by the mean
reported P; σ(λ)/oracle over runs.

Part 3 (--true-leg-runs): the same judgement of the core's GLS alone, on the simulator's TRUE
legs of one scenario with the noise redrawn (vectorised: a leading Monte Carlo axis), the g and τ
columns about the true tracks, then (half the runs) about the leave-one-radar-out tracks.

Part 4: the cost on λ of each set of kinds from the Cramér–Rao bound of the nonlinear measurement
model (range (1 + g)|x − s| + b, azimuth φ + λ, stamps shifted by τ), its Jacobian by central
differences over the true legs with per-leg x0, v0: code independent of core.gls, compared with
the core's true-leg GLS.

Usage: python bench/bench_registration.py [--runs 1000] [--workers 2] [--skip-part1] [--skip-mc]
       [--true-leg-runs 4000] [--skip-crb] [--save build/mc.npz]
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator  # noqa: E402
from radar_bias_ros.core.gls import segment_information  # noqa: E402
from radar_bias_ros.core.information import solve_information, time_prior  # noqa: E402
from radar_bias_ros.core.model import KINDS, BiasModel  # noqa: E402
from radar_bias_ros.core.plots import PlotBatch  # noqa: E402
from radar_bias_ros.core.simulator import Scenario, reference_information, scan_batches, simulate  # noqa: E402
from radar_bias_ros.core.true_legs import redrawn_information, true_legs  # noqa: E402
from radar_bias_ros.io.config import load_config  # noqa: E402

NET = load_config(ROOT / "config" / "novosibirsk.yaml").network
LAM = np.radians([0.3, -0.2, 0.25, -0.35])
B = np.array([150.0, -100.0, 200.0, -150.0])
G = np.array([1e-4, -2e-4, 0.5e-4, 2e-4])
TAU = np.array([0.5, -0.3, 0.8, 0.0])
SETS = [("azimuth_bias",), ("azimuth_bias", "range_bias", "time_bias"), KINDS]


def scenario(targets: int, duration: float, seed: int, biased: bool = True) -> Scenario:
    kw = dict(range_bias=B, range_gain=G, time_bias=TAU) if biased else {}
    return Scenario(NET, LAM, n_targets=targets, duration=duration, seed=seed, **kw)


def run_estimator(plots: PlotBatch, kinds) -> object:
    est = OnlineEstimator(NET, EstimatorSettings(estimate=kinds))
    for _, b in scan_batches(plots, NET):
        est.add(b)
    est.flush()
    return est.solve()


def estimable(sol) -> tuple[np.ndarray, np.ndarray]:
    """(θ_e (15,), P_e (15, 15)): λ, b, g, τ_k − τ_1 of a full-model solution."""
    m = len(NET)
    theta = np.concatenate([sol.azimuth_bias, sol.range_bias, sol.range_gain, sol.time_bias])
    t = np.zeros((4 * m - 1, 4 * m))
    t[:3 * m, :3 * m] = np.eye(3 * m)
    for k in range(1, m):
        t[3 * m + k - 1, 3 * m + k], t[3 * m + k - 1, 3 * m] = 1.0, -1.0
    return t @ theta, t @ sol.full_covariance @ t.T


TRUE_E = np.concatenate([LAM, B, G, TAU[1:] - TAU[0]])
NAMES = ([f"λ{k + 1}" for k in range(4)] + [f"b{k + 1}" for k in range(4)] + [f"g{k + 1}" for k in range(4)]
         + [f"τ{k + 1}-τ1" for k in range(1, 4)])


def label(kinds) -> str:
    return "+".join({"azimuth_bias": "λ", "range_bias": "b", "range_gain": "g", "time_bias": "τ"}[k] for k in kinds)


def part1(targets: int, duration: float) -> None:
    plots, truth = simulate(scenario(targets, duration, 3))
    clean, clean_truth = simulate(scenario(targets, duration, 3, biased=False))
    print(f"Part 1: {targets} aircraft, {duration:.0f} s, {len(plots)} plots, biases b, g, τ present")
    base = None
    for kinds in SETS:
        t = time.perf_counter()
        sol = run_estimator(plots, kinds)
        el = time.perf_counter() - t
        ref = reference_information(NET, plots, truth, -np.inf, np.inf, LAM, kinds)
        oracle_clean = reference_information(NET, clean, clean_truth, -np.inf, np.inf, LAM, kinds)
        sd = np.sqrt(np.diag(sol.covariance))
        base = np.sqrt(np.diag(oracle_clean.covariance)) if base is None else base
        print(f"  {label(kinds):>8}: {el:5.1f} s, "
              f"{sol.segment_count} segments; λ̂ err/σ {np.array2string((sol.azimuth_bias - LAM) / sd, precision=2)}; "
              f"σ(λ)/oracle {np.array2string(sd / np.sqrt(np.diag(ref.covariance)), precision=3)}; "
              f"cost σ(λ)/σ(λ; λ only) on bias-free true legs "
              f"{np.array2string(np.sqrt(np.diag(oracle_clean.covariance)) / base, precision=3)}")
    print("  eq. 8 map (λ only) vs more kinds, ONE straight leg of 20 plots per radar through a point:")
    for x, y in [(100e3, 100e3), (0.0, 200e3), (150e3, 250e3), (-50e3, 50e3)]:
        ratios = []
        for heading in np.linspace(0.0, np.pi, 6, endpoint=False):
            t = np.arange(20) * 10.0
            v = 230.0 * np.array([np.sin(heading), np.cos(heading)])
            pts = np.array([x, y]) + (t - t.mean())[:, None] * v
            times, radars, ranges, azs = [], [], [], []
            for k in range(len(NET)):
                d = pts - NET.sites[k]
                times.append(t + 0.37 * k)
                radars.append(np.full(t.size, k))
                ranges.append(np.hypot(d[:, 0], d[:, 1]))
                azs.append(np.mod(np.arctan2(d[:, 0], d[:, 1]), 2 * np.pi))
            p = PlotBatch(np.concatenate(times), np.concatenate(radars), np.full(4 * t.size, "A"),
                          np.concatenate(ranges), np.concatenate(azs))
            j = []
            for kinds in SETS:
                s = segment_information(NET, p, None, BiasModel(len(NET), kinds))
                sol = solve_information(s.information, s.vector, NET.radar_ids, 1, len(p), kinds)
                j.append(sol.accuracy)
            ratios.append([j[1] / j[0], j[2] / j[0]])
        r = np.array(ratios)
        print(f"    ({x / 1e3:5.0f}, {y / 1e3:5.0f}) km, 6 headings: J(λ+b+τ)/J(λ) median {np.median(r[:, 0]):.3g} "
              f"[{r[:, 0].min():.3g}, {r[:, 0].max():.3g}]; J(λ+b+g+τ)/J(λ) median {np.median(r[:, 1]):.3g} "
              f"[{r[:, 1].min():.3g}, {r[:, 1].max():.3g}]")


def _mc_runs(seeds, targets: int, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors (R, 15), reported P_e (R, 15, 15) and σ(λ)/oracle (R, 4) of OnlineEstimator runs."""
    errors, covs, ratio = [], [], []
    for seed in seeds:
        plots, truth = simulate(scenario(targets, duration, int(seed)))
        sol = run_estimator(plots, KINDS)
        th, p = estimable(sol)
        errors.append(th - TRUE_E)
        covs.append(p)
        ref = reference_information(NET, plots, truth, -np.inf, np.inf, LAM, KINDS)
        ratio.append(np.sqrt(np.diag(sol.covariance) / np.diag(ref.covariance)))
    return np.array(errors), np.array(covs), np.array(ratio)


def variance_table(e: np.ndarray, c: np.ndarray) -> None:
    """Per parameter: mean error/σ, MSE about the truth over the mean reported variance, and the
    95 % sampling interval of that ratio were the reported variance exact (χ²(R)/R quantiles;
    correlated parameters fluctuate together, so several may sit at the same end)."""
    runs = len(e)
    rep = np.diagonal(c, axis1=1, axis2=2).mean(axis=0)
    mse = (e ** 2).mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs) / runs
    print(f"  parameter   mean err/σ   MSE / reported   95 % interval if exact [{lo:.3f}, {hi:.3f}]")
    for name, m_, q in zip(NAMES, e.mean(axis=0) / np.sqrt(rep), mse / rep):
        print(f"  {name:>9}   {m_:+9.3f}   {q:8.3f}   {'inside' if lo <= q <= hi else 'OUTSIDE'}")
    q = mse / rep
    print(f"  ratios {q.min():.3f}–{q.max():.3f}; {int(np.sum((q < lo) | (q > hi)))} of {len(q)} outside "
          f"(≈ {0.05 * len(q):.1f} expected by chance); within 10 % of reported: "
          f"{'all' if np.all(np.abs(q - 1) <= 0.10) else 'NOT all'}")
    white = np.linalg.solve(np.linalg.cholesky(c.mean(axis=0)), e.T)  # whitened by the reported P
    w = np.linalg.eigvalsh(white @ white.T / runs)
    print(f"  whitened errors: eigenvalues of their covariance {w.min():.3f}–{w.max():.3f} (all 1 if P exact)")


def nees_line(e: np.ndarray, c: np.ndarray) -> str:
    nees = np.einsum("ri,rij,rj->r", e, np.linalg.inv(c), e)
    runs, n = e.shape
    lo, hi = chi2.ppf([0.025, 0.975], n * runs) / runs
    return (f"mean NEES {nees.mean():.2f} (dim {n}), 95 % band [{lo:.2f}, {hi:.2f}]: "
            f"{'inside' if lo <= nees.mean() <= hi else 'OUTSIDE'}")


def part2(runs: int, targets: int, duration: float, workers: int, save: str | None = None) -> None:
    print(f"Part 2: Monte Carlo of the OnlineEstimator, {runs} runs (seeds 1000…) of {targets} aircraft "
          f"over {duration:.0f} s, all four kinds, {workers} worker processes")
    t0 = time.perf_counter()
    seeds = np.array_split(1000 + np.arange(runs), max(1, runs // 25))
    parts = []
    with ProcessPoolExecutor(workers) as pool:
        for part in pool.map(_mc_runs, seeds, [targets] * len(seeds), [duration] * len(seeds)):
            parts.append(part)
            if save:  # what is done so far, for a run cut short
                np.savez(save, **{k: np.concatenate([p[i] for p in parts]) for i, k in enumerate("ecr")})
    e, c, ratio = (np.concatenate([p[i] for p in parts]) for i in range(3))
    print(f"  {time.perf_counter() - t0:.0f} s; {nees_line(e, c)}")
    variance_table(e, c)
    print(f"  σ(λ)/oracle over runs: mean {np.array2string(ratio.mean(axis=0), precision=3)}, "
          f"range [{ratio.min():.3f}, {ratio.max():.3f}]")


def straight_legs(plots: PlotBatch, truth) -> list[tuple[np.ndarray, np.ndarray]]:
    """(plot indices, true velocity (2,) [m/s]) of every true straight leg seen by two radars or more."""
    return true_legs(plots, truth, TAU)


def true_leg_mc(plots: PlotBatch, truth, runs: int, loo: bool, seed: int = 7, chunk: int = 250
                ) -> tuple[np.ndarray, np.ndarray]:
    """Noise redrawn `runs` times on the simulator's true legs (positions and stamps fixed),
    exactly as the simulator draws it; every leg one segment through the core's GLS (λ de-rotated
    by the truth), g and τ columns about the true track or (loo) the leave-one-radar-out tracks
    of each run (gls.linearised_normal_equations, as the estimator takes them). Returns errors
    (runs, 15) and reported P_e (runs, 15, 15) of θ_e."""
    model, m = BiasModel(len(NET), KINDS), len(NET)
    g = np.random.default_rng(seed)
    legs = straight_legs(plots, truth)
    tr = np.zeros((4 * m - 1, 4 * m))
    tr[:3 * m, :3 * m] = np.eye(3 * m)
    for k in range(1, m):
        tr[3 * m + k - 1, 3 * m + k], tr[3 * m + k - 1, 3 * m] = 1.0, -1.0
    errors, covs = [], []
    for start in range(0, runs, chunk):
        r_ = min(chunk, runs - start)
        info_sum, vec_sum = redrawn_information(NET, model, plots, truth, legs, LAM, B, G, r_, g, loo)
        p = np.linalg.inv(info_sum + time_prior(info_sum[0], model, 1.0))
        errors.append(((p @ vec_sum[..., None])[..., 0]) @ tr.T - TRUE_E)
        covs.append(tr @ p @ tr.T)
    return np.concatenate(errors), np.concatenate(covs)


def part3(runs: int, targets: int, duration: float) -> None:
    plots, truth = simulate(scenario(targets, duration, 1000))
    print(f"Part 3: the core's GLS on the TRUE legs (seed 1000: {targets} aircraft, {duration:.0f} s, "
          f"{len(straight_legs(plots, truth))} legs), noise redrawn {runs} times (vectorised)")
    for loo, what in ((False, "columns about the true tracks"), (True, "columns about leave-one-radar-out tracks")):
        t0 = time.perf_counter()
        e, c = true_leg_mc(plots, truth, runs if not loo else runs // 2, loo)
        print(f"  {what}, {len(e)} runs, {time.perf_counter() - t0:.0f} s; {nees_line(e, c)}")
        variance_table(e, c)


# --- Cramér–Rao bound from a numerical Jacobian of the nonlinear measurement model ------------
CRB_STEP = (1.0, 1e-2, 1e-6, 1.0, 1e-6, 1e-3)  # x0 [m], v0 [m/s], λ [rad], b [m], g [1], τ [s]


def _measure(p: np.ndarray, stamp: np.ndarray, k: np.ndarray, tc: float) -> np.ndarray:
    """(N, 2) range, azimuth of plots of radars k stamped `stamp` for one leg's parameters p =
    (x0, v0, λ, b, g, τ) (4 + 4M,): measured at t = stamp − τ_k, at x = x0 + v0 (t − tc),
    range (1 + g_k)|x − s_k| + b_k, azimuth φ + λ_k."""
    m = len(NET)
    lam, b, g, tau = (p[4 + j * m:4 + (j + 1) * m][k] for j in range(4))
    d = p[0:2] + p[2:4] * (stamp - tau - tc)[:, None] - NET.sites[k]
    return np.stack(((1.0 + g) * np.hypot(d[:, 0], d[:, 1]) + b, np.arctan2(d[:, 0], d[:, 1]) + lam), axis=1)


def crb_fisher(plots: PlotBatch, truth, theta: np.ndarray) -> np.ndarray:
    """(legs, 4 + 4M, 4 + 4M) Fisher information of every true straight leg about (x0, v0, θ), from
    central differences of _measure at the truth; independent of core.gls."""
    m = len(NET)
    steps = np.repeat(CRB_STEP, [2, 2, m, m, m, m])
    sigma = np.stack((NET.sigma_range, NET.sigma_azimuth), axis=1)
    out = []
    for one, _ in straight_legs(plots, truth):
        stamp, k = plots.time[one], plots.radar[one]
        t, tc = stamp - theta[3 * m + k], stamp.mean()
        v0 = np.polyfit(t - tc, truth.position[one], 1)[0]
        p = np.r_[np.mean(truth.position[one] - v0 * (t - tc)[:, None], axis=0), v0, theta]
        jac = np.empty((len(one), 2, p.size))
        for j, h in enumerate(steps):
            dp = np.zeros(p.size)
            dp[j] = h
            diff = _measure(p + dp, stamp, k, tc) - _measure(p - dp, stamp, k, tc)
            diff[:, 1] = np.mod(diff[:, 1] + np.pi, 2 * np.pi) - np.pi
            jac[:, :, j] = diff / (2 * h)
        jac = (jac / sigma[k][:, :, None]).reshape(-1, p.size)
        out.append(jac.T @ jac)
    return np.array(out)


def crb_sigma_lambda(fisher: np.ndarray, kinds) -> np.ndarray:
    """(M,) CRB σ(λ) [rad] with `kinds` estimated: each leg's motion eliminated, legs added, λ block
    of the (Jacobi-scaled) pseudo-inverse (the common τ is a null direction; λ is gauge-free)."""
    m = len(NET)
    sel = np.r_[np.arange(4), np.concatenate([4 + KINDS.index(kd) * m + np.arange(m) for kd in kinds])]
    f = fisher[:, sel[:, None], sel]
    mm, ml, ll = f[:, :4, :4], f[:, :4, 4:], f[:, 4:, 4:]
    info = (ll - np.swapaxes(ml, 1, 2) @ np.linalg.pinv(mm, hermitian=True) @ ml).sum(axis=0)
    d = np.sqrt(np.diag(info))
    cov = np.linalg.pinv(info / np.outer(d, d), rcond=1e-13, hermitian=True) / np.outer(d, d)
    return np.sqrt(np.diag(cov)[:m])


def part4(targets: int, duration: float) -> None:
    print(f"Part 4: cost on λ, Cramér–Rao bound of the nonlinear model (numerical Jacobian, per-leg x0, v0), "
          f"{targets} aircraft, {duration:.0f} s, seed 3")
    for biased in (False, True):
        plots, truth = simulate(scenario(targets, duration, 3, biased=biased))
        theta = np.r_[LAM, B, G, TAU] if biased else np.r_[LAM, np.zeros(3 * len(NET))]
        fisher = crb_fisher(plots, truth, theta)
        base = crb_sigma_lambda(fisher, SETS[0])
        print(f"  {'biased (b, g, τ of the table)' if biased else 'bias-free'} true legs ({len(fisher)}):")
        for kinds in SETS[:1] + [("azimuth_bias", "range_bias"), ("azimuth_bias", "range_gain"),
                                 ("azimuth_bias", "time_bias")] + SETS[1:]:
            s = crb_sigma_lambda(fisher, kinds)
            core = np.sqrt(np.diag(reference_information(NET, plots, truth, -np.inf, np.inf, LAM, kinds).covariance))
            print(f"    {label(kinds):>8}: CRB σ(λ)/σ(λ; λ only) {np.array2string(s / base, precision=4)}; "
                  f"CRB / core's true-leg GLS {np.array2string(s / core, precision=4)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--targets", type=int, default=40)
    ap.add_argument("--duration", type=float, default=1500.0)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--save", help="npz file for the Monte Carlo errors and covariances (written as runs finish)")
    ap.add_argument("--mc-targets", type=int, default=12)
    ap.add_argument("--mc-duration", type=float, default=600.0)
    ap.add_argument("--tl-targets", type=int, default=20, help="part 3's scenario")
    ap.add_argument("--tl-duration", type=float, default=900.0)
    ap.add_argument("--skip-part1", action="store_true")
    ap.add_argument("--skip-mc", action="store_true")
    ap.add_argument("--true-leg-runs", type=int, default=4000, help="part 3 (0: skip); half as many about LOO tracks")
    ap.add_argument("--skip-crb", action="store_true")
    a = ap.parse_args()
    if not a.skip_part1:
        part1(a.targets, a.duration)
    if not a.skip_mc:
        part2(a.runs, a.mc_targets, a.mc_duration, a.workers, a.save)
    if a.true_leg_runs:
        part3(a.true_leg_runs, a.tl_targets, a.tl_duration)
    if not a.skip_crb:
        part4(a.targets, a.duration)


if __name__ == "__main__":
    main()
