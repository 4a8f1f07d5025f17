"""`radar-bias estimate BAG --jobs N`: the offline estimate partitioned over aircraft, N processes.

Each process reads the whole log (streamed: memory does not grow with its length) and
segments one share of the aircraft (core.partition: the partition is exact); the parent adds
the shares' segments with correctly rounded sums. So the result is the same for every N, to
rounding of the per-segment arithmetic (tests: within 1e-9 relative of --jobs 1).

Linearisation point (decided here): the live estimator linearises each new run about the
running λ̂, which couples all aircraft. A partitioned run instead linearises every segment
about one fixed λ_ref, the λ̂ of a first (also partitioned) pass over the log's first
FIRST_PASS_SPAN (30 min of plot time) linearised about 0; unobservable radars keep 0. So
λ_ref is within a few σ of the final λ̂ (the linearisation error goes as (λ − λ_ref)²) at the
cost of reading 30 min twice, and it is the same for every N. Linearising about 0 instead
moved λ̂ by up to 0.4 σ at λ = 0.3° (test bag, against linearising about the truth), mostly
through which plots the χ² tests keep. With derotate off in the config, λ_ref = 0 and there
is one pass, as the live node does.

Feeding: in log order (no arrival-time reordering), consecutive messages whose plots span at
most GROUP_SPAN (5 s, the segmenter's release step) of plot time in one add: the per-call
cost of the estimator is paid per group, not per 4–25-plot message. The segmenter sorts what
it releases, so this only differs from message-by-message feeding for plots that would have
been late by less than 5 s; a message with a bogus future stamp still comes alone (its span
exceeds 5 s), so the time-jump guard sees it as before.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import time
import warnings
from pathlib import Path

import numpy as np

from ..io.messages import PlotColumns
from ..io.stamps import INVALID_STAMP
from .estimate import OfflineResult, _unknown_ids

FIRST_PASS_SPAN = 1800.0  # plot time [s] of the first pass that fixes the linearisation point
GROUP_SPAN = 5.0  # consecutive messages within this much plot time [s] go to the estimator together


def run_share(bag: Path, network, settings, fixed: dict, share: int, jobs: int, flush: bool,
              span: float = math.inf) -> dict:
    """One share of the aircraft over the log (its first `span` seconds of plot time); returns
    ShareEstimator.share_result() and the reader's counts (messages, plots, warnings, unknown ids)."""
    from ..core.partition import ShareEstimator, fixed_settings
    from ..io.bag import BagWarning, open_bag

    reader = open_bag(bag)
    core = ShareEstimator(network, fixed_settings(settings), share, jobs, fixed)
    counts = {"messages": 0, "plots": 0}
    unknown: dict = {}
    group: list = []  # consecutive messages spanning at most GROUP_SPAN of plot time, fed as one

    def feed() -> None:
        cols = group[0] if len(group) == 1 else PlotColumns.concatenate(group)
        group.clear()
        before = core.rejected["unknown_radar"]
        core.add_columns(cols.time, cols.radar_id, cols.target_id, cols.range, cols.azimuth)
        if core.rejected["unknown_radar"] != before:
            _unknown_ids(network, cols.radar_id, unknown)

    lo = hi = None  # plot-time span of the group [ns]
    first_end = None  # newest stamp of the first message with plots [ns]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagWarning)  # the parent reports share 0's, once
        for m in reader.plot_messages():
            stamps = m.plots.stamp_ns[m.plots.stamp_ns != INVALID_STAMP]
            if stamps.size:
                a, b = int(stamps.min()), int(stamps.max())
                if first_end is None:
                    first_end = b
                elif a > first_end + span * 1e9:
                    break
                if group and lo is not None and max(hi, b) - min(lo, a) > GROUP_SPAN * 1e9:
                    feed()
                    lo = hi = None
                lo, hi = (a, b) if lo is None else (min(lo, a), max(hi, b))
            group.append(m.plots)
            counts["messages"] += 1
            counts["plots"] += len(m.plots)
        if group:
            feed()
    if flush:
        core.flush()
    if reader.stats.rejected_messages:  # as estimate_bag counts them
        core.count_rejected("undecodable_message", reader.stats.rejected_messages)
    return {**core.share_result(), **counts, "warnings": list(reader.warnings), "unknown_radars": unknown}


def _run_share_args(args: tuple) -> dict:
    return run_share(*args)


def _pass(pool, bag: Path, network, settings, fixed: dict, jobs: int, flush: bool,
          span: float = math.inf) -> list[dict]:
    tasks = [(bag, network, settings, fixed, j, jobs, flush, span) for j in range(jobs)]
    if pool is None:
        return [run_share(*t) for t in tasks]
    return pool.map(_run_share_args, tasks, chunksize=1)


def estimate_bag_jobs(bag: Path, network, settings, jobs: int, *, flush: bool = True):
    """commands.estimate.OfflineResult of the partitioned estimate (see module doc); its
    statistics gain "passes" (1 or 2) and "linearised_about" (the reported pass's fixed
    linearisation point: {"reference_bias": λ_ref [rad]}, {} when about the segmenter's own)."""
    from ..core.partition import combine, linearisation_point

    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    start = time.perf_counter()
    # spawn: fresh workers (fork of a process with BLAS threads may deadlock); one pool for both
    # passes, terminated on the way out (also on Ctrl-C: no worker outlives the command)
    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(multiprocessing.get_context("spawn").Pool(jobs)) if jobs > 1 else None
        fixed: dict = {}  # the segmenter's own reference (none: about λ = 0, the paper's model)
        passes = 1
        if settings.derotate:  # the linearisation point: λ̂ of the log's first FIRST_PASS_SPAN about 0
            first, _ = combine(network, settings, _pass(pool, Path(bag), network, settings, fixed, jobs, True,
                                                        FIRST_PASS_SPAN))
            fixed = linearisation_point(first)
            passes = 2
        shares = _pass(pool, Path(bag), network, settings, fixed, jobs, flush)
    est, stats = combine(network, settings, shares)
    stats["passes"] = passes
    stats["linearised_about"] = {k: np.asarray(v).tolist() for k, v in fixed.items()}
    solution, newest = est.solve(), est.newest_time
    first = shares[0]
    result = OfflineResult(solution, newest, stats, messages=first["messages"], plots=first["plots"],
                           unknown_radars=first["unknown_radars"], warnings=first["warnings"])
    result.estimate_s = time.perf_counter() - start
    return result
