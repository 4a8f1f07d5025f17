"""Decode speed of the bag reader: write ≥ 1 M plots (RadarPlotArray of 100) to a temp bag,
then time reading them back (MCAP parsing + decompression + CDR decoding), in plots/s.

Run: python bench/bench_bag_decode.py [--plots N] [--mixed]
(--mixed: radar ids of different lengths inside each message, the slower general path).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagWriter, open_bag


def write_bag(path: Path, n_plots: int, per_msg: int, mixed: bool, compression: str) -> None:
    rng = np.random.default_rng(0)
    ids = np.array(["TOLMACHEVO_1", "EAST_225"]) if mixed else np.array(["TOLMACHEVO_1"])
    targets = np.array([f"{a:06X}" for a in rng.integers(0, 1 << 24, 500)])
    with BagWriter(path, compression=compression) as w:
        for k in range(n_plots // per_msg):
            t = 1.7e9 + k * 0.05 + np.arange(per_msg) * 1e-4
            w.write_plots("/radar_plots", int(t[-1] * 1e9), t, rng.choice(ids, per_msg),
                          rng.choice(targets, per_msg), rng.uniform(1e3, 4e5, per_msg),
                          rng.uniform(0, 2 * np.pi, per_msg))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plots", type=int, default=1_000_000)
    ap.add_argument("--per-message", type=int, default=100)
    ap.add_argument("--mixed", action="store_true")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench"
        t0 = time.perf_counter()
        write_bag(bag, args.plots, args.per_message, args.mixed, args.compression)
        t_write = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
        t0 = time.perf_counter()
        reader = open_bag(bag)
        n = sum(len(m.plots) for m in reader.plot_messages())
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        data = cdr.encode_plot_array(np.zeros(args.per_message, np.int64),
                                     np.full(args.per_message, "TOLMACHEVO_1"),
                                     np.full(args.per_message, "3C660C"),
                                     np.ones(args.per_message), np.ones(args.per_message))
        reps = max(args.plots // args.per_message, 1)
        for _ in range(reps):
            cdr.decode_plot_array(data)
        t_cdr = time.perf_counter() - t0
    print(f"wrote {args.plots} plots ({args.compression}, {size / 1e6:.1f} MB) in {t_write:.2f} s "
          f"= {args.plots / t_write:,.0f} plots/s")
    print(f"read+decode {n} plots in {t_read:.2f} s = {n / t_read:,.0f} plots/s "
          f"({'mixed' if args.mixed else 'uniform'} layout, {args.per_message} plots/message)")
    print(f"CDR decode alone: {reps * args.per_message / t_cdr:,.0f} plots/s")


if __name__ == "__main__":
    main()
