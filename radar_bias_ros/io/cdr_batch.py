"""Many RadarPlotArray CDR buffers decoded in one pass (the offline reader's bulk path).

cdr.decode_plot_array costs tens of µs of Python per message whatever its size; a real log
has 4–25 plots per message, so per-message decoding dominated offline runs. Here the
messages of a batch are joined into one byte array (or read where they lie, in an MCAP chunk:
decode_plot_table) and walked together: step j reads the j-th plot of every message still
having one, so the Python cost is per plot *index* (≤ the largest plot count), not per message;
the columns are then gathered once for all plots. After the first two plots, the messages whose
plots share one layout (the usual case: one radar, fixed-width ids) are read in one step
(_uniform_rest, proved as cdr.decode_plot_array's strided path proves it); only the others
go on plot by plot.

Exactness: the walk checks every length field against its message's end, every string's NUL
terminator and non-zero length, and that every string byte is ASCII. A message failing any
check (or with a non-ASCII string) is handed to cdr.decode_plot_array alone, which decodes it
(valid UTF-8) or raises CdrError as it always did; so the result equals per-message decoding
message for message, error text included (a string that is not valid UTF-8: "string is not
UTF-8", never "not ASCII": non-ASCII UTF-8 is valid), and a malformed message is rejected alone
without losing the rest of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import cdr
from .messages import PlotColumns
from .stamps import stamp_from_parts

_PAD = 64  # zero bytes after the joined buffers: reads past a message's end stay in the array


@dataclass
class DecodedBatch:
    """Plots of a batch of messages, one PlotColumns for all (message order kept).

    columns: the decoded messages' plots concatenated (header fields: the last message's);
    counts (K,): plots of each message, -1 where the message was rejected;
    header_stamp_ns (K,), header_frame_id (K,): each message's own header ("" / 0 if rejected;
    frame ids a numpy unicode array from the walk, an object array of str where a message was
    decoded alone: its id may end in NUL, which numpy's unicode drops);
    errors: (message index, CdrError text) of the rejected messages.
    """

    columns: PlotColumns
    counts: np.ndarray
    header_stamp_ns: np.ndarray
    header_frame_id: np.ndarray
    errors: list = field(default_factory=list)
    _ends: list | None = field(default=None, repr=False)  # cumulative plot counts, built on first use

    def message(self, i: int) -> PlotColumns | None:
        """The PlotColumns of message i alone (None when it was rejected)."""
        if self.counts[i] < 0:
            return None
        if self._ends is None or len(self._ends) != len(self.counts):
            self._ends = np.cumsum(np.maximum(self.counts, 0)).tolist()
        e = self._ends[i]
        a = e - int(self.counts[i])
        c = self.columns
        return PlotColumns(c.stamp_ns[a:e], c.radar_id[a:e], c.target_id[a:e], c.range[a:e], c.azimuth[a:e],
                           c.frame_id[a:e], header_stamp_ns=int(self.header_stamp_ns[i]),
                           header_frame_id=str(self.header_frame_id[i]))


class _Walk:
    """Messages in one byte array (raw[start[i]:start[i] + sizes[i]], then _PAD zero bytes at
    the end) and per-message cursors (payload-relative, as CDR alignment counts).

    bad (K,) marks messages the bulk route refuses (left to the per-message decoder)."""

    def __init__(self, raw: np.ndarray, start: np.ndarray, sizes: np.ndarray) -> None:
        self.raw = raw
        self.limit = len(self.raw) - _PAD
        self.base = start + 4  # absolute offset of each payload
        self.end = sizes - 4  # payload length [bytes]
        self.bad = sizes < 4
        ok = ~self.bad
        self.bad[ok] |= (self.raw[start[ok]] != 0) | (self.raw[start[ok] + 1] != 1)

    def u32(self, rows: np.ndarray, rel: np.ndarray) -> np.ndarray:
        """uint32 at payload offsets rel of messages rows; a read past the end marks it bad."""
        self.bad[rows[rel + 4 > self.end[rows]]] = True
        at = np.minimum(self.base[rows] + rel, self.limit)
        return self.gather(at, 4).view("<u4").reshape(-1).astype(np.int64)

    def string(self, rows: np.ndarray, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(CDR length n incl. NUL, offset after) of the strings whose length field is at rel
        (aligned to 4 here); past the end or empty (n = 0, no NUL) marks the message bad."""
        rel = rel + (-rel % 4)
        n = self.u32(rows, rel)
        after = rel + 4 + n
        self.bad[rows[(after > self.end[rows]) | (n == 0)]] = True
        return n, after

    def text(self, msg: np.ndarray, body: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Unicode column of the strings of CDR length n whose bodies are at payload offsets body
        of messages msg. Refused (message marked bad, value undefined): no NUL terminator, a body
        byte NUL or not ASCII (cdr.decode_plot_array's UTF-8 decoding then decides).

        ASCII bytes widened to UCS-4 code units are numpy's unicode: a cast of integers, not
        numpy's bytes-to-str conversion (measured 40× slower)."""
        ok = ~self.bad[msg]
        live = n[ok]
        if not live.size:
            return np.zeros(len(msg), "<U1")
        lo, hi = int(live.min()), int(live.max())
        width = max(hi - 1, 1)
        out = None if lo == hi and ok.all() else np.zeros(len(msg), f"<U{width}")
        for size in ([lo] if lo == hi else np.unique(live).tolist()):
            sel = np.flatnonzero(ok & (n == size)) if out is not None else np.arange(len(msg))
            chars = self.gather(self.base[msg[sel]] + body[sel], size)
            body_chars = chars[:, :-1]
            clean = (chars[:, -1] == 0) & ~np.any(body_chars - np.uint8(1) >= 127, axis=1)  # 1..127
            self.bad[msg[sel[~clean]]] = True
            codes = np.zeros((len(sel), width), np.uint32)
            codes[:, :size - 1] = body_chars
            if out is None:
                return codes.view(f"<U{width}").reshape(-1)
            out[sel] = codes.view(f"<U{width}").reshape(-1)
        return out

    def gather(self, at: np.ndarray, size: int) -> np.ndarray:
        """(P, size) bytes at absolute offsets at (rows of a sliding window: one index per row)."""
        return np.lib.stride_tricks.sliding_window_view(self.raw, size)[at]

    @staticmethod
    def of(buffers: Sequence[bytes]) -> "_Walk":
        """The walk of separate buffers (joined)."""
        sizes = np.fromiter((len(b) for b in buffers), np.int64, len(buffers))
        raw = np.frombuffer(b"".join(buffers) + bytes(_PAD), np.uint8)
        return _Walk(raw, np.r_[0, np.cumsum(sizes)[:-1]].astype(np.int64), sizes)


def _stamps(raw8: np.ndarray) -> np.ndarray:
    """(P, 8) bytes of builtin_interfaces/Time → int64 ns (INVALID_STAMP for a bad nanosec)."""
    parts = np.ascontiguousarray(raw8).view("<i4")
    return np.asarray(stamp_from_parts(parts[:, 0], parts[:, 1].view("<u4")), np.int64)


SMALL_BATCH = 32  # fewer messages: read one by one (the walk's numpy steps cost more), measured


def decode_plot_arrays(buffers: Sequence[bytes]) -> DecodedBatch:
    """RadarPlotArray CDR buffers → DecodedBatch (equal to cdr.decode_plot_array per message).

    The one bulk decoder of plot messages: bag reading (io.bag) and the node's receive queue
    (cdr.decode_plot_arrays). Measured on 4–25-plot messages: the walk costs 14 µs per message
    in batches of 1024, 49 in batches of 64, 345 in batches of 8; read one by one, ≈ 70."""
    if len(buffers) < SMALL_BATCH:
        return _one_by_one(buffers)
    return _with_fallback(buffers.__getitem__, _walked(_Walk.of(buffers)))


def decode_plot_table(raw: bytes, start: np.ndarray, size: np.ndarray) -> DecodedBatch:
    """decode_plot_arrays of the RadarPlotArrays at raw[start[i]:start[i] + size[i]] (one MCAP
    chunk's messages, io.mcap_scan.MessageTable) without a bytes object per message."""
    start, size = np.asarray(start, np.int64), np.asarray(size, np.int64)

    def one(i: int) -> bytes:
        a = int(start[i])
        return raw[a:a + int(size[i])]

    if len(start) < SMALL_BATCH:
        return _one_by_one([one(i) for i in range(len(start))])
    padded = np.frombuffer(raw + bytes(_PAD), np.uint8) if len(raw) else np.zeros(_PAD, np.uint8)
    return _with_fallback(one, _walked(_Walk(padded, start, size)))


def _walked(w: _Walk) -> DecodedBatch:
    """The bulk walk (see the module doc); messages it refuses have count -1 (_with_fallback)."""
    k = len(w.bad)
    rows = np.flatnonzero(~w.bad)
    frame_n, rel = w.string(rows, np.full(len(rows), 8, np.int64))  # after the header stamp
    rel = rel + (-rel % 4)
    n = w.u32(rows, rel)
    rel = rel + 4
    w.bad[rows[n * 24 > w.end[rows] - rel]] = True  # as _Reader.count(24)
    count, cursor = np.zeros(k, np.int64), np.zeros(k, np.int64)
    count[rows], cursor[rows] = n, rel
    steps = []  # per plot index j, every message having a plot j: msg, start, 3 string lengths, range
    walking = ~w.bad  # messages read plot by plot
    for j in range(int(count[~w.bad].max(initial=0))):
        if j == 2:  # plots 2… of the messages whose plots all share plot 1's layout, at once
            done, step = _uniform_rest(w, count, steps[1])
            steps.append(step)
            walking[done] = False
        act = np.flatnonzero((count > j) & walking & ~w.bad)
        if not act.size:
            break
        steps.append(_plot_step(w, act, cursor))
    t = np.concatenate(steps, axis=1) if steps else np.zeros((6, 0), np.int64)
    t = t[:, ~w.bad[t[0]]]
    t = t[:, np.argsort(t[0], kind="stable")]  # plot-index order → message order, plots in order
    msg, start, fl, rl, tl, o_range = t
    o_frame = start + 12  # body; its length field is at start + 8
    o_radar = _next_field(start + 8, fl)
    o_target = _next_field(o_radar, rl)
    strings = [w.text(msg, o, ln) for o, ln in ((o_frame, fl), (o_radar + 4, rl), (o_target + 4, tl))]
    hdr = rows[~w.bad[rows]]
    frames_of = w.text(hdr, np.full(len(hdr), 12, np.int64), frame_n[~w.bad[rows]])
    good = ~w.bad
    keep = good[msg]
    base = w.base[msg[keep]]
    stamp = _stamps(w.gather(base + start[keep], 8))
    values = np.ascontiguousarray(w.gather(base + o_range[keep], 16)).view("<f8").astype(float)
    frame, radar, target = strings if keep.all() else (s[keep] for s in strings)
    cols = PlotColumns(stamp, radar, target, values[:, 0].copy(), values[:, 1].copy(), frame)
    counts = np.where(good, count, -1)
    header_stamp = np.zeros(k, np.int64)
    frames = np.zeros(k, frames_of.dtype)
    g = np.flatnonzero(good)
    if g.size:
        header_stamp[g] = _stamps(w.gather(w.base[g], 8))
        frames[g] = frames_of[good[hdr]]
        cols.header_stamp_ns, cols.header_frame_id = int(header_stamp[g[-1]]), str(frames[g[-1]])
    return DecodedBatch(cols, counts, header_stamp, frames)


def _plot_step(w: _Walk, act: np.ndarray, cursor: np.ndarray) -> np.ndarray:
    """The next plot of messages act, read at their cursors (moved past it): (6, len(act))
    rows msg, start, the three CDR string lengths, range offset."""
    start = cursor[act] + (-cursor[act] % 4)
    fl, r = w.string(act, start + 8)
    rl, r = w.string(act, r)
    tl, r = w.string(act, r)
    o_range = r + (-r % 8)
    w.bad[act[o_range + 16 > w.end[act]]] = True
    cursor[act] = o_range + 16
    return np.stack([act, start, fl, rl, tl, o_range])


def _uniform_rest(w: _Walk, count: np.ndarray, second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(messages done, their plots 2… as _plot_step rows) for the messages whose plots 2… all
    lie at plot 1's stride with plot 1's string lengths.

    Plot 1 starts 8-aligned (after a float64), so with equal string lengths every later plot has
    its layout and size (stride): if every length field sits where the stride predicts with the
    predicted value and the last plot ends inside the message, a sequential read finds exactly
    these offsets (induction), all bounds and non-zero lengths checked by plot 1's step."""
    act, start, fl, rl, tl, o_range = second
    stride = o_range + 16 - start
    rest = count[act] - 2
    sel = np.flatnonzero((rest > 0) & ~w.bad[act] & (start + (rest + 1) * stride <= w.end[act]))
    act, start, fl, rl, tl, o_range, stride, rest = (x[sel] for x in (act, start, fl, rl, tl, o_range, stride, rest))
    o_radar = _next_field(start + 8, fl) - start  # offsets of the length fields in a plot
    o_target = _next_field(o_radar + start, rl) - start
    owner = np.repeat(np.arange(len(act)), rest)
    j = np.arange(len(owner)) - np.repeat(np.cumsum(rest) - rest, rest) + 1  # plot index − 1
    at = start[owner] + j * stride[owner]
    base = w.base[act[owner]] + at
    fields = w.gather(np.concatenate([base + 8, base + o_radar[owner], base + o_target[owner]]), 4)
    got = np.ascontiguousarray(fields).view("<u4").reshape(3, -1)
    odd = (got[0] != fl[owner]) | (got[1] != rl[owner]) | (got[2] != tl[owner])
    mixed = np.zeros(len(act), bool)
    mixed[owner[odd]] = True
    keep = ~mixed[owner]
    o = owner[keep]
    rows = np.stack([act[o], at[keep], fl[o], rl[o], tl[o], at[keep] + (o_range - start)[o]])
    return act[~mixed], rows


def _one_by_one(buffers: Sequence[bytes], small: int = 16) -> DecodedBatch:
    """decode_plot_arrays of a few messages, each read alone: up to `small` plots by the tight
    loop of cdr._small_plots (the rows of all turned into columns once), larger ones or ones
    it refuses (or with non-ASCII ids, which it reads differently) by cdr.decode_plot_array."""
    k = len(buffers)
    counts, stamps, frames = np.full(k, -1, np.int64), np.zeros(k, np.int64), [""] * k
    parts, rows, errors = [], [], []
    for i, data in enumerate(buffers):
        try:
            r = cdr._Reader(data, "RadarPlotArray")
            head = r.header()
            n = r.count(24)
            got = cdr._small_plots(r, n) if n <= small else None
        except cdr.CdrError:
            got = None
        if got is not None and all(x[2].isascii() and x[3].isascii() and x[4].isascii() for x in got):
            rows.extend(got)
        else:
            try:
                single = cdr.decode_plot_array(data)
            except cdr.CdrError as exc:  # non-UTF-8 strings too: "string is not UTF-8 ..."
                errors.append((i, str(exc)))
                continue
            if rows:
                parts.append(cdr._rows_to_columns(rows))
                rows = []
            parts.append(single)
            head, n = (single.header_stamp_ns, single.header_frame_id), len(single)
        counts[i], (stamps[i], frames[i]) = n, head
    if rows or not parts:
        parts.append(cdr._rows_to_columns(rows))
    cols = PlotColumns.concatenate(parts) if len(parts) > 1 else parts[0]
    good = np.flatnonzero(counts >= 0)
    if good.size:
        cols.header_stamp_ns, cols.header_frame_id = int(stamps[good[-1]]), frames[good[-1]]
    return DecodedBatch(cols, counts, stamps, _objects(frames), errors)


def _objects(values: list) -> np.ndarray:
    """(K,) object array of the K str values (kept as they are: numpy unicode drops a trailing NUL)."""
    out = np.empty(len(values), object)
    out[:] = values
    return out


def _next_field(length_field: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Payload offset of the (4-aligned) length field after a string of CDR length n whose own
    length field is at length_field."""
    e = length_field + 4 + n
    return e + (-e % 4)


def _with_fallback(buffer, batch: DecodedBatch) -> DecodedBatch:
    """Decode the messages the bulk walk refused one by one (cdr.decode_plot_array decides);
    buffer(i): the CDR of message i."""
    refused = np.flatnonzero(batch.counts < 0).tolist()
    if not refused:
        return batch
    parts, counts = [], batch.counts.copy()
    ends = np.cumsum(np.maximum(batch.counts, 0))
    prev = 0
    frames = batch.header_frame_id.tolist()
    for i in refused:
        try:
            single = cdr.decode_plot_array(buffer(i))
        except cdr.CdrError as exc:  # its text, whatever the route (non-UTF-8: "string is not UTF-8 ...")
            batch.errors.append((i, str(exc)))
            continue
        counts[i] = len(single)
        batch.header_stamp_ns[i] = single.header_stamp_ns
        frames[i] = single.header_frame_id
        parts.append((i, single))
    if not parts:
        return batch
    batch.header_frame_id = _objects(frames)
    # splice the singly decoded messages in at their places
    pieces, c = [], batch.columns
    for i, single in parts:
        cut = int(ends[i])
        pieces.append(_slice(c, prev, cut))
        pieces.append(single)
        prev = cut
    pieces.append(_slice(c, prev, len(c)))
    cols = PlotColumns.concatenate(pieces)
    last = int(np.flatnonzero(counts >= 0)[-1])
    cols.header_stamp_ns, cols.header_frame_id = int(batch.header_stamp_ns[last]), frames[last]
    batch.columns, batch.counts = cols, counts
    return batch


def _slice(c: PlotColumns, a: int, e: int) -> PlotColumns:
    return PlotColumns(c.stamp_ns[a:e], c.radar_id[a:e], c.target_id[a:e], c.range[a:e], c.azimuth[a:e],
                       c.frame_id[a:e])
