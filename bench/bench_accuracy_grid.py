"""Benchmark: the eq. 8 accuracy map on a 1000×1000 grid vs the general GLS cell by cell.

Network: the 4 Novosibirsk radars at (0,0), (1,−2), (225,33), (25,380) km, σr = 70 m,
σφ = 0.0014 rad, N = 20 plots each. Prints the grid time (target < 0.5 s on 2 cores), the
cell-by-cell general GLS time measured on a subgrid and scaled to the full grid, and the ratio
(target ≥ 50×). Run: python bench/bench_accuracy_grid.py [--n 1000] [--sub 20] [--workers 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from radar_bias_ros.core.closed_form import accuracy_grid, general_gls_covariance
from radar_bias_ros.core.network import Network, Radar

SITES_KM = [(0.0, 0.0), (1.0, -2.0), (225.0, 33.0), (25.0, 380.0)]
NETWORK = Network(tuple(Radar(f"R{k + 1}", 1e3 * x, 1e3 * y, 70.0, 0.0014, 10.0, 20)
                        for k, (x, y) in enumerate(SITES_KM)))


def best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="grid cells per side")
    ap.add_argument("--sub", type=int, default=20, help="subgrid side for the cell-by-cell GLS")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    x = np.linspace(-300e3, 600e3, a.n)
    y = np.linspace(-300e3, 700e3, a.n)
    accuracy_grid(NETWORK, x[:10], y[:10])  # warm-up
    t_grid = best_of(lambda: accuracy_grid(NETWORK, x, y, workers=a.workers), 5)
    t_grid1 = best_of(lambda: accuracy_grid(NETWORK, x, y, workers=1), 3)
    j, _ = accuracy_grid(NETWORK, x, y, workers=a.workers)

    xs, ys = x[:: a.n // a.sub][: a.sub], y[:: a.n // a.sub][: a.sub]
    t = time.perf_counter()
    ref = np.array([[np.trace(general_gls_covariance(NETWORK, (xi, yi))) for xi in xs] for yi in ys])
    t_cell = (time.perf_counter() - t) / ref.size
    j_sub = accuracy_grid(NETWORK, xs, ys)[0]
    finite = np.isfinite(ref)
    err = np.max(np.abs(j_sub[finite] - ref[finite]) / ref[finite])
    t_full = t_cell * a.n * a.n

    print(f"grid {a.n}x{a.n}, M={len(NETWORK)}: eq. 8 map {t_grid:.3f} s with {a.workers} workers "
          f"({t_grid1:.3f} s with 1); {np.sum(~np.isfinite(j))} cells not observable")
    print(f"general GLS cell by cell: {1e6 * t_cell:.0f} µs/cell on a {a.sub}x{a.sub} subgrid "
          f"→ {t_full:.0f} s for the full grid")
    print(f"ratio {t_full / t_grid:.0f}x; max relative |J_eq8 − J_GLS| on the subgrid {err:.1e}")


if __name__ == "__main__":
    main()
