"""Plot messages as runs of arrays (PlotGroup), the bag reader's group path (BagReader.plot_groups).

A chunk's messages are decoded when it is read, in one pass over its bytes (cdr_batch.
decode_plot_table on the mcap_scan.MessageTable), into a _Run: the plots end to end plus one
array entry per message (log time, arrival order, channel, plot count, header). Runs wait, as
mcap_scan.merged's heap does, until the next chunk starts later than their log times, then are
released in (log time, arrival) order: the order, values, rejections and errors of the
per-message route (plot_messages), without a Python object per message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import cdr
from .cdr_batch import _objects, decode_plot_arrays, decode_plot_table
from .mcap_scan import MessageTable

_REJECTED, _UNDECIDED = -1, -2  # counts of a message that failed to decode / on an unknown channel


@dataclass
class PlotGroup:
    """Consecutive decoded plot messages in log-time order, as arrays.

    columns: their plots end to end (header fields: the last message's);
    counts (K,) int64: plots per message; log_time_ns (K,) uint64 [ns]; topic (K,) numpy
    unicode; header_stamp_ns (K,) int64 [ns]; header_frame_id (K,) numpy array of str.
    """

    columns: cdr.PlotColumns
    counts: np.ndarray
    log_time_ns: np.ndarray
    topic: np.ndarray
    header_stamp_ns: np.ndarray
    header_frame_id: np.ndarray

    def __len__(self) -> int:
        return len(self.counts)

    def bounds(self) -> np.ndarray:
        """(K + 1,) where each message's plots start in columns (and where the last ends)."""
        return np.r_[0, np.cumsum(self.counts)].astype(np.int64)

    def slice(self, a: int, b: int, bounds: np.ndarray | None = None) -> "PlotGroup":
        """Messages a..b-1 (views; bounds: self.bounds() if known)."""
        bounds = self.bounds() if bounds is None else bounds
        p, q = int(bounds[a]), int(bounds[b])
        c = self.columns
        cols = cdr.PlotColumns(c.stamp_ns[p:q], c.radar_id[p:q], c.target_id[p:q], c.range[p:q], c.azimuth[p:q],
                               c.frame_id[p:q])
        if b > a:
            cols.header_stamp_ns, cols.header_frame_id = int(self.header_stamp_ns[b - 1]), str(self.header_frame_id[b - 1])
        return PlotGroup(cols, self.counts[a:b], self.log_time_ns[a:b], self.topic[a:b], self.header_stamp_ns[a:b],
                         self.header_frame_id[a:b])

    @staticmethod
    def concatenate(parts: list["PlotGroup"]) -> "PlotGroup":
        """One group of the parts' messages in order."""
        if len(parts) == 1:
            return parts[0]
        cols = cdr.PlotColumns.concatenate([p.columns for p in parts])
        return PlotGroup(cols, *(np.concatenate([getattr(p, f) for p in parts]) for f in
                                 ("counts", "log_time_ns", "topic", "header_stamp_ns", "header_frame_id")))

    def messages(self) -> list:
        """[(topic, log time [ns], PlotColumns)] per message (the per-message view, for tests)."""
        bounds = self.bounds()
        return [(str(self.topic[i]), int(self.log_time_ns[i]), self.slice(i, i + 1, bounds).columns)
                for i in range(len(self))]


_PLOT_FIELDS = cdr.PlotColumns.FIELDS


@dataclass
class _Run:
    """Messages of one file decoded on arrival, waiting for their turn in log-time order.

    log_time (K,) uint64; seq (K,) arrival index in the file; channel (K,); counts (K,): plots,
    _REJECTED or _UNDECIDED; bounds (K + 1,) plot offsets in cols; header_stamp (K,),
    header_frame (K,); errors {seq: CdrError text}; raws {seq: CDR} of the undecided ones."""

    log_time: np.ndarray
    seq: np.ndarray
    channel: np.ndarray
    counts: np.ndarray
    bounds: np.ndarray
    cols: cdr.PlotColumns
    header_stamp: np.ndarray
    header_frame: np.ndarray
    errors: dict
    raws: dict

    def __len__(self) -> int:
        return len(self.seq)

    def take(self, idx: np.ndarray) -> "_Run":
        """The messages idx (any order), as a run."""
        idx = np.asarray(idx, np.int64)
        n = len(idx)
        if n == len(self) and (n == 0 or (idx[0] == 0 and np.all(np.diff(idx) == 1))):
            return self
        if n and idx[-1] - idx[0] == n - 1 and np.all(np.diff(idx) == 1):  # a contiguous range: views
            a, b = int(idx[0]), int(idx[-1]) + 1
            p, q = int(self.bounds[a]), int(self.bounds[b])
            cols = cdr.PlotColumns(*(getattr(self.cols, f)[p:q] for f in _PLOT_FIELDS))
            bounds = self.bounds[a:b + 1] - p
        else:
            plots = np.maximum(self.counts[idx], 0)
            bounds = np.r_[0, np.cumsum(plots)].astype(np.int64)
            rows = np.repeat(self.bounds[idx] - bounds[:-1], plots) + np.arange(int(bounds[-1]))
            cols = cdr.PlotColumns(*(getattr(self.cols, f)[rows] for f in _PLOT_FIELDS))
        seqs = set(self.seq[idx].tolist()) if self.errors or self.raws else set()
        return _Run(self.log_time[idx], self.seq[idx], self.channel[idx], self.counts[idx], bounds, cols,
                    self.header_stamp[idx], self.header_frame[idx],
                    {s: e for s, e in self.errors.items() if s in seqs}, {s: r for s, r in self.raws.items() if s in seqs})

    def split(self, mask: np.ndarray) -> tuple["_Run", "_Run"]:
        """(messages where mask, the others), order kept."""
        return self.take(np.flatnonzero(mask)), self.take(np.flatnonzero(~mask))

    def concatenate(self, other: "_Run") -> "_Run":
        if not len(self):
            return other
        if not len(other):
            return self
        cols = cdr.PlotColumns.concatenate([self.cols, other.cols])
        return _Run(*(np.concatenate([getattr(self, f), getattr(other, f)]) for f in
                      ("log_time", "seq", "channel", "counts")),
                    np.r_[self.bounds[:-1], other.bounds + self.bounds[-1]], cols,
                    np.concatenate([self.header_stamp, other.header_stamp]),
                    np.concatenate([_as_objects(self.header_frame), _as_objects(other.header_frame)])
                    if self.header_frame.dtype != other.header_frame.dtype else
                    np.concatenate([self.header_frame, other.header_frame]),
                    {**self.errors, **other.errors}, {**self.raws, **other.raws})


def _as_objects(a: np.ndarray) -> np.ndarray:
    return a if a.dtype == object else _objects(a.tolist())


def _single_run(seq: int, log_time: int, channel: int, cols: cdr.PlotColumns | None, error: str = "",
                raw: bytes | None = None) -> _Run:
    """A run of one message: decoded (cols), rejected (error) or undecided (raw)."""
    count = len(cols) if cols is not None else (_UNDECIDED if raw is not None else _REJECTED)
    c = cols if cols is not None else cdr.PlotColumns.empty()
    return _Run(np.array([log_time], np.uint64), np.array([seq], np.int64), np.array([channel], np.int64),
                np.array([count], np.int64), np.array([0, len(c)], np.int64), c,
                np.array([c.header_stamp_ns if cols is not None else 0], np.int64),
                _objects([c.header_frame_id if cols is not None else ""]),
                {seq: error} if error else {}, {seq: raw} if raw is not None else {})


def _decode_single(kind: str, data: bytes) -> tuple[cdr.PlotColumns | None, str]:
    """A message decoded alone: (columns, "") or (None, CdrError text), as plot_messages does."""
    if kind == cdr.PLOT_ARRAY:
        batch = decode_plot_arrays([data])
        return (batch.message(0), "") if batch.counts[0] >= 0 else (None, batch.errors[0][1])
    try:
        return cdr.decode_plot(data), ""
    except cdr.CdrError as exc:
        return None, str(exc)


def arrived(table: MessageTable, channels: dict, seq0: int, types: tuple[str, ...]) -> _Run:
    """The run of a table's messages on plot channels (of `types`) or on channels not known yet
    (kept undecided: plot_messages decides a channel at its first message's turn); RadarPlotArrays
    decoded in one pass, RadarPlots alone. seq0: arrival index of the table's first message."""
    uniq, inverse = np.unique(table.channel, return_inverse=True)
    kind = [channels[c].type_name if c in channels else None for c in uniq.tolist()]
    code = np.array([1 if k == cdr.PLOT_ARRAY else 2 if k in types else 3 if c not in channels else 0
                     for c, k in zip(uniq.tolist(), kind)], np.int8)[inverse.reshape(-1)]
    seq = seq0 + np.arange(len(table), dtype=np.int64)
    parts = []
    arrays = np.flatnonzero(code == 1)
    if arrays.size:
        batch = decode_plot_table(table.raw, table.start[arrays], table.size[arrays])
        counts = batch.counts.astype(np.int64)
        bounds = np.r_[0, np.cumsum(np.maximum(counts, 0))].astype(np.int64)
        parts.append(_Run(table.log_time[arrays], seq[arrays], table.channel[arrays], counts, bounds,
                          batch.columns, batch.header_stamp_ns, batch.header_frame_id,
                          {int(seq[arrays[i]]): text for i, text in batch.errors}, {}))
    for i in np.flatnonzero(code >= 2).tolist():
        a = int(table.start[i])
        data = table.raw[a:a + int(table.size[i])]
        t, c = int(table.log_time[i]), int(table.channel[i])
        if code[i] == 3:
            parts.append(_single_run(int(seq[i]), t, c, None, raw=data))
        else:
            cols, error = _decode_single(cdr.PLOT, data)
            parts.append(_single_run(int(seq[i]), t, c, cols, error))
    run = _empty_run()
    for p in parts:
        run = run.concatenate(p)
    return run.take(np.argsort(run.seq, kind="stable")) if len(parts) > 1 else run


def _empty_run() -> _Run:
    e = np.empty(0, np.int64)
    return _Run(np.empty(0, np.uint64), e, e.copy(), e.copy(), np.zeros(1, np.int64), cdr.PlotColumns.empty(),
                e.copy(), np.empty(0, "<U1"), {}, {})


def released(run: _Run, scan, kinds: dict, types: tuple[str, ...], check) -> tuple:
    """(PlotGroup of the run's decoded plot messages in (log time, arrival) order or None,
    rejected messages, the first one's error text, whether any was on a plot channel).

    kinds: the file's channel decisions (channel id → type or None), made as plot_messages
    makes them: at a channel's first message in this order, `check`(channel, path) then."""
    if not len(run):
        return None, 0, "", False
    order = np.lexsort((run.seq, run.log_time))
    run = run.take(order)
    uniq, first = np.unique(run.channel, return_index=True)
    for c in uniq[np.argsort(first)].tolist():
        if c not in kinds:
            ch = scan.channels.get(c)
            kinds[c] = ch.type_name if ch is not None and ch.type_name in types else None
            if kinds[c] is not None:
                check(ch, str(scan.path))
    plot_channels = [c for c in uniq.tolist() if kinds[c] is not None]
    keep = np.isin(run.channel, plot_channels)
    if not keep.any():
        return None, 0, "", False
    run = run.take(np.flatnonzero(keep))
    run = _decide(run, kinds)
    bad = np.flatnonzero(run.counts == _REJECTED)
    first_error = run.errors[int(run.seq[bad[0]])] if bad.size else ""
    good = run.take(np.flatnonzero(run.counts >= 0))
    topic_of = {c: scan.channels[c].topic for c in plot_channels}
    uniq, inverse = np.unique(good.channel, return_inverse=True)
    topics = np.array([topic_of[c] for c in uniq.tolist()], dtype=str)[inverse.reshape(-1)] if len(good) \
        else np.empty(0, "<U1")
    cols = good.cols
    if len(good):
        cols.header_stamp_ns, cols.header_frame_id = int(good.header_stamp[-1]), str(good.header_frame[-1])
    group = PlotGroup(cols, good.counts, good.log_time, topics, good.header_stamp, good.header_frame)
    return group, int(bad.size), first_error, True


def _decide(run: _Run, kinds: dict) -> _Run:
    """Decode the undecided messages (their channel was not known when they were read) now."""
    todo = np.flatnonzero(run.counts == _UNDECIDED)
    if not todo.size:
        return run
    out = _empty_run()
    prev = 0
    for i in todo.tolist():
        out = out.concatenate(run.take(np.arange(prev, i)))
        s = int(run.seq[i])
        cols, error = _decode_single(kinds[int(run.channel[i])], run.raws[s])
        out = out.concatenate(_single_run(s, int(run.log_time[i]), int(run.channel[i]), cols, error))
        prev = i + 1
    return out.concatenate(run.take(np.arange(prev, len(run))))
