"""CDR (XCDR1, little endian) codec of the radar_bias_msgs messages, vectorised with numpy.

Wire format as rmw_fastrtps writes it: a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE),
then the fields in declaration order, each primitive aligned to its own size (float64 to 8)
counted from the end of the header; a string is a uint32 length including the NUL terminator,
the bytes and the NUL; a sequence is a uint32 count then its elements (an empty sequence adds
no alignment); the whole buffer is zero-padded to a multiple of 4 bytes.

RadarPlotArray is decoded without a per-plot Python loop whenever all plots of a message have
the same string lengths (the usual case: one radar's scan, fixed-width Mode S ids): the layout
of plots 2…N is then a constant stride, proved by checking every length field at the predicted
offsets, and the columns are strided numpy views. Otherwise a short loop finds the plot
offsets and the columns are gathered with numpy.

The message values live in messages.py, the definitions (schemas, hashes) in msgdefs.py and the
time conversions in stamps.py; their names are re-exported here, where callers import them.
"""

from __future__ import annotations

import struct

import numpy as np

from .messages import BiasEstimateMsg, PlotColumns, ReferenceColumns, solution_message  # noqa: F401  (re-export)
from .msgdefs import (  # noqa: F401  (re-export)
    BIAS_ESTIMATE, HEADER, PLOT, PLOT_ARRAY, REFERENCE, REFERENCE_ARRAY, TIME, ament_prefixes,
    msg_text, parse_fields, schema_text, type_hash)
from .stamps import INVALID_STAMP, ns_to_seconds, seconds_to_ns  # noqa: F401  (re-export)
from .stamps import split_ns as _split_ns
from .stamps import stamp_from_parts as _stamp

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F64X2 = struct.Struct("<dd")


class CdrError(ValueError):
    """A buffer that is not a valid CDR encoding of the expected message."""


# --------------------------------------------------------------------------- encoding helpers


def _as_str_array(values, n: int, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim == 0:
        arr = np.full(n, str(arr))
    if arr.shape != (n,):
        raise ValueError(f"{what}: expected {n} values, got shape {arr.shape}")
    return arr.astype(str)


def _encoded_strings(arr: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(N,) str → (N, W) uint8 bytes (zero-padded) and (N,) lengths without NUL."""
    uniq, inverse = np.unique(arr, return_inverse=True)
    try:
        enc = [u.encode("ascii") for u in uniq.tolist()]
    except UnicodeEncodeError:
        raise ValueError(f"{what}: ids must be ASCII") from None
    width = max((len(e) for e in enc), default=0)
    table = np.zeros((len(enc), max(width, 1)), np.uint8)
    for k, e in enumerate(enc):
        table[k, :len(e)] = np.frombuffer(e, np.uint8)
    lengths = np.array([len(e) for e in enc], np.int64)
    return table[inverse.reshape(-1)], lengths[inverse.reshape(-1)]


def _put(buf: np.ndarray, offsets: np.ndarray, values: np.ndarray) -> None:
    """Scatter fixed-size little-endian values (any alignment) at byte offsets of buf."""
    raw = np.ascontiguousarray(values).view(np.uint8).reshape(len(values), -1)
    buf[offsets[:, None] + np.arange(raw.shape[1])] = raw


def _put_strings(buf: np.ndarray, offsets: np.ndarray, chars: np.ndarray, lengths: np.ndarray) -> None:
    """Write length-prefixed strings: uint32 (len+1) at offsets, chars after, NUL already zero."""
    _put(buf, offsets, (lengths + 1).astype("<u4"))
    mask = np.arange(chars.shape[1]) < lengths[:, None]
    dest = (offsets[:, None] + 4 + np.arange(chars.shape[1]))[mask]
    buf[dest] = chars[mask]


def _align(x, n: int):
    return (x + (n - 1)) // n * n


class _Writer:
    """Sequential CDR writer for the small parts (headers, BiasEstimate)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def align(self, n: int) -> None:
        self.buf += b"\x00" * (-len(self.buf) % n)

    def pack(self, fmt: struct.Struct, *values, align: int) -> None:
        self.align(align)
        self.buf += fmt.pack(*values)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8")
        self.pack(_U32, len(raw) + 1, align=4)
        self.buf += raw + b"\x00"

    def header(self, stamp_ns: int, frame_id: str) -> None:
        sec, nsec = _split_ns(int(stamp_ns))  # ValueError outside builtin_interfaces/Time's int32 seconds
        self.pack(_TIME, int(sec), int(nsec), align=4)
        self.string(frame_id)

    def float64_array(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype="<f8").reshape(-1)
        self.pack(_U32, len(values), align=4)
        if len(values):
            self.align(8)
            self.buf += values.tobytes()

    def finish(self) -> bytes:
        self.align(4)
        return ENCAPSULATION_CDR_LE + bytes(self.buf)


# --------------------------------------------------------------------------- RadarPlotArray encode


def _plot_layout(start, flen, rlen, tlen):
    """Field offsets of RadarPlots starting at payload offsets `start` (ints or arrays), from the
    CDR lengths (with NUL) of their frame_id, radar_id and target_id: the one place of the layout
    (a ReferencePlot's too: source_id for radar_id, x, y, sigma from range's offset on).

    Returns the offsets of the frame_id, radar_id and target_id length fields and of range;
    azimuth follows range, and the plot ends 16 bytes after it.
    """
    o_frame = start + 8
    o_radar = _align(o_frame + 4 + flen, 4)
    o_target = _align(o_radar + 4 + rlen, 4)
    o_range = _align(o_target + 4 + tlen, 8)
    return o_frame, o_radar, o_target, o_range


def _walk_lengths(data, start: int, _u32=_U32.unpack_from) -> tuple[int, int, int, int]:
    """CDR lengths (with NUL) of the three strings of the plot at payload offset `start` (4-aligned),
    and the offset where the plot ends; struct.error when a length field lies past the buffer.

    Unrolled: the general decode path calls it once per plot.
    """
    p = start + 8  # frame_id's length field (4-aligned, after the stamp)
    fl = _u32(data, p)[0]
    p += 4 + fl
    p += -p % 4
    rl = _u32(data, p)[0]
    p += 4 + rl
    p += -p % 4
    tl = _u32(data, p)[0]
    p += 4 + tl
    return fl, rl, tl, p + (-p % 8) + 16


def encode_plot_array(stamp_ns, radar_id, target_id, range_m, azimuth, *, frame_id="",
                      header_stamp_ns: int | None = None, header_frame_id: str = "") -> bytes:
    """CDR of a RadarPlotArray from columns, vectorised.

    stamp_ns: (N,) int64 plot stamps [ns]; radar_id, target_id: (N,) str (ASCII);
    range_m [m], azimuth [rad]: (N,) float; frame_id: str or (N,) str for every plot header;
    header_stamp_ns: the array's stamp (default: the newest plot, or 0 when empty).
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
    n = len(stamp_ns)
    range_m = np.asarray(range_m, dtype="<f8").reshape(-1)
    azimuth = np.asarray(azimuth, dtype="<f8").reshape(-1)
    if range_m.shape != (n,) or azimuth.shape != (n,):
        raise ValueError(f"range and azimuth must have {n} values like the stamps")
    return _encode_array(stamp_ns, [(frame_id, "frame_id"), (radar_id, "radar_id"), (target_id, "target_id")],
                         np.column_stack([range_m, azimuth]), header_stamp_ns, header_frame_id)


def _encode_array(stamp_ns: np.ndarray, strings: list, floats: np.ndarray | None, header_stamp_ns: int | None,
                  header_frame_id: str) -> bytes:
    """CDR of an array message (RadarPlotArray, ReferencePlotArray): its header (stamp default:
    the newest element, 0 when empty), then N elements laid out {Header header, string, string,
    float64 × K} (_plot_layout), vectorised.

    stamp_ns: (N,) int64 [ns]; strings: [(values, name)] of frame_id and the two ids (str or
    (N,) str; name for errors); floats: (N, K) the float64 fields (unused when N = 0).
    """
    n = len(stamp_ns)
    if header_stamp_ns is None:
        header_stamp_ns = int(stamp_ns.max()) if n else 0
    head = _Writer()
    head.header(header_stamp_ns, header_frame_id)
    head.pack(_U32, n, align=4)
    if n == 0:
        return head.finish()
    start0 = len(head.buf)
    sec, nsec = _split_ns(stamp_ns)
    (fch, flen), (ach, alen), (bch, blen) = (_encoded_strings(_as_str_array(v, n, what), what)
                                             for v, what in strings)
    tail = 8 * floats.shape[1]
    # Every element after the first starts 8-aligned (it follows a float64), so its size does not
    # depend on where it is; the first one starts where the header left off.
    size = _plot_layout(0, flen + 1, alen + 1, blen + 1)[3] + tail
    size[0] = _plot_layout(start0, flen[0] + 1, alen[0] + 1, blen[0] + 1)[3] + tail - start0
    start = start0 + np.concatenate([[0], np.cumsum(size[:-1])])
    o_frame, o_a, o_b, o_floats = _plot_layout(start, flen + 1, alen + 1, blen + 1)
    total = int(start[-1] + size[-1])
    buf = np.zeros(4 + _align(total, 4), np.uint8)
    buf[:4] = np.frombuffer(ENCAPSULATION_CDR_LE, np.uint8)
    buf[4:4 + start0] = np.frombuffer(bytes(head.buf), np.uint8)
    p = buf[4:]
    _put(p, start, sec)
    _put(p, start + 4, nsec)
    _put_strings(p, o_frame, fch, flen)
    _put_strings(p, o_a, ach, alen)
    _put_strings(p, o_b, bch, blen)
    _put(p, o_floats, floats)
    return buf.tobytes()


def encode_plot_columns(cols: PlotColumns) -> bytes:
    """CDR of a RadarPlotArray from decoded columns (exact inverse of decode_plot_array)."""
    return encode_plot_array(cols.stamp_ns, cols.radar_id, cols.target_id, cols.range, cols.azimuth,
                             frame_id=cols.frame_id, header_stamp_ns=cols.header_stamp_ns,
                             header_frame_id=cols.header_frame_id)


def encode_plot(stamp_ns: int, radar_id: str, target_id: str, range_m: float, azimuth: float,
                frame_id: str = "") -> bytes:
    """CDR of one RadarPlot."""
    return _encode_element(stamp_ns, frame_id, radar_id, target_id, _F64X2, range_m, azimuth)


def _encode_element(stamp_ns: int, frame_id: str, a: str, b: str, floats: struct.Struct, *values) -> bytes:
    """CDR of one {Header header, string a, string b, float64 values…} (RadarPlot, ReferencePlot)."""
    w = _Writer()
    w.header(stamp_ns, frame_id)
    w.string(a)
    w.string(b)
    w.pack(floats, *(float(v) for v in values), align=8)
    return w.finish()


# --------------------------------------------------------------------------- decoding


class _Reader:
    """Sequential CDR reader with bounds checks; offsets count from the end of the header."""

    __slots__ = ("data", "pos", "end", "what")

    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] != 1:
            head = bytes(data[:4]).hex(" ")
            raise CdrError(f"{what}: not little-endian plain CDR (encapsulation header {head!r})")
        self.data = memoryview(data)[4:]
        self.pos = 0
        self.end = len(data) - 4
        self.what = what

    def _need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise CdrError(f"{self.what}: truncated at byte {self.pos + 4} of {self.end + 4}")

    def unpack(self, fmt: struct.Struct, align: int):
        self.pos += -self.pos % align
        self._need(fmt.size)
        values = fmt.unpack_from(self.data, self.pos)
        self.pos += fmt.size
        return values

    def u32(self) -> int:
        return self.unpack(_U32, 4)[0]

    def string(self) -> str:
        n = self.u32()
        self._need(n)
        raw = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        if n and raw[-1] != 0:
            raise CdrError(f"{self.what}: string without NUL terminator at byte {self.pos + 4}")
        try:
            return raw[:-1].decode("utf-8") if n else ""
        except UnicodeDecodeError:
            raise CdrError(f"{self.what}: string is not UTF-8 at byte {self.pos + 4}") from None

    def header(self) -> tuple[int, str]:
        sec, nsec = self.unpack(_TIME, 4)
        return int(_stamp(sec, nsec)), self.string()

    def count(self, item_size: int) -> int:
        n = self.u32()
        if n * item_size > self.end - self.pos:
            raise CdrError(f"{self.what}: sequence of {n} elements runs past the end of the buffer")
        return n

    def float64_array(self) -> np.ndarray:
        n = self.count(8)
        if n == 0:
            return np.empty(0)
        self.pos += -self.pos % 8
        self._need(8 * n)
        out = np.frombuffer(self.data, "<f8", n, self.pos).astype(np.float64)
        self.pos += 8 * n
        return out


def _plot_struct(r: _Reader) -> tuple:
    """One RadarPlot by the sequential reader: (stamp_ns, frame, radar, target, range, azimuth)."""
    stamp, frame = r.header()
    radar = r.string()
    target = r.string()
    rng, az = r.unpack(_F64X2, 8)
    return stamp, frame, radar, target, rng, az


def _strided(data, offset: int, count: int, stride: int, dtype) -> np.ndarray:
    return np.ndarray((count,), dtype=dtype, buffer=data, offset=offset, strides=(stride,))


def _strided_str(data, offset: int, count: int, stride: int, length: int) -> np.ndarray:
    """Strings of `length` bytes (without NUL) at a stride; CdrError unless each is NUL-terminated."""
    if np.any(_strided(data, offset + length, count, stride, "u1") != 0):
        raise CdrError(f"RadarPlotArray: string without NUL terminator near byte {offset + length + 4}")
    if length == 0:
        return np.full(count, "", dtype="<U1")
    return _text(_strided(data, offset, count, stride, f"S{length}"), length)


def _text(raw: np.ndarray, length: int) -> np.ndarray:
    """(N,) S<length> → str: ASCII at numpy speed, else UTF-8 one by one (as the sequential reader)."""
    try:
        return raw.astype(f"<U{length}")
    except UnicodeDecodeError:
        try:
            return np.array([b.decode("utf-8") for b in raw.tolist()], dtype=f"<U{length}")
        except UnicodeDecodeError:
            raise CdrError("RadarPlotArray: string is not UTF-8") from None


def _uniform_tail(r: _Reader, first: int, n: int, stride: int, lens: tuple[int, int, int]):
    """Columns of plots 1..n-1 when they share one layout of `stride` bytes, else None.

    The layout is proved by induction: if every length field sits where the stride predicts
    with the predicted value, a sequential parse would find exactly these offsets.
    """
    m = n - 1
    if first + m * stride > r.end:
        return None
    fl, rl, tl = lens  # CDR lengths including NUL
    o_frame, o_radar, o_target, o_range = _plot_layout(0, fl, rl, tl)
    data = r.data
    for off, expect in ((o_frame, fl), (o_radar, rl), (o_target, tl)):
        if not np.all(_strided(data, first + off, m, stride, "<u4") == expect):
            return None
    if min(lens) < 1:
        return None
    sec = _strided(data, first, m, stride, "<i4").astype(np.int64)
    nsec = _strided(data, first + 4, m, stride, "<u4").astype(np.int64)
    cols = (_stamp(sec, nsec),
            _strided_str(data, first + 12, m, stride, fl - 1),
            _strided_str(data, first + o_radar + 4, m, stride, rl - 1),
            _strided_str(data, first + o_target + 4, m, stride, tl - 1),
            _strided(data, first + o_range, m, stride, "<f8").astype(np.float64),
            _strided(data, first + o_range + 8, m, stride, "<f8").astype(np.float64))
    r.pos = first + m * stride
    return cols


def _general_tail(r: _Reader, m: int):
    """Columns of the next m plots for any mix of string lengths (a loop over offsets only)."""
    walks = []  # (start, three string lengths) per plot, as Python ints: numpy per element is slow
    data = r.data
    pos = r.pos
    try:
        for i in range(m):
            pos += -pos % 4
            fl, rl, tl, end = _walk_lengths(data, pos)
            if not (fl and rl and tl):
                raise CdrError(f"{r.what}: zero-length CDR string in plot {i + 1}")
            walks.append((pos, fl, rl, tl))
            pos = end
    except struct.error:
        raise CdrError(f"{r.what}: truncated inside plot {i}") from None
    if pos > r.end:
        raise CdrError(f"{r.what}: truncated inside plot {m - 1}")
    r.pos = pos
    table = np.array(walks, np.int64).reshape(m, 4)
    starts, lens = table[:, 0], table[:, 1:]
    raw = np.frombuffer(data, np.uint8)
    o_frame, o_radar, o_target, o_range = _plot_layout(starts, lens[:, 0], lens[:, 1], lens[:, 2])

    def gather(offsets, dtype):
        size = np.dtype(dtype).itemsize
        return raw[offsets[:, None] + np.arange(size)].copy().view(dtype).reshape(-1)

    def strings(offsets, lengths):
        out = np.empty(m, dtype=f"<U{max(int(lengths.max()) - 1, 1)}")
        for length in np.unique(lengths):
            sel = lengths == length
            if length == 1:
                out[sel] = ""
                continue
            chars = raw[offsets[sel][:, None] + np.arange(length - 1)]
            out[sel] = _text(chars.copy().view(f"S{length - 1}").reshape(-1), length - 1)
        return out

    for offsets, lengths in ((starts + 12, lens[:, 0]), (o_radar + 4, lens[:, 1]), (o_target + 4, lens[:, 2])):
        if np.any(raw[offsets + lengths - 1] != 0):
            raise CdrError(f"{r.what}: string without NUL terminator")

    stamp = _stamp(gather(starts, "<i4"), gather(starts + 4, "<u4"))
    return (stamp, strings(o_frame + 4, lens[:, 0]), strings(o_radar + 4, lens[:, 1]),
            strings(o_target + 4, lens[:, 2]), gather(o_range, "<f8"), gather(o_range + 8, "<f8"))


def decode_plot_array(data: bytes) -> PlotColumns:
    """RadarPlotArray CDR → PlotColumns (CdrError on malformed or truncated data)."""
    r = _Reader(data, "RadarPlotArray")
    header_stamp, header_frame = r.header()
    n = r.count(24)
    if n == 0:
        out = PlotColumns.empty()
        out.header_stamp_ns, out.header_frame_id = header_stamp, header_frame
        return out
    first = _plot_struct(r)
    tail = None
    if n > 1:
        start = r.pos
        second = _peek_lengths(r, start)
        if second is not None:
            tail = _uniform_tail(r, start, n, _plot_layout(0, *second)[3] + 16, second)
        if tail is None:
            tail = _general_tail(r, n - 1)
    return _assemble(first, tail, header_stamp, header_frame)


def decode_plot_arrays(messages: list[bytes]) -> tuple[PlotColumns, np.ndarray, np.ndarray, list[str]]:
    """Many RadarPlotArray CDR at once (a node's receive queue) → (their plots as one PlotColumns
    in message order, (K,) plots per message with -1 for an undecodable one, (K,) header stamps
    [ns], one error line per undecodable message): io.cdr_batch.decode_plot_arrays, the one bulk
    decoder; values are decode_plot_array's exactly."""
    from .cdr_batch import decode_plot_arrays as bulk  # cdr_batch builds on this module

    batch = bulk(messages)
    return batch.columns, batch.counts, batch.header_stamp_ns, [text for _, text in batch.errors]


def _small_plots(r: _Reader, n: int) -> list[tuple]:
    """n plots read in one tight loop, with decode_plot_array's checks (bounds, NUL, UTF-8; after
    the first plot a zero-length CDR string is an error there too)."""
    data, pos, end, what = r.data, r.pos, r.end, r.what
    u32, time_, f64x2 = _U32.unpack_from, _TIME.unpack_from, _F64X2.unpack_from
    out = []
    for i in range(n):
        pos += -pos % 4
        if pos + 8 > end:
            raise CdrError(f"{what}: truncated at byte {pos + 4} of {end + 4}")
        sec, nsec = time_(data, pos)
        pos += 8
        strings = []
        for _ in range(3):
            pos += -pos % 4
            if pos + 4 > end:
                raise CdrError(f"{what}: truncated at byte {pos + 4} of {end + 4}")
            k = u32(data, pos)[0]
            pos += 4
            if pos + k > end:
                raise CdrError(f"{what}: truncated at byte {pos + 4} of {end + 4}")
            if k == 0:
                if i:
                    raise CdrError(f"{what}: zero-length CDR string at byte {pos}")
                strings.append("")
                continue
            if data[pos + k - 1] != 0:
                raise CdrError(f"{what}: string without NUL terminator at byte {pos + k + 4}")
            try:
                strings.append(str(data[pos:pos + k - 1], "utf-8"))
            except UnicodeDecodeError:
                raise CdrError(f"{what}: string is not UTF-8 at byte {pos + k + 4}") from None
            pos += k
        pos += -pos % 8
        if pos + 16 > end:
            raise CdrError(f"{what}: truncated at byte {pos + 4} of {end + 4}")
        rng, az = f64x2(data, pos)
        pos += 16
        out.append((sec, nsec, *strings, rng, az))
    r.pos = pos
    return out


def _rows_to_columns(rows: list[tuple]) -> PlotColumns:
    if not rows:
        return PlotColumns.empty()
    sec, nsec, frame, radar, target, rng, az = zip(*rows)
    text = lambda v: np.array(v) if any(v) else np.full(len(v), "", dtype="<U1")  # noqa: E731
    return PlotColumns(_stamp(np.array(sec), np.array(nsec)), text(radar), text(target),
                       np.array(rng, np.float64), np.array(az, np.float64), text(frame))


def _peek_lengths(r: _Reader, start: int) -> tuple[int, int, int] | None:
    """The three CDR string lengths of the plot at `start` (8-aligned), or None when out of bounds."""
    try:
        *lens, end = _walk_lengths(r.data, start)
    except struct.error:
        return None
    return tuple(lens) if end - 16 <= r.end else None


def _assemble(first: tuple, tail, header_stamp: int, header_frame: str) -> PlotColumns:
    stamp, frame, radar, target, rng, az = first
    head = (np.array([stamp], np.int64), np.array([frame]), np.array([radar]), np.array([target]),
            np.array([rng]), np.array([az]))
    cols = head if tail is None else [np.concatenate([a, b]) for a, b in zip(head, tail)]
    return PlotColumns(cols[0], cols[2], cols[3], cols[4], cols[5], cols[1],
                       header_stamp_ns=header_stamp, header_frame_id=header_frame)


def decode_plot(data: bytes) -> PlotColumns:
    """RadarPlot CDR → PlotColumns of one plot (header fields = the plot's header)."""
    r = _Reader(data, "RadarPlot")
    first = _plot_struct(r)
    return _assemble(first, None, first[0], first[1])


def encode_bias_estimate(msg: BiasEstimateMsg) -> bytes:
    """CDR of a BiasEstimate (covariance flattened row-major)."""
    w = _Writer()
    w.header(msg.stamp_ns, msg.frame_id)
    w.pack(_U32, len(msg.radar_ids), align=4)
    for rid in msg.radar_ids:
        w.string(str(rid))
    w.float64_array(msg.azimuth_bias)
    w.float64_array(msg.covariance)
    observable = np.asarray(msg.observable, dtype=bool).reshape(-1)
    w.pack(_U32, len(observable), align=4)
    w.buf += observable.astype(np.uint8).tobytes()
    w.pack(struct.Struct("<II"), int(msg.segment_count), int(msg.plot_count), align=4)
    w.pack(struct.Struct("<d"), float(msg.accuracy), align=8)
    w.pack(_U32, len(msg.parameters), align=4)
    for name in msg.parameters:
        w.string(str(name))
    for values in (msg.range_bias, msg.range_gain, msg.time_bias, msg.full_covariance):
        w.float64_array(values)
    return w.finish()


def decode_bias_estimate(data: bytes) -> BiasEstimateMsg:
    """BiasEstimate CDR → BiasEstimateMsg (covariance reshaped to (M, M) when it has M² values)."""
    r = _Reader(data, "BiasEstimate")
    stamp, frame = r.header()
    ids = [r.string() for _ in range(r.count(5))]
    bias = r.float64_array()
    cov = r.float64_array()
    m = len(ids)
    if cov.size == m * m:
        cov = cov.reshape(m, m)
    n_obs = r.count(1)
    observable = np.frombuffer(r.data, np.uint8, n_obs, r.pos) != 0
    r.pos += n_obs
    segments, plots = r.unpack(struct.Struct("<II"), 4)
    (accuracy,) = r.unpack(struct.Struct("<d"), 8)
    msg = BiasEstimateMsg(stamp, frame, ids, bias, cov, observable, segments, plots, accuracy)
    if r.pos >= r.end:  # a log written before the fields were appended
        return msg
    msg.parameters = [r.string() for _ in range(r.count(5))]
    msg.range_bias, msg.range_gain, msg.time_bias = (r.float64_array() for _ in range(3))
    full = r.float64_array()
    n = len(msg.parameters)
    msg.full_covariance = full.reshape(n, n) if full.size == n * n else full
    return msg


# --------------------------------------------------------------------------- ReferencePlotArray
# A ReferencePlot is laid out like a RadarPlot with three float64 (x, y, sigma) instead of two:
# header, two strings, then 24 bytes 8-aligned. Every element after the first starts 8-aligned,
# so with equal string lengths the elements form a constant stride (decoded as strided views).


def encode_reference_array(stamp_ns, source_id, target_id, x, y, sigma, *, frame_id="",
                           header_stamp_ns: int | None = None, header_frame_id: str = "") -> bytes:
    """CDR of a ReferencePlotArray from columns, vectorised.

    stamp_ns: (N,) int64 [ns]; source_id, target_id: (N,) str (ASCII); x, y [m], sigma [m]:
    (N,) float; frame_id: str or (N,) str; header_stamp_ns: default the newest report (0 if none).
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64).reshape(-1)
    n = len(stamp_ns)
    floats = np.column_stack([np.asarray(v, dtype="<f8").reshape(-1) for v in (x, y, sigma)]) if n else None
    if n and floats.shape != (n, 3):
        raise ValueError(f"x, y and sigma must have {n} values like the stamps")
    return _encode_array(stamp_ns, [(frame_id, "frame_id"), (source_id, "source_id"), (target_id, "target_id")],
                         floats, header_stamp_ns, header_frame_id)


def encode_reference_columns(cols: ReferenceColumns) -> bytes:
    """CDR of a ReferencePlotArray from decoded columns (exact inverse of decode_reference_array)."""
    return encode_reference_array(cols.stamp_ns, cols.source_id, cols.target_id, cols.x, cols.y, cols.sigma,
                                  frame_id=cols.frame_id, header_stamp_ns=cols.header_stamp_ns,
                                  header_frame_id=cols.header_frame_id)


_F64X3 = struct.Struct("<ddd")


def _reference_struct(r: _Reader) -> tuple:
    """One ReferencePlot by the sequential reader: (stamp, frame, source, target, x, y, sigma)."""
    stamp, frame = r.header()
    source = r.string()
    target = r.string()
    return (stamp, frame, source, target, *r.unpack(_F64X3, 8))


def _uniform_references(r: _Reader, first: int, m: int) -> list[np.ndarray] | None:
    """Columns of the next m elements when they all have the string lengths of the one at
    `first` (proved by checking every length field at the strided offsets), else None."""
    lens = _peek_lengths(r, first)
    if lens is None or min(lens) < 1:
        return None
    fl, sl, tl = lens  # CDR lengths including NUL
    o_frame, o_source, o_target, o_x = (int(v) for v in _plot_layout(0, fl, sl, tl))
    stride = o_x + 24
    if first + m * stride > r.end:
        return None
    data = r.data
    for off, expect in ((o_frame, fl), (o_source, sl), (o_target, tl)):
        if not np.all(_strided(data, first + off, m, stride, "<u4") == expect):
            return None
    sec = _strided(data, first, m, stride, "<i4").astype(np.int64)
    nsec = _strided(data, first + 4, m, stride, "<u4").astype(np.int64)
    cols = [_stamp(sec, nsec), _strided_str(data, first + o_frame + 4, m, stride, fl - 1),
            _strided_str(data, first + o_source + 4, m, stride, sl - 1),
            _strided_str(data, first + o_target + 4, m, stride, tl - 1),
            *(_strided(data, first + o_x + 8 * j, m, stride, "<f8").astype(np.float64) for j in range(3))]
    r.pos = first + m * stride
    return cols


def _reference_columns(rows: list[np.ndarray], header_stamp: int, header_frame: str) -> ReferenceColumns:
    stamp, frame, source, target, x, y, sigma = rows
    return ReferenceColumns(np.asarray(stamp, np.int64), np.asarray(source, str), np.asarray(target, str),
                            np.asarray(x, float), np.asarray(y, float), np.asarray(sigma, float),
                            np.asarray(frame, str), header_stamp_ns=header_stamp, header_frame_id=header_frame)


def decode_reference_array(data: bytes) -> ReferenceColumns:
    """ReferencePlotArray CDR → ReferenceColumns (CdrError on malformed or truncated data).

    The first element is read sequentially (its alignment depends on the header); the rest as
    strided columns when their string lengths agree, else one by one.
    """
    r = _Reader(data, "ReferencePlotArray")
    header_stamp, header_frame = r.header()
    n = r.count(24)
    if n == 0:
        return _reference_columns([[]] * 7, header_stamp, header_frame)
    first = _reference_struct(r)
    tail = _uniform_references(r, r.pos, n - 1) if n > 1 else None
    if tail is None:
        rows = [first] + [_reference_struct(r) for _ in range(n - 1)]
        return _reference_columns([list(c) for c in zip(*rows)], header_stamp, header_frame)
    cols = [np.concatenate([np.array([v]), t]) for v, t in zip(first, tail)]
    return _reference_columns(cols, header_stamp, header_frame)


def decode_reference(data: bytes) -> ReferenceColumns:
    """ReferencePlot CDR → ReferenceColumns of one report (header fields = the report's header)."""
    r = _Reader(data, "ReferencePlot")
    first = _reference_struct(r)
    return _reference_columns([[v] for v in first], first[0], first[1])


def encode_reference(stamp_ns: int, source_id: str, target_id: str, x: float, y: float, sigma: float,
                     frame_id: str = "") -> bytes:
    """CDR of one ReferencePlot."""
    return _encode_element(stamp_ns, frame_id, source_id, target_id, _F64X3, x, y, sigma)
