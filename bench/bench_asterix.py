"""CAT048 records per second through the ASTERIX bridge's pipeline (target ≥ 20 000 /s).

Input: the real sample recording cat_034_048.pcap of asterix-decoder (100 datagrams, 128 CAT048
records of 7 radars), replayed `--repeat` times with duplicate removal off, so every record
goes the whole way: framing check, asterix.parse, extraction, slant → plane Π conversion,
per-radar grouping, CDR serialisation of RadarPlotArray, and (when rclpy and radar_bias_msgs are
importable) rclpy publish on `radar_plots` with the plot QoS, as asterix_bridge does.

    python bench/bench_asterix.py [--repeat 200] [--burst 100] [--no-ros]
Prints one line per stage set: records/s and plots/s.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import asterix
from _common import print_bridge_stages

from radar_bias_ros.io import asterix as ax
from radar_bias_ros.io import cdr
from radar_bias_ros.io.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def run(datagrams, cfg, repeat: int, burst: int, publish) -> tuple[float, int, int]:
    pipe = ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources, dedupe=False)
    ids = cfg.network.radar_ids
    stream = [datagrams[i % len(datagrams)] for i in range(repeat * len(datagrams))]
    t0 = time.perf_counter()
    for chunk in ax.chunked(stream, burst):
        if True:
            for k, part in ax.split_by_radar(pipe.process_many(chunk)):
                if publish is not None:
                    stamps = cdr.seconds_to_ns(part.time)
                    publish(cdr.encode_plot_array(stamps, np.full(len(part), ids[k]), part.target, part.range,
                                                  part.azimuth, header_stamp_ns=int(stamps.max())))
    return time.perf_counter() - t0, pipe.counts["cat048_records"], pipe.counts["plots"]


def decoder_only(datagrams, repeat: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    n = 0
    for _ in range(repeat):
        for d in datagrams:
            n += sum(1 for r in asterix.parse(d.payload, verbose=False) if r["category"] == 48)
    return time.perf_counter() - t0, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--burst", type=int, default=300, help=(
        "datagrams converted together; the bridge drains its socket every 20 ms, and at the 20 000 records/s "
        "target that is ~400 records, ~300 datagrams of this recording [default 300; 1 = one by one]"))
    ap.add_argument("--no-ros", action="store_true")
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "asterix_sample.yaml")
    datagrams = list(ax.read_recording(asterix.get_sample_file("cat_034_048.pcap")))
    dt, n = decoder_only(datagrams, args.repeat)
    print(f"asterix.parse alone:               {n / dt:10,.0f} CAT048 records/s")
    print_bridge_stages(lambda publish: run(datagrams, cfg, args.repeat, args.burst, publish), "CAT048", "plots",
                        "RadarPlotArray", "radar_plots", "bench_asterix", ros=not args.no_ros)


if __name__ == "__main__":
    main()
