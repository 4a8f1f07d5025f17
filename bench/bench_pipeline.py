"""Throughput of the offline pipeline core (Segmenter + InformationWindow) on simulated traffic.

Prints plots/s for: simulation, scan batching, and estimation (segmentation + GLS + window),
and the accuracy of the result against truth and against the true-leg reference σ.
Usage: python bench/bench_pipeline.py [--targets 200] [--duration 1800] [--turn-fraction 0.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.pipeline import estimate
from radar_bias_ros.core.segmenter import SegmenterConfig
from radar_bias_ros.core.simulator import Scenario, reference_information, scan_batches, simulate

SITES_KM = [(0.0, 0.0, 5.0), (1.0, -2.0, 5.0), (225.0, 33.0, 10.0), (25.0, 380.0, 10.0)]
BIAS_DEG = [0.3, -0.2, 0.25, -0.35]


def novosibirsk() -> Network:
    return Network(tuple(Radar(f"R{i + 1}", x * 1e3, y * 1e3, 70.0, 0.0014, period)
                         for i, (x, y, period) in enumerate(SITES_KM)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=200)
    ap.add_argument("--duration", type=float, default=1800.0)
    ap.add_argument("--turn-fraction", type=float, default=0.3)
    ap.add_argument("--gross", type=float, default=0.01, help="gross error probability")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    net = novosibirsk()
    lam = np.radians(BIAS_DEG)
    sc = Scenario(net, lam, n_targets=args.targets, duration=args.duration, turn_fraction=args.turn_fraction,
                  gross_error_probability=args.gross, seed=args.seed)
    t = time.perf_counter()
    plots, truth = simulate(sc)
    t_sim = time.perf_counter() - t
    t = time.perf_counter()
    batches = [b for _, b in scan_batches(plots, net)]
    t_batch = time.perf_counter() - t
    t, c = time.perf_counter(), time.process_time()
    sol, stats = estimate(net, batches, SegmenterConfig())
    t_est, c_est = time.perf_counter() - t, time.process_time() - c
    n = len(plots)
    print(f"plots {n}, batches {len(batches)} ({n / len(batches):.1f} plots/batch)")
    print(f"simulate   {t_sim:7.2f} s  {n / t_sim:12.0f} plots/s")
    print(f"batching   {t_batch:7.2f} s  {n / t_batch:12.0f} plots/s")
    print(f"estimate   {t_est:7.2f} s  {n / t_est:12.0f} plots/s  ({n / c_est:.0f} plots per CPU second)")
    print("stats", dict(sorted(stats.items())))
    ref = reference_information(net, plots, truth, -np.inf, np.inf)
    sd, sd_ref = np.sqrt(np.diag(sol.covariance)), np.sqrt(np.diag(ref.covariance))
    print("λ̂ − λ [σ]      ", np.round((sol.azimuth_bias - lam) / sd, 2))
    print("σ / σ_reference", np.round(sd / sd_ref, 3))
    print("σ [deg]        ", np.round(np.degrees(sd), 5))


if __name__ == "__main__":
    main()
