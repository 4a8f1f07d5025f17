"""CAT021 reports per second through the ASTERIX bridge's reference path (target ≥ 20 000 /s).

Input: synthetic CAT021 edition 2.x datagrams (io.cat021.encode_block: 010, 040, 071, 131, 080,
090, 210 per record, as an ADS-B ground station sends them; `--per-block` reports per datagram),
plus the real recording cat21_re.ast appended once per burst (richer records: RE, 295, 074…).
Stages, as asterix_bridge runs them per 20 ms socket drain: framing, the FSPEC walk and item
extraction, time/geodesy/σ conversion, CDR of ReferencePlotArray, and (when rclpy and
radar_bias_msgs are importable) rclpy publish with the plot QoS. The asterix-decoder package's
parse of the same datagrams is printed for comparison.

    python bench/bench_cat021.py [--blocks 2000] [--per-block 20] [--burst 20] [--no-ros]
"""

from __future__ import annotations

import argparse
import datetime as dt
import time
from pathlib import Path

import numpy as np
from _common import print_bridge_stages

from radar_bias_ros.io import asterix as ax
from radar_bias_ros.io import cat021 as c21
from radar_bias_ros.io import cdr
from radar_bias_ros.io.config import load_config

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "asterix" / "cat21_re.ast"


def datagrams(blocks: int, per_block: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(blocks):
        n = per_block
        out.append(c21.encode_block("2", 0, 1, rng.integers(0, 1 << 24, n), 44.5 + rng.normal(size=n),
                                    16.0 + rng.normal(size=n), 30000 + i * 0.05 + rng.uniform(0, 0.05, n),
                                    rng.integers(7, 11, n)))
    return out


def run(payloads: list[bytes], cfg, burst: int, publish) -> tuple[float, int, int]:
    plots = ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources, dedupe=False)
    refs = c21.Cat021ToReferences(ax.geometry_from_config(cfg), {None: "ADSB"}, "2",
                                  date=dt.date(2026, 12, 15), dedupe=False)
    t0 = time.perf_counter()
    for chunk in ax.chunked(payloads, burst):
        blocks: list = []
        plots.process_many([ax.Datagram(p) for p in chunk], blocks)
        out = refs.process_blocks(blocks)
        if publish is not None and len(out):
            publish(cdr.encode_reference_columns(out))
    return time.perf_counter() - t0, refs.counts["cat021_records"], refs.counts["references"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", type=int, default=2000)
    ap.add_argument("--per-block", type=int, default=20)
    ap.add_argument("--burst", type=int, default=20, help="datagrams per drain (20 × 20 = 400 reports / 20 ms)")
    ap.add_argument("--no-ros", action="store_true")
    args = ap.parse_args()
    cfg = load_config(ROOT / "config" / "asterix_sample.yaml")
    payloads = datagrams(args.blocks, args.per_block)
    if REAL.is_file():
        payloads = [p for i, p in enumerate(payloads) for p in ([p, REAL.read_bytes()] if i % args.burst == 0 else [p])]
    try:
        import asterix

        t0 = time.perf_counter()
        n = sum(len(asterix.parse(p, verbose=False)) for p in payloads)
        print(f"asterix.parse alone (2.6 dicts):   {n / (time.perf_counter() - t0):10,.0f} CAT021 records/s")
    except ImportError:
        pass
    print_bridge_stages(lambda publish: run(payloads, cfg, args.burst, publish), "CAT021", "reports",
                        "ReferencePlotArray", "adsb/plots", "bench_cat021", ros=not args.no_ros)


if __name__ == "__main__":
    main()
