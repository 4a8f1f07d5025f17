"""Decode speed of the bag reader: write ≥ 1 M plots (RadarPlotArray of 100) to a temp bag,
then time reading them back (MCAP parsing + decompression + CDR decoding), in plots/s, by both
routes: plot_messages (a PlotMessage per message) and plot_groups (runs of messages as arrays,
what `radar-bias estimate` reads), each also cut into estimate's groups of 512 messages with
the per-message arguments of MergedEstimator.add_many_columns built (the reading+grouping
share of an estimate run). CPU seconds of this process (the fair figure on a shared machine).

Run: python bench/bench_bag_decode.py [--plots N] [--per-message K] [--mixed] [--bag BAG]
(--mixed: radar ids of different lengths inside each message, the slower general path;
--bag: read an existing bag instead, e.g. build/bench_cache/v1_t600_d7200_real).

Measured on that bag (2.46 M plots, 169 817 messages of 4–25 plots, 4 topics, 160 chunks),
shared 2-core machine: reading + grouping as estimate does it 4.78 CPU s before the group path
(54f07fa: plot_messages, 512 PlotMessages concatenated per group), 1.68 CPU s now.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from radar_bias_ros.commands.estimate import GROUP, _groups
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


def _messages(bag: Path) -> int:
    return sum(len(m.plots) for m in open_bag(bag).plot_messages())


def _groups_only(bag: Path) -> int:
    return sum(len(g.columns) for g in open_bag(bag).plot_groups())


def _messages_grouped(bag: Path) -> int:
    """main's estimate before the group path: PlotMessages concatenated 512 at a time."""
    n, group = 0, []
    for m in open_bag(bag).plot_messages():
        group.append(m)
        if len(group) == GROUP:
            n += _old_arguments(group)
            group = []
    return n + (_old_arguments(group) if group else 0)


def _old_arguments(group: list) -> int:
    cols = cdr.PlotColumns.concatenate([m.plots for m in group])
    _ = ([len(m.plots) for m in group], [m.log_time_ns * 1e-9 for m in group], [m.topic for m in group],
         [m.plots.header_stamp_ns * 1e-9 for m in group], cols.time)
    return len(cols)


def _groups_grouped(bag: Path) -> int:
    """estimate's path: plot_groups cut by estimate._groups, add_many_columns' arguments built."""
    n = 0
    for g in _groups(None, None, open_bag(bag).plot_groups(), None, GROUP):
        _ = (g.counts.tolist(), (g.log_time_ns * 1e-9).tolist(), g.topic.tolist(),
             (g.header_stamp_ns * 1e-9).tolist(), g.columns.time)
        n += len(g.columns)
    return n


ROUTES = (("plot_messages", _messages), ("plot_groups", _groups_only),
          ("plot_messages + groups of 512 (main before)", _messages_grouped),
          ("plot_groups + estimate._groups (estimate now)", _groups_grouped))


def _read(bag: Path, label: str) -> None:
    for name, route in ROUTES:
        c0, t0 = time.process_time(), time.perf_counter()
        n = route(bag)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        print(f"read+decode {n} plots by {name}: {cpu:.2f} CPU s ({wall:.2f} s wall) = {n / cpu:,.0f} plots/CPU-s "
              f"({label})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plots", type=int, default=1_000_000)
    ap.add_argument("--per-message", type=int, default=100)
    ap.add_argument("--mixed", action="store_true")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    ap.add_argument("--bag", type=Path, default=None, help="read this bag instead of writing one")
    args = ap.parse_args()
    if args.bag is not None:
        _read(args.bag, str(args.bag))
        return
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench"
        t0 = time.perf_counter()
        write_bag(bag, args.plots, args.per_message, args.mixed, args.compression)
        t_write = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
        print(f"wrote {args.plots} plots ({args.compression}, {size / 1e6:.1f} MB) in {t_write:.2f} s "
              f"= {args.plots / t_write:,.0f} plots/s")
        _read(bag, f"{'mixed' if args.mixed else 'uniform'} layout, {args.per_message} plots/message")
    t0 = time.perf_counter()
    data = cdr.encode_plot_array(np.zeros(args.per_message, np.int64), np.full(args.per_message, "TOLMACHEVO_1"),
                                 np.full(args.per_message, "3C660C"), np.ones(args.per_message),
                                 np.ones(args.per_message))
    reps = max(args.plots // args.per_message, 1)
    for _ in range(reps):
        cdr.decode_plot_array(data)
    t_cdr = time.perf_counter() - t0
    print(f"CDR decode alone (one message at a time): {reps * args.per_message / t_cdr:,.0f} plots/s")


if __name__ == "__main__":
    main()
