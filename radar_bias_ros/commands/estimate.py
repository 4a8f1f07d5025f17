"""`radar-bias estimate BAG --config F [--json] [--out ESTIMATES_BAG]`: offline bias estimation.

BAG is a rosbag2 directory (one or several .mcap files, read in order as one stream; any
metadata version) or a bare .mcap. Plots come from every RadarPlotArray/RadarPlot channel in
log-time order (io.bag). The input path is the live node's (core.merge.MergedEstimator: the
event-time merge of the radars' streams in front of core.estimator.OnlineEstimator, settings
from the config's `bias_estimator` section): one message at a time (validated in groups of
GROUP), in log order, the log time standing for the node's wall clock of arrival, then flush()
at the end of the log (--no-flush keeps the held and open plots as a node still running, idle
after the log, has them). So the result equals the live node's for the same plots, whatever
order the node received topics in.

--out writes the sequence of estimates into a bag: a BiasEstimate on /bias_estimate after
every message that let segments into the window (closed by plots, or reference legs made
final), and after the final flush if it did, stamped and logged at the newest plot time.
--jobs N partitions the aircraft over N processes (commands/estimate_jobs.py:
same result for any N, segments linearised about a fixed λ_ref). A damaged or truncated file gives a one-line warning on stderr; everything
before the damage is used and the result is still printed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HELP = "estimate the azimuth biases offline from a bag directory or an .mcap file"
ESTIMATE_TOPIC = "/bias_estimate"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory (split or not) or a bare .mcap")
    p.add_argument("--config", required=True, type=Path, help="network parameter file")
    p.add_argument("--json", action="store_true", help="print the estimate as one JSON object (interfaces.md)")
    p.add_argument("--out", type=Path, default=None, metavar="ESTIMATES_BAG",
                   help="also write the sequence of BiasEstimate messages into this bag directory")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out bag")
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="sliding window [s of plot time] [config bias_estimator.window_length, else 3600]")
    p.add_argument("--estimate", default=None, metavar="KIND,KIND,...",
                   help="bias kinds to solve for: azimuth_bias (required), range_bias, range_gain, time_bias "
                        "[config bias_estimator.estimate, else the default set, README]")
    p.add_argument("--no-flush", action="store_true",
                   help="do not close the open segments at the end of the log (as a live node still running)")
    p.add_argument("--quiet", action="store_true", help="no progress line (shown only on a terminal, > 2 s)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="partition the aircraft over N processes, every segment linearised about one "
                        "fixed θ_ref (commands/estimate_jobs.py); the result is the same for any N")


@dataclass
class OfflineResult:
    """What an offline run produced: the solution and the counters around it.

    solution: core.information.BiasSolution; newest_time: newest plot [s, epoch] or None;
    statistics: OnlineEstimator.statistics(); messages/plots read; unknown_radars: id → plots;
    warnings: one-line reader warnings; estimates_written: BiasEstimate messages in --out;
    decode_s / estimate_s: wall time reading+decoding / inside the estimator [s].
    """

    solution: object
    newest_time: float | None
    statistics: dict
    messages: int = 0
    plots: int = 0
    unknown_radars: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    estimates_written: int = 0
    decode_s: float = 0.0
    estimate_s: float = 0.0


def estimator_settings(params: dict, window: float | None = None, estimate: str | None = None):
    """EstimatorSettings of the `bias_estimator` node section, --window overriding window_length
    and --estimate (comma list) the kinds estimated."""
    from dataclasses import replace

    from ..core.estimator import EstimatorSettings

    settings = EstimatorSettings.from_parameters(params)
    if estimate is not None:
        settings = replace(settings, estimate=[k for k in estimate.replace(" ", "").split(",") if k])
    if window is not None:
        if not (math.isfinite(window) and window > 0):
            raise ValueError(f"--window must be a positive number of seconds, got {window}")
        settings = settings.with_updates(window_length=window)
    return settings


def _unknown_ids(network, radar_id: np.ndarray, into: dict) -> None:
    ids, counts = np.unique(radar_id, return_counts=True)
    for rid, n in zip(ids.tolist(), counts.tolist()):
        if network.indices([rid])[0] < 0:
            into[rid] = into.get(rid, 0) + n


def estimate_bag(bag: Path, network, settings, *, out: Path | None = None, overwrite: bool = False,
                 flush: bool = True, progress: bool = True, reference_ids=(), merge=None) -> OfflineResult:
    """Run the node's input path (core.merge.MergedEstimator: event-time merge -> OnlineEstimator)
    over every plot message of `bag` in log order, the log time as arrival clock (see module doc),
    through the one offline loop (core.pipeline.OfflineLoop).

    reference_ids: with reference sources, the bag's ReferencePlotArray/ReferencePlot messages
    go in too, in log order among the plots (core.referenced_online.ReferencedEstimator)."""
    from ..core.estimator import OnlineEstimator
    from ..core.merge import MergedEstimator
    from ..core.pipeline import OfflineLoop
    from ..core.referenced_online import ReferencedEstimator
    from ..io import cdr
    from ..io.bag import BagWarning, BagWriter, open_bag

    reader = open_bag(bag)
    core = ReferencedEstimator(network, settings, list(reference_ids)) if reference_ids \
        else OnlineEstimator(network, settings)
    feed = MergedEstimator(network, settings, merge, core=core)
    writer = BagWriter(out, overwrite=overwrite, custom_data={"source": f"radar-bias estimate {bag}"}) \
        if out is not None else None
    result = OfflineResult(None, None, {})
    start = time.perf_counter()

    def emit() -> None:
        if writer is not None:
            t0 = time.perf_counter()
            msg = cdr.solution_message(core.solve(), core.newest_time)
            writer.write_estimate(ESTIMATE_TOPIC, msg.stamp_ns, msg)
            result.estimates_written += 1
            loop.seconds += time.perf_counter() - t0

    def add_many(group) -> list:  # a PlotGroup (io.plot_groups)
        unknown_before = core.rejected["unknown_radar"]
        cols = group.columns
        closed = feed.add_many_columns(cols, group.counts.tolist(), (group.log_time_ns * 1e-9).tolist(),
                                       group.topic.tolist(), (group.header_stamp_ns * 1e-9).tolist())
        if core.rejected["unknown_radar"] != unknown_before:
            _unknown_ids(network, cols.radar_id, result.unknown_radars)
        result.messages += len(group)
        result.plots += len(cols)
        return [c for per_message in closed for c in per_message]

    loop = OfflineLoop(add_many, feed.flush if flush else feed.idle)
    done = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagWarning)  # reported once each, as one line, below
            messages = reader.plot_groups(progress=progress)
            refs = reader.reference_messages() if reference_ids else None
            # --out writes an estimate after each message that closed segments: groups of one
            messages = _groups(refs, core, messages, emit, GROUP if writer is None else 1)
            for _ in loop.run(messages):
                emit()
        result.estimate_s = loop.seconds
        if reader.stats.rejected_messages:  # counted with the plots' rejections, as the node counts them
            core.count_rejected("undecodable_message", reader.stats.rejected_messages)
        result.decode_s = time.perf_counter() - start - result.estimate_s
        result.solution = core.solve()
        result.newest_time = core.newest_time
        result.statistics = {**core.statistics(), "held": feed.merge.held, "not_waited": feed.not_waited()}
        result.warnings = list(reader.warnings)
        done = failure(result, bag) is None
    finally:
        if writer is not None and done:
            writer.close()
        elif writer is not None:  # a run that fails leaves no --out bag (io.staging)
            writer.abort()
    return result


def failure(result: OfflineResult, bag: Path, config: Path | None = None) -> str | None:
    """Why the run is an error though the log was read (exit 2, no --out bag), or None."""
    undecodable = result.statistics["rejected"].get("undecodable_message", 0)
    if undecodable and not result.plots:
        return f"no plot in {bag}: {undecodable} plot messages could not be decoded"
    if result.unknown_radars and not result.statistics["accepted"]:
        # every plot belongs to radars the config does not know: surely the wrong config
        return (f"no plot of {bag} is from a configured radar (the log has "
                f"{', '.join(sorted(result.unknown_radars))}; {config or 'the config'} has "
                f"{', '.join(result.solution.radar_ids)})")
    return None


def _feed_references(refs, pending, until: float, core, emit):
    """Feed `core` the reference messages of `refs` (BagReader.reference_messages; `pending` its
    next one, None at the end) logged at or before `until` [ns], emit() after each that let
    referenced segments into the window; returns the next pending one."""
    while pending is not None and pending[1] <= until:
        cols = pending[2]
        if core.add_reference_columns(cols.time, cols.source_id, cols.target_id, cols.x, cols.y, cols.sigma):
            emit()
        pending = next(refs, None)
    return pending


GROUP = 512  # plot messages per MergedEstimator.add_many_columns call


def _groups(refs, core, blocks, emit, size: int = GROUP):
    """The plot messages of `blocks` (BagReader.plot_groups) in PlotGroups of up to `size`,
    feeding the reference messages `refs` (None: none) to `core` in log order among them: a
    group ends before a message that a reference report precedes. As one message at a time
    would: a group is handed on when the message after it is seen, the references logged at or
    before a message fed before it joins a group."""
    from ..io.plot_groups import PlotGroup

    pending = next(refs, None) if refs is not None else None
    parts: list = []
    n = 0  # messages in parts
    for block in blocks:
        bounds, t = block.bounds(), block.log_time_ns
        i, k = 0, len(block)
        while i < k:
            if n == size:
                yield PlotGroup.concatenate(parts)
                parts, n = [], 0
            j = min(k, i + size - n)
            if pending is not None:
                hit = np.flatnonzero(t[i:j] >= pending[1])  # a reference report precedes message i + hit
                j = i + int(hit[0]) if hit.size else j
            if j == i:
                if n:
                    yield PlotGroup.concatenate(parts)
                    parts, n = [], 0
                pending = _feed_references(refs, pending, int(t[i]), core, emit)
                j = i + 1
            parts.append(block.slice(i, j, bounds))
            n += j - i
            i = j
    if parts:
        yield PlotGroup.concatenate(parts)
    _feed_references(refs, pending, math.inf, core, emit)


# --------------------------------------------------------------------------- output


def _fmt(value: float, scale: float, spec: str) -> str:
    """value·scale formatted by spec; '—' right-aligned to the same width when not finite."""
    width = int("".join(ch for ch in spec.split(".")[0] if ch.isdigit()) or 0)
    return format(value * scale, spec) if math.isfinite(value) else "—".rjust(width)


def report_lines(result: OfflineResult, truth: dict | None = None) -> list[str]:
    """The human report: one row per radar (λ̂ [mrad, deg], σ, observable; truth and error/σ
    when a ground truth is known), then segment, plot and rejection counts."""
    sol = result.solution
    sigma = np.sqrt(np.where(np.isfinite(np.diag(sol.covariance)), np.diag(sol.covariance), np.nan))
    true = None
    if truth is not None:
        lookup = dict(zip(truth.get("radar_ids", []), truth.get("azimuth_bias", [])))
        true = [lookup.get(rid) for rid in sol.radar_ids]
    head = f"{'radar':<14} {'λ̂ [mrad]':>10} {'λ̂ [deg]':>10} {'σ [mrad]':>9} {'σ [deg]':>8} {'observable':>10}"
    if true is not None:
        head += f" {'true [mrad]':>11} {'error/σ':>8}"
    lines = [head]
    for k, rid in enumerate(sol.radar_ids):
        lam, s = float(sol.azimuth_bias[k]), float(sigma[k])
        row = (f"{rid:<14} {_fmt(lam, 1e3, '+10.4f')} {_fmt(lam, 180 / math.pi, '+10.5f')} "
               f"{_fmt(s, 1e3, '9.4f')} {_fmt(s, 180 / math.pi, '8.5f')} {'yes' if sol.observable[k] else 'no':>10}")
        if true is not None:
            t = true[k]
            err = (lam - t) / s if t is not None and math.isfinite(lam) and s > 0 else math.nan
            row += f" {_fmt(t if t is not None else math.nan, 1e3, '+11.4f')} {_fmt(err, 1.0, '+8.2f')}"
        lines.append(row)
    lines += other_bias_lines(sol, truth)
    stats = result.statistics
    closed = ", ".join(f"{k} {v}" for k, v in sorted(stats["segments"].items()) if v) or "none"
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(stats["rejected"].items()) if v) or "none"
    acc = f"{sol.accuracy:.3e} rad²" if math.isfinite(sol.accuracy) else "— (nothing observable)"
    lines.append(f"segments in window: {sol.segment_count} ({sol.plot_count} plots); accuracy J = {acc}")
    lines.append(f"read {result.messages} messages, {result.plots} plots; accepted {stats['accepted']}; "
                 f"segments closed: {closed}; open at the end: {stats['open_segments']}")
    lines.append(f"rejected plots: {rejected}")
    if stats.get("held"):
        lines.append(f"held by the merge at the end (not yet complete in event time): {stats['held']}")
    if "references" in stats:  # reference sources configured (ADS-B)
        refs = ", ".join(f"{k} {v}" for k, v in sorted(stats["references"].items()) if v) or "none"
        lines.append(f"reference reports: {refs}; failing sources: {', '.join(stats['failing_sources']) or 'none'}"
                     f"; aircraft set aside: {', '.join(sorted(stats['set_aside'])) or 'none'}")
    if result.unknown_radars:
        ids = ", ".join(f"{rid!r} ({n})" for rid, n in sorted(result.unknown_radars.items()))
        lines.append(f"unknown radar ids (plots rejected): {ids}")
    return lines


OTHER_KINDS = (("range_bias", "b̂ [m]", 1.0, "+9.2f"), ("range_gain", "ĝ [ppm]", 1e6, "+9.2f"),
               ("time_bias", "τ̂−τ̄ [ms]", 1e3, "+9.2f"))


def _truth_of(truth: dict | None, kind: str, radar_ids) -> np.ndarray:
    """(M,) true values of kind for radar_ids from a ground truth document (NaN where unknown)."""
    if not truth or not isinstance(truth.get(kind), list):
        return np.full(len(radar_ids), np.nan)
    lookup = dict(zip(truth.get("radar_ids", []), truth[kind]))
    return np.array([float(lookup[r]) if r in lookup else np.nan for r in radar_ids])


def other_bias_lines(sol, truth: dict | None = None) -> list[str]:
    """Rows of the range bias, range gain and time bias estimates (those estimated) with σ, and
    truth and error/σ when known. τ is shown as τ̂_k − mean(τ̂): radars alone observe no more."""
    kinds = [k for k in OTHER_KINDS if any(p.endswith("/" + k[0]) for p in sol.parameters)]
    if not kinds:
        return []
    head = f"{'radar':<14}"
    for _, label, _, _ in kinds:
        head += f" {label:>11} {'σ':>8}" + (f" {'true':>9} {'err/σ':>6}" if truth is not None else "")
    rows = [head]
    cols = []
    for kind, _, scale, spec in kinds:
        tv = _truth_of(truth, kind, sol.radar_ids)
        if kind == "time_bias":
            est, sd = sol.relative_time_bias()
            ok = np.isfinite(est) & np.isfinite(tv)
            tv = np.where(ok, tv - (tv[ok].mean() if ok.any() else 0.0), np.nan)
        else:
            est, sd = np.asarray(getattr(sol, kind), float), sol.sigma(kind)
        cols.append((est, sd, tv, scale, spec))
    for k, rid in enumerate(sol.radar_ids):
        row = f"{rid:<14}"
        for est, sd, tv, scale, spec in cols:
            row += f" {_fmt(float(est[k]), scale, spec.replace('9', '11', 1))} {_fmt(float(sd[k]), scale, '8.2f')}"
            if truth is not None:
                t = float(tv[k])
                err = (float(est[k]) - t) / float(sd[k]) if math.isfinite(t) and sd[k] > 0 else math.nan
                row += f" {_fmt(t, scale, '+9.2f')} {_fmt(err, 1.0, '+6.2f')}"
        rows.append(row)
    return rows


def run(args: argparse.Namespace) -> int:
    from ..core.merge import MergeSettings
    from ..io.config import load_config
    from .simulate import load_ground_truth

    cfg = load_config(args.config, node_name="bias_estimator")
    settings = estimator_settings(cfg.parameters, args.window, args.estimate)
    reference_ids = [str(r) for r in (cfg.parameters or {}).get("reference_ids") or [] if r]
    merge = MergeSettings.from_parameters(cfg.parameters)
    if args.jobs is not None:
        from .estimate_jobs import estimate_bag_jobs

        if args.out is not None:
            raise ValueError("--out (the sequence of estimates) needs the streaming estimate: drop --jobs")
        if reference_ids:
            raise ValueError("--jobs does not take reference sources (reference_ids) yet: drop --jobs")
        result = estimate_bag_jobs(args.bag, cfg.network, settings, args.jobs, flush=not args.no_flush)
    else:
        result = estimate_bag(args.bag, cfg.network, settings, out=args.out, overwrite=args.overwrite,
                              flush=not args.no_flush, progress=not args.quiet, reference_ids=reference_ids,
                              merge=merge)
    refused = failure(result, args.bag, args.config)
    if refused is not None and not result.plots:
        print(f"radar-bias estimate: error: {refused}", file=sys.stderr)
        return 2
    for w in result.warnings:
        print(f"radar-bias estimate: warning: {w}", file=sys.stderr)
    if result.unknown_radars and args.json:
        ids = ", ".join(f"{rid} ({n} plots)" for rid, n in sorted(result.unknown_radars.items()))
        print(f"radar-bias estimate: warning: plots of unknown radars rejected: {ids}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.solution.to_json_dict()))
    else:
        print("\n".join(report_lines(result, load_ground_truth(args.bag))))
        if args.out is not None and refused is None:
            print(f"wrote {result.estimates_written} estimates to {args.out}")
    if refused is not None:
        print(f"radar-bias estimate: error: {refused}", file=sys.stderr)
        return 2
    return 0
