"""Offline estimate throughput: `radar-bias estimate` over a bag of ≥ 1 M plots, end to end.

Simulates the Novosibirsk network (config/novosibirsk.yaml) with many aircraft for an hour,
writes it as a bag (radar-bias simulate) in a temp dir, then times the estimate command's
function (commands.estimate.estimate_bag: MCAP parsing + decompression + CDR decoding +
OnlineEstimator, exactly what the CLI runs), and prints plots/s against the 100 000 plots/s
target, split into decode and estimator time. A decode-only pass and, with --profile, the
estimator's most expensive functions (cProfile, by own time) show where the time goes.

Run: .venv/bin/python bench/bench_offline_estimate.py [--targets 500] [--duration 3600] [--profile]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _common import CONFIG, add_scenario_arguments, offline_scenario, profile_estimate  # noqa: E402

from radar_bias_ros.commands import simulate as sim  # noqa: E402
from radar_bias_ros.commands.estimate import estimate_bag, estimator_settings  # noqa: E402
from radar_bias_ros.io.bag import open_bag  # noqa: E402
from radar_bias_ros.io.config import load_config  # noqa: E402

TARGET_RATE = 100_000.0  # plots/s, issue 4


def make_bag(path: Path, targets: int, duration: float) -> dict:
    cfg, scenario, sectors = offline_scenario(targets, duration, seed=1)
    return sim.write_bag(cfg, scenario, sectors, path, "/radar_plots")


def decode_only(bag: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    n = sum(len(m.plots) for m in open_bag(bag).plot_messages())
    return n, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scenario_arguments(ap, 500, 3600.0)
    ap.add_argument("--profile", action="store_true", help="also profile the estimator (cProfile)")
    ap.add_argument("--cli", action="store_true", help="also time the radar-bias estimate process")
    args = ap.parse_args()
    cfg = load_config(CONFIG, node_name="bias_estimator")
    settings = estimator_settings(cfg.parameters)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench"
        t0 = time.perf_counter()
        doc = make_bag(bag, args.targets, args.duration)
        t_sim = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
        print(f"bag: {doc['plots']:,} plots in {doc['messages']:,} messages ({doc['plots'] / doc['messages']:.1f} "
              f"plots/message), {size / 1e6:.1f} MB; simulated and written in {t_sim:.1f} s")
        n, t_dec = decode_only(bag)
        print(f"decode only (mcap + zstd + CDR → columns): {n / t_dec:,.0f} plots/s ({t_dec:.2f} s)")
        t0 = time.perf_counter()
        res = estimate_bag(bag, cfg.network, settings, progress=False)
        wall = time.perf_counter() - t0
        rate = res.plots / wall
        verdict = "meets" if rate >= TARGET_RATE else "MISSES"
        print(f"estimate end to end: {res.plots:,} plots in {wall:.2f} s = {rate:,.0f} plots/s "
              f"({verdict} the {TARGET_RATE:,.0f} plots/s target)")
        print(f"  where the time goes: reading+decoding {res.decode_s:.2f} s ({res.decode_s / wall:.0%}), "
              f"estimator (OnlineEstimator.add_columns/flush) {res.estimate_s:.2f} s ({res.estimate_s / wall:.0%}); "
              f"estimator alone {res.plots / res.estimate_s:,.0f} plots/s")
        sol = res.solution
        print(f"  result: {sol.segment_count} segments in window, {sol.plot_count} plots, "
              f"λ̂ [mrad] = {', '.join(f'{v * 1e3:+.4f}' for v in sol.azimuth_bias)}")
        if args.cli:
            t0 = time.perf_counter()
            subprocess.run([str(Path(sys.executable).parent / "radar-bias"), "estimate", str(bag), "--config",
                            str(CONFIG), "--json", "--quiet"], check=True, capture_output=True)
            t_cli = time.perf_counter() - t0
            print(f"radar-bias estimate process (with interpreter start-up): {t_cli:.2f} s = "
                  f"{res.plots / t_cli:,.0f} plots/s")
        if args.profile:
            profile_estimate(bag, top=20)


if __name__ == "__main__":
    main()
