"""Throughput of the estimation core (OnlineEstimator: segmenter + GLS + window) on simulated traffic.

Network and estimator settings from config/novosibirsk.yaml (bias_estimator section). Two kinds of
traffic, each fed as the radars send it (one batch per radar per scan sector, scan_batches):
  turning: --targets aircraft, --duration s, turn_fraction 0.3, 1 % gross errors;
  straight: the same fleet flying straight legs joined by instant heading changes, no gross errors.
Prints plots/s of OnlineEstimator.add_columns (what the node and `radar-bias estimate` call per
message: validation + segmenter + GLS + window), of OnlineEstimator.add (the core without the
id/plot validation) and of pipeline.estimate, wall and CPU time (best of --repeat), the
accuracy against truth and against the true-leg reference σ; --profile adds cProfile (own time).

Before/after the batched segmenter (same machine, 2 vCPUs with another benchmark running, so
±15 %): add_columns turning 37 000 -> ~75 000 plots/s, straight 52 000 -> ~100 000 plots/s
(c5264b1 vs the batched splitter; segments and λ̂ bit-identical).

Usage: python bench/bench_pipeline.py [--targets 220] [--duration 1800] [--profile] [--repeat 3]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator  # noqa: E402
from radar_bias_ros.core.pipeline import estimate  # noqa: E402
from radar_bias_ros.core.simulator import Scenario, reference_information, scan_batches, simulate  # noqa: E402
from radar_bias_ros.io.config import load_config  # noqa: E402

CONFIG = ROOT / "config" / "novosibirsk.yaml"
BIAS_DEG = [0.3, -0.2, 0.25, -0.35]


def traffic(net, kind: str, targets: int, duration: float, seed: int):
    """(plots, truth) of one traffic kind."""
    turning = kind == "turning"
    sc = Scenario(net, np.radians(BIAS_DEG), n_targets=targets, duration=duration,
                  turn_fraction=0.3 if turning else 0.0, gross_error_probability=0.01 if turning else 0.0,
                  seed=seed)
    return simulate(sc)


def feed(net, settings, batches, ids=None) -> tuple[OnlineEstimator, float, float]:
    """Feed every batch through add_columns (radar ids as strings, as a message carries them),
    or through add (PlotBatch with radar indices) when ids is None. Returns (estimator, wall, CPU)."""
    est = OnlineEstimator(net, settings)
    t, c = time.perf_counter(), time.process_time()
    if ids is None:
        for b in batches:
            est.add(b)
    else:
        for b, rid in zip(batches, ids):
            est.add_columns(b.time, rid, b.target, b.range, b.azimuth)
    est.flush()
    return est, time.perf_counter() - t, time.process_time() - c


def best(n: int, net, settings, batches, ids=None) -> tuple[OnlineEstimator, float, float]:
    runs = [feed(net, settings, batches, ids) for _ in range(n)]
    return runs[-1][0], min(r[1] for r in runs), min(r[2] for r in runs)


def profile(net, settings, batches, ids, top: int = 25) -> str:
    prof = cProfile.Profile()
    prof.enable()
    feed(net, settings, batches, ids)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return "\n".join(out.getvalue().splitlines()[4:])


def run_kind(net, settings, kind: str, args) -> None:
    t = time.perf_counter()
    plots, truth = traffic(net, kind, args.targets, args.duration, args.seed)
    t_sim = time.perf_counter() - t
    batches = [b for _, b in scan_batches(plots, net)]
    ids_arr = np.array(net.radar_ids)
    ids = [ids_arr[b.radar] for b in batches]
    n = len(plots)
    print(f"\n== {kind}: {n} plots, {len(batches)} messages ({n / len(batches):.1f} plots/message), "
          f"simulated in {t_sim:.1f} s")
    for name, use_ids in (("OnlineEstimator.add_columns", ids), ("OnlineEstimator.add", None)):
        est, wall, cpu = best(args.repeat, net, settings, batches, use_ids)
        print(f"{name:28s} {wall:6.2f} s  {n / wall:10.0f} plots/s  ({n / cpu:.0f} plots per CPU s; "
              f"best of {args.repeat})")
    t = time.perf_counter()
    sol_p, _ = estimate(net, batches, settings.segmenter, window_length=settings.window_length,
                        estimate=settings.estimate)
    t_p = time.perf_counter() - t
    print(f"pipeline.estimate            {t_p:6.2f} s  {n / t_p:10.0f} plots/s")
    sol = est.solve()
    stats = est.segmenter.stats
    print("segmenter stats", dict(sorted(stats.items())))
    lam = np.radians(BIAS_DEG)
    ref = reference_information(net, plots, truth, -np.inf, np.inf, kinds=settings.estimate)  # the same model
    sd, sd_ref = np.sqrt(np.diag(sol.covariance)), np.sqrt(np.diag(ref.covariance))
    print(f"segments in window {sol.segment_count}, plots {sol.plot_count}")
    print("λ̂ [rad]        ", np.array2string(sol.azimuth_bias, precision=17))
    print("λ̂ − λ [σ]      ", np.round((sol.azimuth_bias - lam) / sd, 2))
    print("σ / σ_reference", np.round(sd / sd_ref, 3))
    if args.profile:
        print("profile (by own time):")
        print(profile(net, settings, batches, ids))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=220)
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=2, help="timed passes per traffic kind (best is shown)")
    ap.add_argument("--kind", choices=("turning", "straight", "both"), default="both")
    ap.add_argument("--profile", action="store_true", help="cProfile one pass per traffic kind")
    ap.add_argument("--estimate", default="", help="bias kinds, comma separated [config: all four]")
    args = ap.parse_args()
    cfg = load_config(CONFIG, node_name="bias_estimator")
    settings = EstimatorSettings.from_parameters(cfg.parameters)
    if args.estimate:
        settings = replace(settings, estimate=args.estimate.split(","))
    print(f"estimating {', '.join(settings.estimate)}")
    for kind in (("turning", "straight") if args.kind == "both" else (args.kind,)):
        run_kind(cfg.network, settings, kind, args)


if __name__ == "__main__":
    main()
