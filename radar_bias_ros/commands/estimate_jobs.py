"""`radar-bias estimate BAG --jobs N`: the offline estimate partitioned over aircraft, N processes.

This process reads the log once (streamed), validates and guards every plot and keeps the
stream's clock (core.partition.FrontEstimator), and segments share 0 of the aircraft itself
(BackEstimator); N − 1 worker processes (forked: the kernels compiled ahead of time load no
numba, the JIT route loads it only later, so they start at once) segment one share each, fed
through pipes by sender threads with bounded queues (the reader never waits for a busy worker,
unless it falls QUEUE_BATCHES behind: memory stays bounded whatever the log's length). Share 0
is smaller by the reader's own load (READER_LOAD), so the processes finish together. The shares'
segments are then added with correctly rounded sums. The partition is exact, so the result is
the same for every N (tests: within 1e-9 relative of --jobs 1; what differs is the rounding of
segments closed in different batches, ~1e-13 relative).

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
import ctypes
import math
import multiprocessing
import queue
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from ..io.messages import PlotColumns
from ..io.stamps import INVALID_STAMP
from .estimate import OfflineResult, _unknown_ids

FIRST_PASS_SPAN = 1800.0  # plot time [s] of the first pass that fixes the linearisation point
MAX_JOBS = 64  # processes at most (each worker an interpreter: ≈ 100 MB RSS on the 2.46 M-plot bench bag
# with the kernels compiled ahead of time, ≈ 200 MB with numba's JIT)
GROUP_SPAN = 5.0  # consecutive messages within this much plot time [s] go to the estimator together
SEND_BATCH = 32  # groups sent to a worker in one pipe message (fewer pickles, writes and wake-ups)
QUEUE_BATCHES = 2  # batches waiting for a worker's pipe at most (≈ 2 MB each)
READER_LOAD = 0.40  # the reader's CPU (read, decode, validate, split, pickle) per plot relative to
# segmenting it: share 0, segmented by the reading process, is that much smaller, so both processes
# of --jobs 2 carry the same load (bench_estimate_real_shape, 2.46 M plots, 3 alternated runs: CPU s
# of reader / worker 17.3–21.0 / 16.4–21.0 at 0.40, 17.9–21.9 / 14.7–17.6 at 0.27)


def _serve_shares(conn, network, settings, inherited=()) -> None:
    """A worker: for each pass, (fixed, flush, last) then lists of (plots, clock) items for one
    share's BackEstimator until None, then its result sent back (_send_result); after the last
    pass (or a None header) the worker ends: its memory is gone before the parent combines."""
    from ..core.partition import BackEstimator

    _worker_signals()
    for c in inherited:  # a fork's copies of the parent's pipe ends: the parent's death must close the pipe
        c.close()
    try:
        while (head := conn.recv()) is not None:
            fixed, flush, last = head
            back = BackEstimator(network, settings, fixed)
            while (items := conn.recv()) is not None:
                for item in items:
                    back.add_share(*item)
            if flush:
                back.flush()
            result = back.back_result()
            del back  # its segmenter and window, before the result crosses the pipe (memory)
            _trim_heap()
            _send_result(conn, result)
            if last:
                break
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the parent is gone: nothing to do
        pass
    conn.close()


_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _worker_signals() -> None:
    """A worker's Ctrl-C and SIGTERM: Ctrl-C reaches the whole process group, but the parent ends
    the workers (a worker's KeyboardInterrupt would only print its traceback); SIGTERM (terminate())
    ends it at once and quietly, not through the CLI's handler inherited across a fork (which raised
    _Terminated in the worker: a traceback on every error of the reader). The parent starts the
    workers with both signals blocked (_Workers), so no signal reaches one before this."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def _send_result(conn, result: dict) -> None:
    """A share's result: the counters pickled, then each stacked segment array as raw bytes
    (written from its buffer: no pickled copy of the window on either side)."""
    arrays = result.pop("segments")
    conn.send((result, {k: (a.dtype.str, a.shape) for k, a in arrays.items()}))
    for a in arrays.values():
        conn.send_bytes(np.ascontiguousarray(a))


def _receive_result(conn, proc) -> dict:
    """_send_result's dict, each array read straight into its own buffer."""
    try:
        result, layout = conn.recv()
        segments = {}
        for k, (dtype, shape) in layout.items():
            segments[k] = np.empty(shape, dtype)
            conn.recv_bytes_into(segments[k].reshape(-1).view(np.uint8))  # bytes: recv_bytes_into counts items
    except (EOFError, OSError) as exc:
        raise _worker_failed(proc, exc) from exc
    return {**result, "segments": segments}


def _worker_failed(proc, exc: BaseException) -> ChildProcessError:
    """The error of a worker that ended (or broke its pipe) before its pass did: an OSError, so the
    CLI reports it as one line (exit 2), with how the worker ended."""
    proc.join(timeout=5)
    code = proc.exitcode
    if code is None:
        how = f"its pipe failed: {exc!r}"
    elif code < 0:
        how = f"killed by {signal.Signals(-code).name}" if -code in signal.valid_signals() else f"signal {-code}"
    else:
        how = f"exit code {code}"
    return ChildProcessError(f"a --jobs worker process ended before its share was done ({how})")


def _trim_heap() -> None:
    """Hand the C heap's freed pages back to the system (glibc's malloc_trim; nothing elsewhere):
    a share's segmenter, freed at the end of a pass, otherwise stays in the process's RSS."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (AttributeError, OSError):
        pass


def _context():
    """fork where the process has not loaded numba yet (the kernels load it on first use): the
    worker starts at once, its imports shared, and no thread of numba's or LLVM's is lost
    across the fork (OpenBLAS's threads are fork-safe); spawn otherwise (fresh interpreters)."""
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and "numba" not in sys.modules:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


@contextlib.contextmanager
def _blocked(signals):
    """signals held (pending) in this thread inside the block, and in what it forks or spawns."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class _Workers:
    """jobs - 1 worker processes for shares 1 .. jobs - 1 (share 0 is segmented by the reading
    process itself: one interpreter fewer), started once for both passes; terminated on the way
    out, Ctrl-C included."""

    def __init__(self, jobs: int, network, settings) -> None:
        ctx = _context()
        self.conns, self.procs = [], []
        try:
            # 3.12 warns of any fork beside a native (OpenBLAS) thread; SIGINT and SIGTERM blocked
            # (held, not lost: delivered here after the loop) until the worker has its own handlers
            with warnings.catch_warnings(), _blocked(_SIGNALS):
                warnings.simplefilter("ignore", DeprecationWarning)
                for _ in range(jobs - 1):
                    mine, theirs = ctx.Pipe()
                    # a forked worker closes its copies of the parent's ends (its own and the earlier
                    # workers'), else the parent's death never closes its pipe and it waits for ever
                    inherited = (*self.conns, mine) if ctx.get_start_method() == "fork" else ()
                    p = ctx.Process(target=_serve_shares, args=(theirs, network, settings, inherited), daemon=True)
                    p.start()
                    theirs.close()
                    self.conns.append(mine)
                    self.procs.append(p)
        except BaseException:
            self.close()
            raise

    def join(self) -> None:
        """Wait for the workers to end (after their last pass)."""
        for p in self.procs:
            p.join()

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
        for c in self.conns:  # this process's ends: no descriptor left per call (in-process use)
            c.close()

    def __enter__(self) -> "_Workers":
        return self

    def terminate(self) -> None:
        """End the workers now (their pipes then fail at once) and wait until they have."""
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.join()

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:  # an error or Ctrl-C: do not wait for the workers' current pass
            self.terminate()
        self.close()


class _Sender:
    """Sends one worker its items from a thread, so the reading process (segmenting share 0 too)
    never waits while the worker works: up to QUEUE_BATCHES batches wait in a bounded queue
    (memory stays bounded: the reader waits only when the worker falls that far behind). Writing
    to the pipe releases the GIL; a failed send (the worker died) is raised by the next put."""

    _STOP = object()

    def __init__(self, conn, proc) -> None:
        self.conn, self.proc, self.error = conn, proc, None
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUE_BATCHES)
        self.thread = threading.Thread(target=self._run, name="estimate-jobs-sender", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (obj := self.queue.get()) is not self._STOP:
            if self.error is None:  # after a failure the queue is still drained: put() never blocks for good
                try:
                    self.conn.send(obj)
                except BaseException as exc:  # noqa: BLE001 - handed to the reading thread
                    # without its traceback: its frames hold the pickle's memoryview of a BytesIO, and
                    # a collected cycle holding one crashes CPython ("deallocated BytesIO object has
                    # exported buffers", then SIGSEGV at exit)
                    self.error = exc.with_traceback(None)

    def _check(self) -> None:
        if self.error is not None:
            raise _worker_failed(self.proc, self.error) from self.error

    def put(self, obj) -> None:
        self._check()
        self.queue.put(obj)

    def finish(self) -> None:
        """Everything queued sent (the thread ends); raises a failed send."""
        self.stop()
        self._check()

    def stop(self) -> None:
        """The thread ended, once its pending sends are done or have failed."""
        self.queue.put(self._STOP)
        self.thread.join()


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
          span: float = math.inf, last: bool = True) -> list[dict]:
    """One pass over the log: the front and share 0's back here, the other shares' backs in the
    worker processes, fed through pipes by sender threads. Returns one dict per share for
    core.partition.combine (the front's counts in each)."""
    from ..core.partition import BackEstimator, FrontEstimator

    back = BackEstimator(network, settings, fixed)
    senders = [_Sender(c, p) for c, p in zip(workers.conns, workers.procs)] if workers is not None else []
    try:
        for s in senders:
            s.put((fixed, flush, last))
        queued: list[list] = [[] for _ in senders]  # each worker's items, sent SEND_BATCH at a time

        def send(j: int, plots, clock) -> None:
            if j == 0:
                back.add_share(plots, clock)
                return
            q = queued[j - 1]
            q.append((plots, clock))
            if len(q) >= SEND_BATCH:
                senders[j - 1].put(q)
                queued[j - 1] = []

        front = FrontEstimator(network, settings, jobs, send, READER_LOAD)  # share_cuts: none for one share
        counts = _read(bag, front, network, span)
        for s, q in zip(senders, queued):
            if q:
                s.put(q)
            s.put(None)
        for s in senders:
            s.finish()
        if flush:
            back.flush()
        results = [back.back_result()]
        del back
        if workers is not None:
            _trim_heap()
            results += [_receive_result(c, p) for c, p in zip(workers.conns, workers.procs)]
            if last:
                workers.join()
    except BaseException:
        # no sender thread outlives the pass: one still in its send at interpreter exit can crash it
        # (a daemon thread's pickle buffer freed under it); with the workers ended, its sends fail at once
        if workers is not None:
            workers.terminate()
        for s in senders:
            s.stop()
        raise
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
                               _pass(Path(bag), network, settings, fixed, jobs, True, workers, FIRST_PASS_SPAN,
                                     last=False))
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
