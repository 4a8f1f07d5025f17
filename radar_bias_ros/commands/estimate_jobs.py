"""`radar-bias estimate BAG --jobs N`: the offline estimate partitioned over aircraft, N processes.

This process reads the log once (streamed), validates and guards every plot and keeps the
stream's clock (core.partition.FrontEstimator); N worker processes each segment one share
of the aircraft (BackEstimator), fed through pipes (a full pipe blocks the reader, so memory
stays bounded whatever the log's length); the shares' segments are then added with correctly
rounded sums. The partition is exact, so the result is the same for every N (tests: within
1e-9 relative of --jobs 1; what differs is the rounding of segments closed in different
batches, ~1e-13 relative).

Linearisation point (decided here): the live estimator corrects each new run by the running
θ̂ (λ̂, and b̂, ĝ, τ̂ when estimated) and re-linearises recent segments when it moves, which
couples all aircraft. A partitioned run instead linearises every segment about one fixed
θ_ref: the θ̂ the live estimator would trust (core.estimator.trusted_vector) after a first
(also partitioned) pass over the log's first FIRST_PASS_SPAN (30 min of plot time) about 0,
with its `settled` flag (every bias trusted: the χ² tests hold them at θ_ref). So θ_ref is
within a few σ of the final θ̂ (the linearisation error goes as (θ − θ_ref)²) at the cost of
reading 30 min twice, and it is the same for every N. Linearising about 0 instead moved λ̂ by
up to 0.4 σ at λ = 0.3° (paper's model, test bag, against linearising about the truth),
mostly through which plots the χ² tests keep. With derotate off in the config, θ_ref = 0
and there is one pass, as the live node does.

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
MAX_JOBS = 64  # worker processes at most (each holds an interpreter, ~100 MB)
GROUP_SPAN = 5.0  # consecutive messages within this much plot time [s] go to the estimator together
SEND_BATCH = 32  # groups sent to a worker in one pipe message (fewer pickles, writes and wake-ups)


def _serve_shares(conn, network, settings) -> None:
    """A worker: for each pass, (fixed, flush) then lists of (plots, clock) items for one share's
    BackEstimator until None, then its result sent back; a None pass header ends the worker."""
    from ..core.partition import BackEstimator

    while (head := conn.recv()) is not None:
        fixed, flush = head
        back = BackEstimator(network, settings, fixed)
        while (items := conn.recv()) is not None:
            for item in items:
                back.add_share(*item)
        if flush:
            back.flush()
        conn.send(back.back_result())
    conn.close()


class _Workers:
    """jobs worker processes (spawn: fresh interpreters, as a fork of a process with BLAS threads
    may deadlock), started once for both passes; terminated on the way out, Ctrl-C included."""

    def __init__(self, jobs: int, network, settings) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conns, self.procs = [], []
        try:
            for _ in range(jobs):
                mine, theirs = ctx.Pipe()
                p = ctx.Process(target=_serve_shares, args=(theirs, network, settings), daemon=True)
                p.start()
                theirs.close()
                self.conns.append(mine)
                self.procs.append(p)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(None)
            except OSError:
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()

    def __enter__(self) -> "_Workers":
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:  # an error or Ctrl-C: do not wait for the workers' current pass
            for p in self.procs:
                p.terminate()
        self.close()


def _read(bag: Path, front, network, span: float) -> dict:
    """Feed the log to the FrontEstimator in groups of GROUP_SPAN (see module doc), stopping after
    `span` seconds of plot time; returns the reader's counts (messages, plots, warnings, unknown ids)."""
    from ..io.bag import BagWarning, open_bag

    reader = open_bag(bag)
    counts = {"messages": 0, "plots": 0}
    unknown: dict = {}
    group: list = []  # consecutive messages spanning at most GROUP_SPAN of plot time, fed as one

    def feed() -> None:
        cols = group[0] if len(group) == 1 else PlotColumns.concatenate(group)
        group.clear()
        before = front.rejected["unknown_radar"]
        front.add_columns(cols.time, cols.radar_id, cols.target_id, cols.range, cols.azimuth)
        if front.rejected["unknown_radar"] != before:
            _unknown_ids(network, cols.radar_id, unknown)

    lo = hi = None  # plot-time span of the group [ns]
    first_end = None  # newest stamp of the first message with plots [ns]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagWarning)  # reported once each, as one line, by the caller
        for g in reader.plot_groups():
            bounds = g.bounds()
            first, last = _stamp_spans(g.columns.stamp_ns, bounds)
            cut, end = 0, len(g)  # messages of g before `cut` are in `group` already; `end`: the span's end
            for i, (a, b) in enumerate(zip(first.tolist(), last.tolist())):
                if a <= b:  # the message has a valid stamp
                    if first_end is None:
                        first_end = b
                    elif a > first_end + span * 1e9:
                        end = i
                        break
                    if lo is not None and max(hi, b) - min(lo, a) > GROUP_SPAN * 1e9:  # lo set: a message waits
                        group.append(g.slice(cut, i, bounds).columns)
                        cut = i
                        feed()
                        lo = hi = None
                    lo, hi = (a, b) if lo is None else (min(lo, a), max(hi, b))
            if end > cut:
                group.append(g.slice(cut, end, bounds).columns)
            counts["messages"] += end
            counts["plots"] += int(bounds[end])
            if end < len(g):
                break
        if group:
            feed()
    if reader.stats.rejected_messages:  # as estimate_bag counts them
        front.count_rejected("undecodable_message", reader.stats.rejected_messages)
    return {**counts, "warnings": list(reader.warnings), "unknown_radars": unknown}


def _stamp_spans(stamp_ns: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K,) oldest and newest valid stamp [ns] of each message's plots (bounds (K + 1,));
    first > last where a message has none (no plot, or only invalid stamps)."""
    big, small = np.iinfo(np.int64).max, np.iinfo(np.int64).min
    valid = stamp_ns != INVALID_STAMP
    k = len(bounds) - 1
    first, last = np.full(k, big), np.full(k, small)
    full = np.flatnonzero(bounds[1:] > bounds[:-1])
    if full.size:
        starts = bounds[full]
        first[full] = np.minimum.reduceat(np.where(valid, stamp_ns, big), starts)
        last[full] = np.maximum.reduceat(np.where(valid, stamp_ns, small), starts)
    return first, last


def _pass(bag: Path, network, settings, fixed: dict, jobs: int, flush: bool, workers: _Workers | None,
          span: float = math.inf) -> list[dict]:
    """One pass over the log: the front here, the shares' backs in this process (no workers) or
    in the worker processes, fed through pipes (a full pipe blocks the reader: memory stays
    bounded). Returns one dict per share for core.partition.combine (the front's counts in each)."""
    from ..core.partition import BackEstimator, FrontEstimator

    if workers is None:
        back = BackEstimator(network, settings, fixed)
        front = FrontEstimator(network, settings, 1, lambda j, plots, clock: back.add_share(plots, clock))
        counts = _read(bag, front, network, span)
        if flush:
            back.flush()
        results = [back.back_result()]
    else:
        conns = workers.conns
        for c in conns:
            c.send((fixed, flush))
        queued: list[list] = [[] for _ in conns]  # each share's items, sent SEND_BATCH at a time

        def send(j: int, plots, clock) -> None:
            queued[j].append((plots, clock))
            if len(queued[j]) >= SEND_BATCH:
                conns[j].send(queued[j])
                queued[j] = []

        front = FrontEstimator(network, settings, jobs, send)
        counts = _read(bag, front, network, span)
        for c, q in zip(conns, queued):
            if q:
                c.send(q)
            c.send(None)
        results = [c.recv() for c in conns]
    head = {**front.front_result(), **counts}
    return [{**r, **head} for r in results]


def estimate_bag_jobs(bag: Path, network, settings, jobs: int, *, flush: bool = True):
    """commands.estimate.OfflineResult of the partitioned estimate (see module doc); its
    statistics gain "passes" (1 or 2) and "linearised_about" (the reported pass's fixed
    linearisation point: {"reference_bias": θ_ref, "settled": bool}, {} when about 0)."""
    from ..core.partition import combine, linearisation_point

    if not 1 <= jobs <= MAX_JOBS:
        raise ValueError(f"--jobs must be in [1, {MAX_JOBS}], got {jobs}")
    start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        workers = stack.enter_context(_Workers(jobs, network, settings)) if jobs > 1 else None
        fixed: dict = {}  # the segmenter's own reference (none: about λ = 0, the paper's model)
        passes = 1
        if settings.derotate:  # the linearisation point: λ̂ of the log's first FIRST_PASS_SPAN about 0
            first, _ = combine(network, settings,
                               _pass(Path(bag), network, settings, fixed, jobs, True, workers, FIRST_PASS_SPAN))
            fixed = linearisation_point(first)
            del first  # its window is not needed any more (memory)
            passes = 2
        shares = _pass(Path(bag), network, settings, fixed, jobs, flush, workers)
    est, stats = combine(network, settings, shares)
    stats["passes"] = passes
    stats["linearised_about"] = {k: np.asarray(v).tolist() for k, v in fixed.items()}
    solution, newest = est.solve(), est.newest_time
    first = shares[0]
    result = OfflineResult(solution, newest, stats, messages=first["messages"], plots=first["plots"],
                           unknown_radars=first["unknown_radars"], warnings=first["warnings"])
    result.estimate_s = time.perf_counter() - start
    return result
