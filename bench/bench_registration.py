"""Full radar registration (λ, b, g, τ): honesty of the reported covariance, and what it costs.

Network: config/novosibirsk.yaml (4 radars). Truth: λ = (0.3, −0.2, 0.25, −0.35)°,
b = (150, −100, 200, −150) m, g = (1, −2, 0.5, 2)·10⁻⁴, τ = (0.5, −0.3, 0.8, 0) s.

Part 1 (--targets 40, --duration 1500, seed 3; the issue's scenario): for each set of kinds,
λ̂ error/σ, σ(λ) against the oracle of the same model (GLS over the simulator's TRUE straight
legs, simulator.reference_information), and the cost σ(λ; kinds)/σ(λ; λ only) on the oracle.
Also how optimistic the paper's eq. 8 accuracy map (λ only) is once b, g, τ are estimated too:
J = tr P_λλ of one segment per radar pair through a point, λ-only vs full model.

Part 2 (Monte Carlo, --runs, each a new seed, --mc-targets aircraft over --mc-duration s):
the OnlineEstimator with all four kinds (as the node and `radar-bias estimate` run it). For the
estimable parameters θ_e = (λ, b, g, τ_k − τ_1) (15 of them): NEES eᵀP⁻¹e averaged over runs
against its 95 % band (χ²(15R)/R quantiles), and per parameter the empirical variance of the
error against the mean reported variance; σ(λ)/oracle averaged over runs.

Usage: python bench/bench_registration.py [--runs 200] [--skip-part1] [--skip-mc]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator  # noqa: E402
from radar_bias_ros.core.gls import segment_information  # noqa: E402
from radar_bias_ros.core.information import solve_information  # noqa: E402
from radar_bias_ros.core.model import KINDS, BiasModel  # noqa: E402
from radar_bias_ros.core.plots import PlotBatch  # noqa: E402
from radar_bias_ros.core.simulator import Scenario, reference_information, scan_batches, simulate  # noqa: E402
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


def part2(runs: int, targets: int, duration: float) -> None:
    print(f"Part 2: Monte Carlo, {runs} runs of {targets} aircraft over {duration:.0f} s, all four kinds")
    errors, covs, ratio = [], [], []
    t0 = time.perf_counter()
    for r in range(runs):
        plots, truth = simulate(scenario(targets, duration, 1000 + r))
        sol = run_estimator(plots, KINDS)
        th, p = estimable(sol)
        errors.append(th - TRUE_E)
        covs.append(p)
        ref = reference_information(NET, plots, truth, -np.inf, np.inf, LAM, KINDS)
        ratio.append(np.sqrt(np.diag(sol.covariance) / np.diag(ref.covariance)))
    e, c = np.array(errors), np.array(covs)
    nees = np.einsum("ri,rij,rj->r", e, np.linalg.inv(c), e)
    n = e.shape[1]
    lo, hi = chi2.ppf([0.025, 0.975], n * runs) / runs
    print(f"  {time.perf_counter() - t0:.0f} s; mean NEES {nees.mean():.2f} (dim {n}), 95 % band [{lo:.2f}, {hi:.2f}]: "
          f"{'inside' if lo <= nees.mean() <= hi else 'OUTSIDE'}")
    emp = e.var(axis=0, ddof=0) + 0.0 * e.mean(axis=0)
    mse = (e ** 2).mean(axis=0)
    rep = np.array([np.diag(x) for x in c]).mean(axis=0)
    print("  parameter   mean err/σ   empirical var / reported   (mse / reported)")
    for name, m_, v, q in zip(NAMES, e.mean(axis=0) / np.sqrt(rep), emp / rep, mse / rep):
        print(f"  {name:>9}   {m_:+9.3f}   {v:8.3f}   ({q:.3f})")
    print(f"  worst variance ratio {np.max(np.abs(emp / rep - 1)):.3f} off 1 "
          f"(sampling error of a variance over {runs} runs ≈ {np.sqrt(2 / runs):.3f})")
    print(f"  σ(λ)/oracle over runs: mean {np.array2string(np.mean(ratio, axis=0), precision=3)}, "
          f"range [{np.min(ratio):.3f}, {np.max(ratio):.3f}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--targets", type=int, default=40)
    ap.add_argument("--duration", type=float, default=1500.0)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--mc-targets", type=int, default=20)
    ap.add_argument("--mc-duration", type=float, default=900.0)
    ap.add_argument("--skip-part1", action="store_true")
    ap.add_argument("--skip-mc", action="store_true")
    a = ap.parse_args()
    if not a.skip_part1:
        part1(a.targets, a.duration)
    if not a.skip_mc:
        part2(a.runs, a.mc_targets, a.mc_duration)


if __name__ == "__main__":
    main()
