"""`radar-bias simulate --config F --duration S --out BAG`: a synthetic scenario as a rosbag2 bag.

The scenario (core.simulator) flies --targets aircraft over the configured radars; each radar
sends one RadarPlotArray per scan sector (core.simulator.scan_batches), logged at the array's
newest plot stamp, on --topic. The bag is a rosbag2 directory (metadata.yaml version 9 and
BAG/BAG_0.mcap in the ros2 profile, io.bag.BagWriter), so `ros2 bag info/play` and Foxglove
read it. The ground truth goes beside the bag, in BAG/ground_truth.json:

    {"format": "radar_bias_ros.ground_truth", "version": 1,
     "radar_ids": [...], "azimuth_bias": [λ_k rad], "azimuth_bias_deg": [...],
     "seed": n, "scenario": {parameters of core.simulator.Scenario},
     "topic": "/radar_plots", "plots": n, "messages": n, "start_time": s, "end_time": s,
     "legs": {target_id: [{"leg": n, "start": s, "end": s, "kind": "straight"|"turn"}, ...]}}

Defaults come from the config file's `synthetic_radars` node section (true_azimuth_bias [rad],
n_targets, seed, turn_fraction, detection_probability, gross_error_probability,
sectors_per_scan, start_time), then the options given here.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

HELP = "write a synthetic scenario as a rosbag2 bag (mcap), with its ground truth"
GROUND_TRUTH = "ground_truth.json"
GROUND_TRUTH_FORMAT = "radar_bias_ros.ground_truth"
DEFAULT_START = 1.7e9  # fixed stamp of simulated t = 0 [s, epoch]: reproducible bags
CHUNK = 300.0  # simulated seconds generated at a time (bounded memory) [s]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path, help="network parameter file")
    p.add_argument("--duration", required=True, type=float, help="simulated seconds")
    p.add_argument("--out", required=True, type=Path, help="bag directory to create")
    p.add_argument("--seed", type=int, default=None, help="master seed [config synthetic_radars.seed, else 1]")
    p.add_argument("--targets", type=int, default=None, help="aircraft in the air [config n_targets, else 20]")
    p.add_argument("--turn-fraction", type=float, default=None,
                   help="share of flight time in turns, in [0, 1) [config turn_fraction, else 0]")
    p.add_argument("--true-bias", default=None, metavar="DEG,DEG,...",
                   help="true λ_k in degrees, radar_ids order [config true_azimuth_bias (rad), else 0]")
    p.add_argument("--detection-probability", type=float, default=None, help="P_D per beam crossing [1]")
    p.add_argument("--gross-error-probability", type=float, default=None, help="share of gross errors [0]")
    p.add_argument("--start-time", type=float, default=None,
                   help=f"stamp of simulated t = 0 [s, epoch; default {DEFAULT_START:.0f}]")
    p.add_argument("--topic", default="/radar_plots", help="plot topic [default /radar_plots]")
    p.add_argument("--topic-per-radar", action="store_true",
                   help="one topic per radar, TOPIC/<radar_id> (as one ASTERIX feed per radar)")
    p.add_argument("--sectors", type=int, default=None, help="messages per antenna revolution [8]")
    p.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"], help="mcap chunks")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object")


def _true_bias(args: argparse.Namespace, params: dict, m: int) -> np.ndarray:
    """(M,) true λ_k [rad]: --true-bias [deg] or the config's true_azimuth_bias [rad], else zeros."""
    if args.true_bias is not None:
        try:
            deg = [float(v) for v in str(args.true_bias).replace(" ", "").split(",") if v]
        except ValueError:
            raise ValueError(f"--true-bias: expected {m} numbers in degrees, got {args.true_bias!r}") from None
        if len(deg) != m:
            raise ValueError(f"--true-bias: expected {m} values (one per radar), got {len(deg)}")
        return np.radians(deg)
    value = params.get("true_azimuth_bias")
    if value is None:
        return np.zeros(m)
    bias = np.asarray(value, dtype=float).reshape(-1)
    if bias.shape != (m,):
        raise ValueError(f"synthetic_radars.true_azimuth_bias: expected {m} values [rad], got {len(bias)}")
    return bias


def _pick(cli, params: dict, key: str, default):
    return cli if cli is not None else params.get(key, default)


def build_scenario(args: argparse.Namespace):
    """(NetworkConfig, Scenario, sectors per scan) from the config file and the options."""
    from ..core.simulator import Scenario
    from ..io.config import load_config

    cfg = load_config(args.config, node_name="synthetic_radars")
    params = cfg.parameters
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    start = _pick(args.start_time, params, "start_time", DEFAULT_START)
    start = float(start) if start and float(start) > 0 else DEFAULT_START
    scenario = Scenario(
        network=cfg.network, azimuth_bias=_true_bias(args, params, len(cfg.network)),
        n_targets=int(_pick(args.targets, params, "n_targets", 20)), duration=float(args.duration),
        turn_fraction=float(_pick(args.turn_fraction, params, "turn_fraction", 0.0)),
        detection_probability=float(_pick(args.detection_probability, params, "detection_probability", 1.0)),
        gross_error_probability=float(_pick(args.gross_error_probability, params, "gross_error_probability", 0.0)),
        seed=int(_pick(args.seed, params, "seed", 1)), t0=start)
    sectors = int(_pick(args.sectors, params, "sectors_per_scan", 8))
    if sectors < 1:
        raise ValueError(f"--sectors must be at least 1, got {sectors}")
    return cfg, scenario, sectors


def scenario_parameters(sc) -> dict:
    """The Scenario's parameters as JSON values (SI units: m, m/s, s, rad/s)."""
    return {"n_targets": sc.n_targets, "duration": sc.duration, "area": list(sc.area),
            "speed": list(sc.speed), "leg_duration": list(sc.leg_duration),
            "turn_fraction": sc.turn_fraction, "turn_rate": list(sc.turn_rate),
            "detection_probability": sc.detection_probability,
            "gross_error_probability": sc.gross_error_probability,
            "gross_error_magnitude": sc.gross_error_magnitude, "t0": sc.t0}


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Refuse an existing bag unless --overwrite; then drop its old ground truth (BagWriter
    replaces only metadata.yaml and *.mcap, and refuses a directory with other files)."""
    if out.exists() and not overwrite:
        raise ValueError(f"{out}: already exists (choose another --out or give --overwrite)")
    truth = out / GROUND_TRUTH
    if overwrite and out.is_dir() and truth.is_file():
        others = [p for p in out.iterdir() if p.name not in (GROUND_TRUTH, "metadata.yaml") and p.suffix != ".mcap"]
        if not others:
            truth.unlink()


def write_bag(cfg, scenario, sectors: int, out: Path, topic: str, *, compression: str = "zstd",
              overwrite: bool = False, topic_per_radar: bool = False) -> dict:
    """Simulate and write the bag and BAG/ground_truth.json; returns the ground-truth document."""
    from ..core.simulator import Simulator, scan_batches
    from ..io import cdr
    from ..io.bag import BagWriter
    from ..io.progress import Progress

    _prepare_out(out, overwrite)
    network = cfg.network
    ids = np.asarray(network.radar_ids)
    legs: dict = {}
    plots = messages = 0
    t_first, t_last = math.inf, -math.inf
    meter = Progress("plots simulated")
    with BagWriter(out, compression=compression, overwrite=overwrite,
                   custom_data={"source": "radar-bias simulate", "seed": str(scenario.seed)}) as writer:
        for batch, truth in Simulator(scenario).chunks(CHUNK, until=scenario.duration):
            _merge_legs(legs, truth)
            for k, b in scan_batches(batch, network, sectors):
                stamps = cdr.seconds_to_ns(b.time)
                data = cdr.encode_plot_array(stamps, np.full(len(b), ids[k]), b.target, b.range, b.azimuth,
                                             header_stamp_ns=int(stamps.max()))
                writer.write(f"{topic}/{ids[k]}" if topic_per_radar else topic, int(stamps.max()), data,
                             cdr.PLOT_ARRAY)
                messages += 1
                plots += len(b)
                meter.update(len(b))
            if len(batch):
                t_first, t_last = min(t_first, float(batch.time.min())), max(t_last, float(batch.time.max()))
    meter.close()
    doc = {"format": GROUND_TRUTH_FORMAT, "version": 1, "radar_ids": list(network.radar_ids),
           "azimuth_bias": scenario.azimuth_bias.tolist(),
           "azimuth_bias_deg": np.degrees(scenario.azimuth_bias).tolist(),
           "seed": scenario.seed, "scenario": scenario_parameters(scenario), "sectors_per_scan": sectors,
           "topic": topic, "config": str(cfg.path), "plots": plots, "messages": messages,
           "start_time": t_first if plots else None, "end_time": t_last if plots else None,
           "legs": _legs_as_lists(legs)}
    (out / GROUND_TRUTH).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc


def _merge_legs(legs: dict, truth) -> None:
    """Add a chunk's legs ({target: {leg: (start, end, kind)}}) to the JSON leg lists."""
    for tid, tl in truth.legs.items():
        known = legs.setdefault(str(tid), {})
        for leg, (ts, te, kind) in tl.items():
            known[int(leg)] = (float(ts), float(te), kind)


def _legs_as_lists(legs: dict) -> dict:
    return {tid: [{"leg": n, "start": ts, "end": te, "kind": kind} for n, (ts, te, kind) in sorted(tl.items())]
            for tid, tl in sorted(legs.items())}


def load_ground_truth(bag: Path) -> dict | None:
    """BAG/ground_truth.json (or beside a bare .mcap) when present and ours, else None."""
    bag = Path(bag)
    where = bag if bag.is_dir() else bag.parent
    path = where / GROUND_TRUTH
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == GROUND_TRUTH_FORMAT else None


def run(args: argparse.Namespace) -> int:
    cfg, scenario, sectors = build_scenario(args)
    doc = write_bag(cfg, scenario, sectors, args.out, args.topic, compression=args.compression,
                    overwrite=args.overwrite, topic_per_radar=args.topic_per_radar)
    summary = {"out": str(args.out), "plots": doc["plots"], "messages": doc["messages"],
               "ground_truth": str(args.out / GROUND_TRUTH), "seed": scenario.seed,
               "azimuth_bias": doc["azimuth_bias"]}
    if args.json:
        print(json.dumps(summary))
    else:
        bias = ", ".join(f"{rid} {d:+.4f}°" for rid, d in zip(doc["radar_ids"], doc["azimuth_bias_deg"]))
        print(f"wrote {doc['plots']} plots in {doc['messages']} messages ({scenario.n_targets} aircraft, "
              f"{scenario.duration:g} s, seed {scenario.seed}) to {args.out}; true bias: {bias}; "
              f"ground truth in {args.out / GROUND_TRUTH}")
    return 0
