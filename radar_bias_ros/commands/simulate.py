"""`radar-bias simulate --config F --duration S --out BAG`: a synthetic scenario as a rosbag2 bag.

The scenario (core.simulator) flies --targets aircraft over the configured radars; each radar
sends one RadarPlotArray per scan sector (core.simulator.scan_batches), logged at the array's
newest plot stamp, on --topic. The bag is a rosbag2 directory (metadata.yaml version 9 and
BAG/BAG_0.mcap in the ros2 profile, io.bag.BagWriter), so `ros2 bag info/play` and Foxglove
read it. The ground truth goes beside the bag, in BAG/ground_truth.json:

    {"format": "radar_bias_ros.ground_truth", "version": 1,
     "radar_ids": [...], "azimuth_bias": [λ_k rad], "azimuth_bias_deg": [...],
     "range_bias": [b_k m], "range_gain": [g_k], "time_bias": [τ_k s],
     "seed": n, "scenario": {parameters of core.simulator.Scenario},
     "topic": "/radar_plots", "plots": n, "messages": n, "start_time": s, "end_time": s,
     "legs": {target_id: [{"leg": n, "start": s, "end": s, "kind": "straight"|"turn"}, ...]}}

With --adsb SHARE, that share of the aircraft also broadcast ADS-B (core.reference_sim: --adsb-rate
Hz, --adsb-sigma m per coordinate, --adsb-gross-error-probability of 2 km errors), written as one
ReferencePlotArray per second on --adsb-topic; the ground truth then has an "adsb" entry.

Defaults come from the config file's `synthetic_radars` node section (true_azimuth_bias [rad],
true_range_bias [m], true_range_gain [1], true_time_bias [s], n_targets, seed, turn_fraction, detection_probability, gross_error_probability,
sectors_per_scan, start_time), then the options given here.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from ..io.names import check_topic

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
    p.add_argument("--range-bias", default=None, metavar="M,M,...",
                   help="true range biases b_k [m], radar_ids order [config true_range_bias, else 0]")
    p.add_argument("--range-gain", default=None, metavar="G,G,...",
                   help="true range gains g_k [1] (measured range = (1 + g)·r + b) [config true_range_gain, else 0]")
    p.add_argument("--time-bias", default=None, metavar="S,S,...",
                   help="true time-stamp biases τ_k [s] (stamp = measurement time + τ) [config true_time_bias, else 0]")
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
    p.add_argument("--adsb", type=float, default=None, metavar="SHARE",
                   help="share of aircraft broadcasting ADS-B, in [0, 1] [default: none]")
    p.add_argument("--adsb-rate", type=float, default=1.0, help="ADS-B reports per second [1]")
    p.add_argument("--adsb-sigma", type=float, default=30.0, help="ADS-B σ per coordinate [m; 30]")
    p.add_argument("--adsb-gross-error-probability", type=float, default=0.0,
                   help="share of ADS-B reports off by 2 km [0]")
    p.add_argument("--adsb-topic", default="/adsb/plots", help="ReferencePlotArray topic [/adsb/plots]")


def scenario_options(config: str | Path, duration: float, **options) -> argparse.Namespace:
    """The options of `radar-bias simulate` with its defaults and `options` on top (names as in
    the Namespace: targets, true_bias, …): a scenario built exactly as the command builds it
    (build_scenario), for benchmarks. TypeError on an option the command does not have."""
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--config", str(config), "--duration", "0", "--out", ""])
    args.duration = duration
    for name, value in options.items():
        if not hasattr(args, name):
            raise TypeError(f"radar-bias simulate has no option {name!r}")
        setattr(args, name, value)
    return args


def _true_bias(args: argparse.Namespace, params: dict, m: int) -> np.ndarray:
    """(M,) true λ_k [rad]: --true-bias [deg] or the config's true_azimuth_bias [rad], else zeros."""
    if args.true_bias is None:
        return _configured(params, "true_azimuth_bias", m, " [rad]")
    deg = _listed("--true-bias", args.true_bias, m, "numbers in degrees")
    if not all(math.isfinite(d) and abs(d) <= MAX_BIAS_DEG for d in deg):
        raise ValueError(f"--true-bias: each value must be within ±{MAX_BIAS_DEG:g}°, got {args.true_bias[:60]}")
    return np.radians(deg)


def _listed(option: str, text, m: int, what: str = "numbers") -> list[float]:
    """The m numbers of a comma list option, or ValueError naming the option."""
    try:
        values = [float(v) for v in str(text).replace(" ", "").split(",") if v]
    except ValueError:
        raise ValueError(f"{option}: expected {m} {what}, got {text!r}") from None
    if len(values) != m:
        raise ValueError(f"{option}: expected {m} values (one per radar), got {len(values)}")
    return values


def _configured(params: dict, key: str, m: int, unit: str = "") -> np.ndarray:
    """(M,) values of the config's synthetic_radars `key`, zeros when it is not set."""
    value = params.get(key)
    if value is None:
        return np.zeros(m)
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (m,):
        raise ValueError(f"synthetic_radars.{key}: expected {m} values{unit}, got {arr.size}")
    return arr


# Limits of a simulation (README "Bad input"): beyond them a run takes hours or wrecks stamps.
MAX_START = 4e9                # [s since the epoch] (year 2096; int64 nanoseconds end in 2262)
MAX_DURATION = 7 * 86400.0     # [s]
MAX_TARGETS = 10_000
MAX_AIRCRAFT_SECONDS = 1e8     # aircraft × seconds of one run
MAX_BIAS_DEG = 10.0            # true azimuth bias [deg]


def _checked(what: str, value, low: float, high: float) -> float:
    """value as a float in (low, high], or ValueError naming it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {str(value)[:40]!r}") from None
    if not (math.isfinite(v) and low < v <= high):
        raise ValueError(f"{what} must be in ({low:g}, {high:g}], got {v:g}")
    return v


def _true_values(option: str, text, params: dict, key: str, m: int) -> np.ndarray:
    """(M,) true values from a comma list option or the config's `key`, else zeros."""
    if text is not None:
        return np.asarray(_listed(option, text, m))
    return _configured(params, key, m)


def _pick(cli, params: dict, key: str, default):
    return cli if cli is not None else params.get(key, default)


def build_scenario(args: argparse.Namespace):
    """(NetworkConfig, Scenario, sectors per scan) from the config file and the options."""
    from ..core.simulator import Scenario
    from ..io.config import load_config

    cfg = load_config(args.config, node_name="synthetic_radars")
    params = cfg.parameters
    start = _pick(args.start_time, params, "start_time", DEFAULT_START)
    start = DEFAULT_START if start == 0 else _checked("start time", start, 0.0, MAX_START)
    _checked("--duration", args.duration, 0.0, MAX_DURATION)
    n_targets = _checked("number of aircraft", _pick(args.targets, params, "n_targets", 20), 0, MAX_TARGETS)
    if n_targets * args.duration > MAX_AIRCRAFT_SECONDS:
        raise ValueError(f"{n_targets} aircraft for {args.duration:g} s is more than {MAX_AIRCRAFT_SECONDS:.0e} "
                         "aircraft-seconds: simulate less, or in pieces")
    check_topic(args.topic, "--topic")
    if getattr(args, "adsb", None) is not None:
        check_topic(args.adsb_topic, "--adsb-topic")
    scenario = Scenario(
        network=cfg.network, azimuth_bias=_true_bias(args, params, len(cfg.network)),
        range_bias=_true_values("--range-bias", args.range_bias, params, "true_range_bias", len(cfg.network)),
        range_gain=_true_values("--range-gain", args.range_gain, params, "true_range_gain", len(cfg.network)),
        time_bias=_true_values("--time-bias", args.time_bias, params, "true_time_bias", len(cfg.network)),
        n_targets=int(n_targets), duration=float(args.duration),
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
    """Refuse an existing path unless --overwrite (BagWriter then replaces it only if it holds
    nothing but a bag and its ground truth)."""
    if out.exists() and not overwrite:
        raise ValueError(f"{out}: already exists (choose another --out or give --overwrite)")


def write_bag(cfg, scenario, sectors: int, out: Path, topic: str, *, compression: str = "zstd",
              overwrite: bool = False, adsb=None, adsb_topic: str = "/adsb/plots",
              topic_per_radar: bool = False) -> dict:
    """Simulate and write the bag and BAG/ground_truth.json; returns the ground-truth document.

    adsb: core.reference_sim.AdsbSettings, or None for radar plots only; topic_per_radar: plots
    of radar k on TOPIC/<radar_id>."""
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
    sim = Simulator(scenario)
    reporter = None
    if adsb is not None:
        from ..core.reference_sim import AdsbSimulator

        reporter = AdsbSimulator(sim, adsb)
    reports = 0
    with BagWriter(out, compression=compression, overwrite=overwrite, also_owned=(GROUND_TRUTH,),
                   custom_data={"source": "radar-bias simulate", "seed": str(scenario.seed)}) as writer:
        for i, (batch, truth) in enumerate(sim.chunks(CHUNK, until=scenario.duration)):
            _merge_legs(legs, truth)
            if reporter is not None:
                reports += _write_adsb(writer, reporter, adsb, adsb_topic, i * CHUNK,
                                       min((i + 1) * CHUNK, scenario.duration))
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
               "range_bias": scenario.range_bias.tolist(), "range_gain": scenario.range_gain.tolist(),
               "time_bias": scenario.time_bias.tolist(),
               "seed": scenario.seed, "scenario": scenario_parameters(scenario), "sectors_per_scan": sectors,
               "topic": topic, "config": str(cfg.path), "plots": plots, "messages": messages,
               "start_time": t_first if plots else None, "end_time": t_last if plots else None,
               "legs": _legs_as_lists(legs)}
        if reporter is not None:
            doc["adsb"] = {"topic": adsb_topic, "reports": reports, "share": adsb.share, "rate": adsb.rate,
                           "sigma": adsb.sigma, "gross_error_probability": adsb.gross_probability,
                           "gross_error_magnitude": adsb.gross_magnitude, "source_id": adsb.source_id,
                           "equipped": sorted(str(t) for t in sim.target_ids[reporter.equipped])}
        (writer.directory / GROUND_TRUTH).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc


def _write_adsb(writer, reporter, settings, topic: str, ta: float, tb: float) -> int:
    """ADS-B reports of [ta, tb) as one ReferencePlotArray per whole second, logged at its newest."""
    from ..io import cdr

    batch, _ = reporter.reports(ta, tb)
    if not len(batch):
        return 0
    stamps = cdr.seconds_to_ns(batch.time)
    second = np.floor(batch.time)
    bounds = np.flatnonzero(np.r_[True, np.diff(second) != 0, True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        cols = cdr.ReferenceColumns(stamps[a:b], np.full(b - a, settings.source_id), batch.target[a:b],
                                    batch.x[a:b], batch.y[a:b], batch.sigma[a:b], np.full(b - a, ""),
                                    header_stamp_ns=int(stamps[b - 1]))
        writer.write_references(topic, int(stamps[b - 1]), cols)
    return len(batch)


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
    adsb = None
    if args.adsb is not None:
        from ..core.reference_sim import AdsbSettings

        adsb = AdsbSettings(share=args.adsb, rate=args.adsb_rate, sigma=args.adsb_sigma,
                            gross_probability=args.adsb_gross_error_probability, seed=scenario.seed)
    doc = write_bag(cfg, scenario, sectors, args.out, args.topic, compression=args.compression,
                    overwrite=args.overwrite, adsb=adsb, adsb_topic=args.adsb_topic,
                    topic_per_radar=args.topic_per_radar)
    summary = {"out": str(args.out), "plots": doc["plots"], "messages": doc["messages"],
               "ground_truth": str(args.out / GROUND_TRUTH), "seed": scenario.seed,
               "azimuth_bias": doc["azimuth_bias"]}
    if "adsb" in doc:
        summary["adsb_reports"] = doc["adsb"]["reports"]
    if args.json:
        print(json.dumps(summary))
    else:
        bias = ", ".join(f"{rid} {d:+.4f}°" for rid, d in zip(doc["radar_ids"], doc["azimuth_bias_deg"]))
        print(f"wrote {doc['plots']} plots in {doc['messages']} messages ({scenario.n_targets} aircraft, "
              f"{scenario.duration:g} s, seed {scenario.seed}) to {args.out}; true bias: {bias}; "
              f"ground truth in {args.out / GROUND_TRUTH}")
    return 0
