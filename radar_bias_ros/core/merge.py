"""Event-time merge of the per-radar plot streams in front of the OnlineEstimator.

Each radar's plots arrive on their own stream (one topic, one ASTERIX feed), each in time order,
but the streams interleave however the transport delivers them: at replay ×1000 a lag of 15 ms
on one topic is 15 s of plot time. The merge keeps a *watermark* W_k per radar (its newest plot
time, or the header stamp of an empty message on a topic that carries it) and hands the core
the plots older than

    frontier = ⌊(min over the radars waited for of W_k − slack) / step⌋ · step

in cells of `step` seconds of plot time, each cell sorted (time, radar, target, range, azimuth).
So the core sees the same cell sequence whatever the interleaving, and its result is the same
as long as no plot comes after its cell was released (slack absorbs a stream's own small
disorder, e.g. the plots of one antenna sector; such a plot is counted `late`).

A radar is not waited for (its plots are taken when they come; those older than the frontier
are `late`) when it is more than max_lateness behind on both clocks:
- on the *arrival clock*: nothing came from it, or the reference watermark (upper median of
  all W) passed its W, more than max_lateness ago; and
- in plot time: its W is more than max_lateness behind the reference.
The arrival clock is the wall clock in the live node and the log (receive) time of a bag
offline. Plot time alone cannot decide: a replay at ×100 with one topic 2 s late is 200 s of
plot time behind yet only 2 s late, and waiting for it keeps the result exact. Once the input
is idle (the end of a replay: the wall clock runs on) only the plot-time condition is left;
`estimate --no-flush` ends with the same decision (idle()), so it leaves exactly the plots an
idle node still holds. Which radars are waited for only changes *when* cells are released, not
what is in them, unless a dropped radar's plots then come late (counted).
The upper median (not the maximum) is the reference so one radar with a fast clock cannot make
all the others late. Plots stamped more than max_time_jump ahead of the newest watermark are
rejected as `time_jump` unless jump_confirm of them in a row show that the clock moved.

A re-sent plot (the radar, target and time of one the merge already took) is classified by plot
time alone, so the live node counts it as the in-process reference does whatever the timing:
`late` when it is more than RESEND_HORIZON behind its radar's newest plot (a stale re-send),
else `duplicate`, whether its original is still held (the core then counts it) or was already
released (the merge remembers the keys it released within RESEND_HORIZON of their radar's
newest plot, at most RESEND_MEMORY of them). Any other plot older than the frontier is `late`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from .estimator import EstimatorSettings, OnlineEstimator
from .network import Network
from .plots import PlotBatch, TimeJumpGuard
from .segmenter import ClosedSegment
from .validation import validate_plots


REF_QUANTUM = 1e-3  # [s, arrival clock]
MERGE_KEYS = ("max_lateness", "slack")  # parameters merge.<key>; step is fixed
RESEND_HORIZON = 30.0     # [s, plot time] a re-send this far behind its radar's newest plot is late
RESEND_MEMORY = 500_000   # released plots remembered at most (≈ 70 B each: ≤ 35 MB)


@dataclass(frozen=True)
class MergeSettings:
    """max_lateness [s, arrival clock]: a radar silent or behind this long is not waited for;
    slack [s, plot time]: disorder allowed within one radar's stream; step [s, plot time]: cell."""

    max_lateness: float = 5.0
    slack: float = 2.0
    step: float = 1.0

    @classmethod
    def from_parameters(cls, params: dict) -> "MergeSettings":
        """From ROS-style parameters: merge: {max_lateness, slack} (or merge.max_lateness, ...)."""
        values = dict(params.get("merge") or {})
        values.update({k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("merge.")})
        unknown = sorted(set(values) - set(MERGE_KEYS))
        if unknown:
            raise ValueError(f"unknown merge parameters {unknown} (known: {', '.join(MERGE_KEYS)})")
        try:
            return cls(**{k: float(v) for k, v in values.items()})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"merge parameters: {exc}") from None

    def __post_init__(self) -> None:
        for name in ("max_lateness", "slack", "step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0) or (name == "step" and value == 0):
                raise ValueError(f"merge {name} must be a finite number >= 0 (step > 0), got {value!r}")


class EventTimeMerge:
    """Watermarks per radar; push() plots as they arrive, release() the cells now complete."""

    def __init__(self, radar_count: int, settings: MergeSettings | None = None,
                 max_time_jump: float = math.inf, jump_confirm: int = 0) -> None:
        self.settings = settings or MergeSettings()
        self.max_time_jump, self.jump_confirm = float(max_time_jump), int(jump_confirm)
        m = radar_count
        self.watermark = np.full(m, -np.inf)      # W_k [s, plot time]
        self.last_arrival = np.full(m, -np.inf)   # arrival clock of radar k's newest evidence [s]
        self.latest_arrival = -math.inf           # arrival clock of the newest message of any radar [s]
        self.first_arrival = math.inf
        self.frontier = -math.inf                 # plots older than this have been released [s]
        self.rejected: Counter = Counter()        # late, duplicate, time_jump
        self.newest = np.full(m, -np.inf)         # newest plot time of each radar [s]
        self._released: list[PlotBatch] = []      # released plots (keys) within RESEND_HORIZON
        self._n_released = self._n_kept = 0
        self._sources: dict[str, set[int]] = {}   # stream -> radars seen on it
        # (arrival, upper-median watermark) each time the latter rose; arrivals closer than
        # REF_QUANTUM share one entry (lateness then reads up to that much high)
        self._ref = np.empty((1024, 2))
        self._n_ref = 0
        self._pending: list[PlotBatch] = []
        self._held = 0
        self._jump_guard = TimeJumpGuard()
        self.decided = np.ones(m, dtype=bool)     # the radars waited for at the last release

    # -- input ------------------------------------------------------------------------------
    def push(self, plots: PlotBatch, arrival: float, source: str = "", stamp: float | None = None) -> None:
        """One message of `source`: its plots (radar indices), arrival clock [s], header stamp [s]
        (used as watermark evidence only when the message is empty: a sector with no plot)."""
        arrival = float(arrival)  # NaN: no clock reading (it must not enter the clocks)
        arrival = self.latest_arrival if math.isnan(arrival) else max(arrival, self.latest_arrival)
        self.first_arrival = min(self.first_arrival, arrival)
        lead = float(self.watermark.max()) if len(self.watermark) else -np.inf
        plots = self._jump_guard(plots, lead, self.max_time_jump, self.jump_confirm, self.rejected)
        if len(plots):
            newest = self.newest.copy()
            np.maximum.at(newest, plots.radar, plots.time)
            stale = plots.time < newest[plots.radar] - RESEND_HORIZON
            resent = ~(plots.time < self.frontier) & stale
            if resent.any():  # a stale re-send of a held plot is late as if its original had gone
                resent[resent] = _member(plots[resent], self._held_plots())
            plots = self._reject_old(plots, stale, resent)
            self.newest = newest
        known = self._sources.setdefault(source, set())
        if len(plots):
            np.maximum.at(self.watermark, plots.radar, plots.time)
            radars = np.unique(plots.radar)
            known.update(radars.tolist())
            self.last_arrival[radars] = arrival
            self._pending.append(plots)
            self._held += len(plots)
        elif known and stamp is not None and self._plausible(stamp):
            idx = np.fromiter(known, dtype=np.int64)
            self.watermark[idx] = np.maximum(self.watermark[idx], stamp)
            self.last_arrival[idx] = arrival
        self.latest_arrival = arrival
        self._note_reference(arrival)

    def _note_reference(self, arrival: float) -> None:
        w = np.sort(self.watermark[np.isfinite(self.watermark)])  # of the radars heard so far
        ref = float(w[len(w) // 2]) if len(w) else -np.inf  # upper median
        n = self._n_ref
        if ref == -np.inf or (n and ref <= self._ref[n - 1, 1]):
            return
        if n and arrival - self._ref[n - 1, 0] < REF_QUANTUM:
            self._ref[n - 1, 1] = ref
            return
        if n == len(self._ref):
            self._ref = np.concatenate([self._ref, np.empty_like(self._ref)])
        self._ref[n] = arrival, ref
        self._n_ref = n + 1

    def push_many(self, plots: PlotBatch, message: np.ndarray, arrival: np.ndarray, source: list[str],
                  stamp: np.ndarray) -> bool:
        """Several messages at once, as push() one by one would take them: plots (all of them,
        message order), message (N,) index of each plot's message, arrival/source/stamp per
        message. False (nothing done) when a plot could be a time jump: then push() each."""
        lead = float(self.watermark.max()) if len(self.watermark) else -np.inf
        if lead == -np.inf or (len(plots) and float(plots.time.max()) > lead + self.max_time_jump):
            return False
        stale = plots.time < self._running_newest(plots, message) - RESEND_HORIZON
        if (stale & ~(plots.time < self.frontier)).any():  # may re-send a held plot: push() each
            return False
        arrival = np.maximum.accumulate(np.fmax(np.asarray(arrival, float), self.latest_arrival))  # NaN: none
        self.first_arrival = min(self.first_arrival, float(arrival[0]))
        if len(plots):
            self._jump_guard.run = 0
            np.maximum.at(self.newest, plots.radar, plots.time)
            keep = self._old_mask(plots, stale, np.zeros(len(plots), bool))
            plots, message = plots[keep], message[keep]
        if len(plots):
            np.maximum.at(self.watermark, plots.radar, plots.time)
            np.maximum.at(self.last_arrival, plots.radar, arrival[message])
            for m, k in set(zip(message.tolist(), plots.radar.tolist())):
                self._sources.setdefault(source[m], set()).add(k)
            self._pending.append(plots)
            self._held += len(plots)
        full = np.zeros(len(arrival), bool)
        full[message] = True
        for m in np.flatnonzero(~full).tolist():  # empty messages: header stamps as evidence
            known = self._sources.setdefault(source[m], set())
            if known and self._plausible(float(stamp[m])):
                idx = np.fromiter(known, dtype=np.int64)
                self.watermark[idx] = np.maximum(self.watermark[idx], stamp[m])
                self.last_arrival[idx] = arrival[m]
        self.latest_arrival = float(arrival[-1])
        self._note_reference(self.latest_arrival)
        return True

    def push_release_many(self, plots: PlotBatch, bounds: np.ndarray, arrival, source: list[str],
                          stamp) -> list[list[PlotBatch]]:
        """push() then release() per message, with the same outcome (counts, cells, state): plots
        of all the messages end to end, bounds (K+1,) their offsets, arrival/source/stamp per
        message; the cells released after each. Runs of messages go through one compiled pass
        (kernels.merge_messages) and their releases through one sort; a message that pass cannot
        decide (a time jump, a plot that may re-send another) goes through push() itself."""
        from . import kernels

        k_count = len(bounds) - 1
        cells: list[list[PlotBatch]] = [[] for _ in range(k_count)]
        if not kernels.ENABLED or not len(self.watermark):
            for m in range(k_count):
                self.push(plots[bounds[m]:bounds[m + 1]], arrival[m], source[m], stamp[m])
                cells[m] = self.release()
            return cells
        names: dict[str, int] = {}
        src = np.array([names.setdefault(s, len(names)) for s in source], np.int64)
        known = np.zeros((len(names), len(self.watermark)), bool)
        for name, j in names.items():
            known[j, list(self._sources.get(name, ()))] = True
        run = _Run(self, plots, np.asarray(bounds, np.int64), np.asarray(arrival, float),
                   np.asarray(stamp, float), src, known)
        m = 0
        while m < k_count:
            m = run.step(m, cells)
            for name in dict.fromkeys(source[run.start:m]):  # in push() order of first sight
                self._sources.setdefault(name, set()).update(np.flatnonzero(known[names[name]]).tolist())
            if m < k_count:  # one message the slow way
                self.push(plots[bounds[m]:bounds[m + 1]], arrival[m], source[m], stamp[m])
                cells[m] = self.release()
                known[src[m], list(self._sources[source[m]])] = True
                m += 1
        return cells

    def _running_newest(self, plots: PlotBatch, message: np.ndarray) -> np.ndarray:
        """(N,) the newest plot time of each plot's radar once its message is in (push() order)."""
        out = np.empty(len(plots))
        for k in np.unique(plots.radar).tolist():  # per radar, not per plot
            idx = np.flatnonzero(plots.radar == k)
            run = np.maximum(np.maximum.accumulate(plots.time[idx]), self.newest[k])
            m = message[idx]
            out[idx] = run[np.searchsorted(m, m, side="right") - 1]  # at the last plot of its message
        return out

    def _reject_old(self, plots: PlotBatch, stale: np.ndarray, resent: np.ndarray) -> PlotBatch:
        keep = self._old_mask(plots, stale, resent)
        return plots if keep.all() else plots[keep]

    def _old_mask(self, plots: PlotBatch, stale: np.ndarray, resent: np.ndarray) -> np.ndarray:
        """Count the plots below the frontier (`duplicate` when they re-send a released plot and
        are not stale, else `late`) and the stale re-sends of held plots (`late`); mask of the rest."""
        below = plots.time < self.frontier
        dup = below & ~stale
        if dup.any():
            dup[dup] = _member(plots[dup], self._released_near(plots.time[dup]))
        late = (below & ~dup) | resent
        self.rejected["duplicate"] += int(dup.sum())
        self.rejected["late"] += int(late.sum())
        return ~(dup | late)

    def _held_plots(self) -> PlotBatch:
        return PlotBatch.concatenate(self._pending)

    def _released_near(self, t: np.ndarray) -> PlotBatch:
        """The remembered released plots with times in [min t, max t] (each chunk time-sorted)."""
        parts = []
        for c in self._released:  # per release, not per plot
            a, b = np.searchsorted(c.time, float(t.min()), "left"), np.searchsorted(c.time, float(t.max()), "right")
            if b > a:
                parts.append(c[a:b])
        return PlotBatch.concatenate(parts)

    def _remember(self, out: PlotBatch, newest: np.ndarray | None = None) -> None:
        """Keep the keys of released plots within RESEND_HORIZON of their radar's newest plot
        (newest: at their release, default now; pruned when they doubled; the newest RESEND_MEMORY
        at most)."""
        self._released.append(out)
        self._n_released += len(out)
        if self._n_released <= max(2 * self._n_kept, 4096) and self._n_released <= RESEND_MEMORY:
            return
        newest = self.newest if newest is None else newest
        mem = PlotBatch.concatenate(self._released)
        mem = mem[np.argsort(mem.time, kind="stable")]
        mem = mem[mem.time >= newest[mem.radar] - RESEND_HORIZON][-RESEND_MEMORY:]
        self._released = [mem]
        self._n_released = self._n_kept = len(mem)

    def _plausible(self, stamp: float) -> bool:
        lead = float(self.watermark.max())
        return math.isfinite(stamp) and lead > -np.inf and stamp <= lead + self.max_time_jump

    # -- release ----------------------------------------------------------------------------
    def lateness(self, now: float | None = None) -> np.ndarray:
        """(M,) how long [s, arrival clock] each radar has been silent or behind the reference,
        at `now` (default: the latest arrival; inf: an input idle for ever, see idle())."""
        now = self.latest_arrival if now is None else max(float(now), self.latest_arrival)
        if not math.isfinite(now):
            return np.zeros(len(self.watermark))
        silent = now - np.maximum(self.last_arrival, self.first_arrival)
        n = self._n_ref
        idx = np.searchsorted(self._ref[:n, 1], self.watermark, side="right")
        behind = np.where(idx < n, now - self._ref[np.minimum(idx, max(n - 1, 0)), 0], 0.0)
        return np.maximum(silent, behind)

    def lag(self) -> np.ndarray:
        """(M,) plot time [s] each radar's watermark is behind the reference (upper median)."""
        n = self._n_ref  # a radar never heard is infinitely behind once another one was heard
        return np.maximum(self._ref[n - 1, 1] - self.watermark, 0.0) if n else np.zeros(len(self.watermark))

    def waited(self, now: float | None = None) -> np.ndarray:
        """(M,) bool: the radars the frontier waits for (see module doc), at `now`."""
        limit = self.settings.max_lateness
        return ~((self.lateness(now) > limit) & (self.lag() > limit))

    def release(self, now: float | None = None, freeze: bool = False) -> list[PlotBatch]:
        """The cells of plots below the new frontier, oldest first (empty cells omitted).

        now: the arrival clock [s] (the node's wall clock between messages); default the latest
        arrival, so an offline run decides at each message exactly as a live node receiving it.
        freeze: keep the radars waited for as last decided (a node that is itself behind cannot
        tell a late radar from one whose messages wait in its own queues)."""
        waited = self.decided if freeze else self.waited(now)
        self.decided = waited
        self._prune()
        if not waited.any():
            return []
        s = self.settings
        lowest = float(self.watermark[waited].min())
        if lowest == -np.inf:  # a radar not heard yet, still waited for
            return []
        bound = math.floor((lowest - s.slack) / s.step) * s.step
        if not bound > self.frontier:
            return []
        self.frontier = bound
        return self._take(bound)

    def idle(self) -> list[PlotBatch]:
        """release() as a live node does once its input has been idle for max_lateness: only the
        radars more than max_lateness behind in plot time are dropped. `estimate --no-flush` ends
        so, and its answer is then the idle node's exactly, whatever the clocks of arrival."""
        return self.release(math.inf)

    def flush(self) -> list[PlotBatch]:
        """Every held plot, in cells (end of a log); the frontier stays where it was."""
        return self._take(math.inf)

    def _take(self, bound: float) -> list[PlotBatch]:
        if not self._pending:
            return []
        held = PlotBatch.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        now = held.time < bound
        rest = held[~now]
        self._pending = [rest] if len(rest) else []
        self._held = len(rest)
        out = held[now]
        if not len(out):
            return []
        out = out[_cell_order(out)]
        self._remember(out)  # time-sorted
        return [out[a:b] for a, b in zip(*_cell_bounds(out, self.settings.step))]

    def _prune(self) -> None:
        """Forget the reference history below every reporting radar's watermark (a radar silent
        for max_lateness is not waited for whatever its watermark)."""
        n = self._n_ref
        reporting = (self.latest_arrival - np.maximum(self.last_arrival, self.first_arrival)
                     <= self.settings.max_lateness)
        if n < 256 or not reporting.any():
            return
        cut = int(np.searchsorted(self._ref[:n, 1], float(self.watermark[reporting].min()), side="right"))
        if cut > n // 2:  # amortised: move the tail only when at least half of it goes
            self._ref[:n - cut] = self._ref[cut:n]
            self._n_ref = n - cut

    @property
    def held(self) -> int:
        """Plots waiting for the frontier."""
        return self._held


class _Run:
    """EventTimeMerge.push_release_many's compiled runs: the arrays of one group of messages."""

    def __init__(self, merge: EventTimeMerge, plots: PlotBatch, bounds: np.ndarray, arrival: np.ndarray,
                 stamp: np.ndarray, source: np.ndarray, known: np.ndarray) -> None:
        self.merge, self.plots, self.bounds = merge, plots, bounds
        self.arrival, self.stamp, self.source, self.known = arrival, stamp, source, known
        self.time = np.ascontiguousarray(plots.time, float)
        self.radar = np.ascontiguousarray(plots.radar, np.int64)
        s = merge.settings
        self.settings = np.array([s.max_lateness, s.slack, s.step, merge.max_time_jump, RESEND_HORIZON,
                                  REF_QUANTUM])
        self.keep, self.check = np.zeros(len(plots), bool), np.zeros(len(plots), bool)
        self.start = 0

    def step(self, m0: int, cells: list[list[PlotBatch]]) -> int:
        """Messages m0.. through the compiled pass, up to the first it cannot decide (returned)."""
        from .kernels import merge_messages

        g, k_count, radars = self.merge, len(self.arrival), len(self.merge.watermark)
        self.start = m0
        need = g._n_ref + k_count - m0 + 1
        while len(g._ref) < need:
            g._ref = np.concatenate([g._ref, np.empty_like(g._ref)])
        clock = np.array([g.latest_arrival, g.first_arrival, g.frontier])
        n_ref = np.array([g._n_ref], np.int64)
        event_msg, event_bound = np.empty(k_count - m0, np.int64), np.empty(k_count - m0)
        event_newest, decided = np.empty((k_count - m0, radars)), np.empty(radars, bool)
        out = np.zeros(5, np.int64)
        merge_messages(self.time, self.radar, self.bounds, self.arrival, self.stamp, self.source, self.known, m0,
                       clock, g.watermark, g.last_arrival, g.newest, g._ref, n_ref, self.settings, self.keep,
                       self.check, event_msg, event_bound, event_newest, decided, out)
        stop, events, late, reset, keyed = out.tolist()
        if stop == m0:
            return stop
        g.latest_arrival, g.first_arrival, g.frontier = clock.tolist()
        g._n_ref = int(n_ref[0])
        g.decided = decided
        if reset:
            g._jump_guard.run = 0
        if keyed:  # as _old_mask counts
            g.rejected["duplicate"] += 0
            g.rejected["late"] += late
        a, b = int(self.bounds[m0]), int(self.bounds[stop])
        taken = self.plots[a:b][self.keep[a:b]] if not self.keep[a:b].all() else self.plots[a:b]
        if len(taken):
            g._pending.append(taken)
            g._held += len(taken)
        checks = np.flatnonzero(self.check[a:b]) + a
        self._release(event_msg[:events], event_bound[:events], event_newest[:events], checks, cells)
        return stop

    def _release(self, event_msg: np.ndarray, event_bound: np.ndarray, event_newest: np.ndarray,
                 checks: np.ndarray, cells: list[list[PlotBatch]]) -> None:
        """The held plots below each release's bound, as EventTimeMerge._take gives them; the
        plots `checks` (below the frontier, not stale) counted against the released plots each
        saw at its push (those of the releases after earlier messages)."""
        g, done = self.merge, 0
        seen = np.searchsorted(event_msg, np.searchsorted(self.bounds, checks, side="right") - 1, side="left")
        if not len(event_msg) or not g._pending:
            self._classify(checks)
            return
        held = PlotBatch.concatenate(g._pending) if len(g._pending) > 1 else g._pending[0]
        event = np.searchsorted(event_bound, held.time, side="right")  # the first bound above
        now = event < len(event_bound)
        rest = held[~now]
        g._pending = [rest] if len(rest) else []
        g._held = len(rest)
        out, event = held[now], event[now]
        order = _cell_order(out, event)
        out, event = out[order], event[order]
        ends = np.searchsorted(event, np.arange(len(event_bound) + 1), side="left").tolist()
        for e in np.unique(event).tolist():
            upto = int(np.searchsorted(seen, e, side="right"))  # the checks pushed before release e
            self._classify(checks[done:upto])
            done = upto
            g._remember(out[ends[e]:ends[e + 1]], event_newest[e])
        self._classify(checks[done:])
        if len(out):
            starts, stops = _cell_bounds(out, g.settings.step, event)
            for a, b, m in zip(starts.tolist(), stops.tolist(), event_msg[event[starts]].tolist()):
                cells[m].append(out[a:b])

    def _classify(self, checks: np.ndarray) -> None:
        """Count plots below the frontier, not stale: `duplicate` if they re-send a remembered
        released plot, else `late` (as EventTimeMerge._old_mask)."""
        if not len(checks):
            return
        p = self.plots[checks]
        dup = int(_member(p, self.merge._released_near(p.time)).sum())
        self.merge.rejected["duplicate"] += dup
        self.merge.rejected["late"] += len(p) - dup


def _cell_order(p: PlotBatch, *first: np.ndarray) -> np.ndarray:
    """The order (first keys.., time, radar, target, range, azimuth) of p's plots (stable):
    by the numeric keys (first.., time), then the plots that tie on them by the rest (the
    string sort only where needed: equal times are few)."""
    keys = (p.time, *first)
    order = np.lexsort(keys)
    same = np.ones(max(len(order) - 1, 0), bool)
    for k in keys:
        same &= k[order[1:]] == k[order[:-1]]
    if not same.any():
        return order
    tied = np.r_[same, False] | np.r_[False, same]
    pos = np.flatnonzero(tied)
    run = np.r_[0, np.cumsum(~same)][pos]
    idx = order[pos]
    target = p.target[idx] if p.target.dtype.kind == "U" else p.target[idx].astype(str)
    order[pos] = idx[np.lexsort((p.azimuth[idx], p.range[idx], target, p.radar[idx], run))]
    return order


def _cell_bounds(out: PlotBatch, step: float, cut: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends of the cells of `step` [s] of out (time-sorted; cut also where `cut` changes)."""
    cell = np.floor(out.time / step)
    change = cell[1:] != cell[:-1]
    if cut is not None:
        change |= cut[1:] != cut[:-1]
    cuts = np.flatnonzero(change) + 1
    return np.r_[0, cuts], np.r_[cuts, len(out)]


def _member(a: PlotBatch, b: PlotBatch) -> np.ndarray:
    """(len(a),) bool: a's plot has the (time, radar, target) of one of b's."""
    if not len(a) or not len(b):
        return np.zeros(len(a), bool)
    ga, gb = a.target.astype(str), b.target.astype(str)
    dtype = [("t", "f8"), ("r", "i8"), ("g", f"U{max(ga.dtype.itemsize, gb.dtype.itemsize, 4) // 4}")]

    def keys(p: PlotBatch, g: np.ndarray) -> np.ndarray:
        k = np.empty(len(p), dtype)
        k["t"], k["r"], k["g"] = p.time, p.radar, g
        return k
    return np.isin(keys(a, ga), keys(b, gb))


class MergedEstimator:
    """validation -> event-time merge -> OnlineEstimator: the one input path of the node and of
    `radar-bias estimate`. The core's own time-jump guard is off (the merge guards, before its
    watermarks); late and time_jump rejections are counted in core.rejected."""

    def __init__(self, network: Network, settings: EstimatorSettings | None = None,
                 merge: MergeSettings | None = None, core: OnlineEstimator | None = None) -> None:
        """core: the estimator behind the merge (an OnlineEstimator or a subclass, e.g. with
        reference reports); default OnlineEstimator(network, settings)."""
        settings = settings or EstimatorSettings()
        self.network = network
        self.core = core if core is not None else OnlineEstimator(network, settings)
        self.core.settings = replace(self.core.settings, max_time_jump=math.inf)
        self.merge = EventTimeMerge(len(network), merge, settings.max_time_jump, settings.jump_confirm)

    def push_columns(self, time, radar_id, target, range_, azimuth, *, arrival: float, source: str = "",
                     stamp: float | None = None) -> None:
        """One message as columns (times [s], radar id strings, targets, range [m], azimuth [rad])."""
        plots, rejected = validate_plots(self.network, time, radar_id, target, range_, azimuth)
        self.core.rejected.update(rejected)
        before = Counter(self.merge.rejected)
        self.merge.push(plots, arrival, source, stamp)
        self.core.rejected.update(self.merge.rejected - before)

    def push_messages(self, cols, counts: np.ndarray, arrival: np.ndarray, source: list[str],
                      stamp: np.ndarray) -> None:
        """Many messages at once (cdr.decode_plot_arrays: columns of all their plots, plots per
        message, −1 for an undecodable one, which is skipped), with the same outcome as
        push_columns() per message, in one vectorised pass when the plots are clean."""
        ok = counts >= 0
        counts, arrival, stamp = counts[ok], np.asarray(arrival, float)[ok], np.asarray(stamp, float)[ok]
        source = [s for s, good in zip(source, ok) if good]
        if not len(counts):
            return
        plots, rejected = validate_plots(self.network, cols.time, cols.radar_id, cols.target_id, cols.range,
                                         cols.azimuth)
        if not rejected:
            before = Counter(self.merge.rejected)
            message = np.repeat(np.arange(len(counts)), counts)
            if self.merge.push_many(plots, message, arrival, source, stamp):
                self.core.rejected.update(self.merge.rejected - before)
                return
        bounds = np.r_[0, np.cumsum(counts)]
        t = cols.time
        for m, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            self.push_columns(t[a:b], cols.radar_id[a:b], cols.target_id[a:b], cols.range[a:b], cols.azimuth[a:b],
                              arrival=float(arrival[m]), source=source[m], stamp=float(stamp[m]))

    def release(self, now: float | None = None, freeze: bool = False) -> list[ClosedSegment]:
        """Feed the core every complete cell (see EventTimeMerge.release); the segments that
        entered the window."""
        closed: list[ClosedSegment] = []
        for cell in self.merge.release(now, freeze):
            closed += self.core.add(cell)
        return closed

    def add_columns(self, time, radar_id, target, range_, azimuth, *, arrival: float, source: str = "",
                    stamp: float | None = None) -> list[ClosedSegment]:
        """push_columns() then release()."""
        self.push_columns(time, radar_id, target, range_, azimuth, arrival=arrival, source=source, stamp=stamp)
        return self.release()

    def add_many_columns(self, cols, counts, arrival, source, stamp) -> list[list[ClosedSegment]]:
        """add_columns() per message with the same outcome, the messages validated in one pass:
        cols: their columns end to end (.time [s], .radar_id, .target_id, .range, .azimuth),
        counts: plots per message; arrival, source, stamp: per message. The segments closed
        after each message. The merge takes the group in compiled runs (push_release_many), then
        the core its cells in order. With a rejected plot, each message goes through add_columns()."""
        bounds = np.r_[0, np.cumsum(counts, dtype=np.int64)].tolist()
        time = cols.time
        plots, rejected = validate_plots(self.network, time, cols.radar_id, cols.target_id, cols.range,
                                         cols.azimuth)
        spans = list(zip(bounds[:-1], bounds[1:]))
        if rejected:
            return [self.add_columns(time[a:b], cols.radar_id[a:b], cols.target_id[a:b], cols.range[a:b],
                                     cols.azimuth[a:b], arrival=arrival[m], source=source[m], stamp=stamp[m])
                    for m, (a, b) in enumerate(spans)]
        before = Counter(self.merge.rejected)
        cells = self.merge.push_release_many(plots, bounds, arrival, source, stamp)
        closed = [[c for cell in per_message for c in self.core.add(cell)] for per_message in cells]
        self.core.rejected.update(self.merge.rejected - before)
        return closed

    def idle(self) -> list[ClosedSegment]:
        """End of a log that a node would go on running after (EventTimeMerge.idle)."""
        closed: list[ClosedSegment] = []
        for cell in self.merge.idle():
            closed += self.core.add(cell)
        return closed

    def flush(self) -> list[ClosedSegment]:
        """End of a log: every held plot to the core, then every open segment closed."""
        closed: list[ClosedSegment] = []
        for cell in self.merge.flush():
            closed += self.core.add(cell)
        return closed + self.core.flush()

    def not_waited(self) -> list[str]:
        """Radar ids the merge no longer waited for (silent or late) at its last release."""
        return [rid for rid, ok in zip(self.network.radar_ids, self.merge.decided) if not ok]
