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

Definitions (interfaces.md): RadarPlot = {Header header, string radar_id, string target_id,
float64 range [m], float64 azimuth [rad]}; RadarPlotArray = {Header header, RadarPlot[] plots};
BiasEstimate = {Header header, string[] radar_ids, float64[] azimuth_bias [rad],
float64[] covariance (row-major M×M) [rad²], bool[] observable, uint32 segment_count,
uint32 plot_count, float64 accuracy [rad²], string[] parameters, float64[] range_bias [m],
float64[] range_gain [1], float64[] time_bias [s], float64[] full_covariance (row-major)}; the
appended fields may be absent (logs written before 2026-12-15): they then decode as the paper's
model. ReferencePlot = {Header header, string source_id, string target_id, float64 x [m],
float64 y [m], float64 sigma [m]}; ReferencePlotArray = {Header header, ReferencePlot[] plots}.
"""

from __future__ import annotations

import json
import os
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PLOT = "radar_bias_msgs/msg/RadarPlot"
PLOT_ARRAY = "radar_bias_msgs/msg/RadarPlotArray"
BIAS_ESTIMATE = "radar_bias_msgs/msg/BiasEstimate"
REFERENCE = "radar_bias_msgs/msg/ReferencePlot"
REFERENCE_ARRAY = "radar_bias_msgs/msg/ReferencePlotArray"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F64X2 = struct.Struct("<dd")


class CdrError(ValueError):
    """A buffer that is not a valid CDR encoding of the expected message."""


# --------------------------------------------------------------------------- definitions

# .msg texts exactly as installed by the packages (radar_bias_msgs: msg_defs/msg/*.msg;
# std_msgs, builtin_interfaces: ROS 2 Jazzy). Used when no ament prefix holds the files.
_MSG_TEXT = {
    HEADER: (
        "# Standard metadata for higher-level stamped data types.\n"
        "# This is generally used to communicate timestamped data\n"
        "# in a particular coordinate frame.\n"
        "\n"
        "# Two-integer timestamp that is expressed as seconds and nanoseconds.\n"
        "builtin_interfaces/Time stamp\n"
        "\n"
        "# Transform frame with which this data is associated.\n"
        "string frame_id\n"
    ),
    TIME: (
        "# This message communicates ROS Time defined here:\n"
        "# https://design.ros2.org/articles/clock_and_time.html\n"
        "\n"
        "# The seconds component, valid over all int32 values.\n"
        "int32 sec\n"
        "\n"
        "# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component. \n"
        "# e.g.\n"
        "# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n"
        "# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n"
        "uint32 nanosec\n"
    ),
    PLOT: (
        "# One radar plot: a single range/azimuth measurement of one aircraft.\n"
        "std_msgs/Header header    # header.stamp: time of the measurement\n"
        "string radar_id           # one of the configured radar_ids\n"
        "string target_id          # aircraft identity shared by all radars (e.g. Mode S address \"3C660C\")\n"
        "float64 range             # measured range in plane \u03a0 [m]\n"
        "float64 azimuth           # measured azimuth [rad], clockwise from north, in [0, 2\u03c0)\n"
    ),
    PLOT_ARRAY: (
        "std_msgs/Header header\n"
        "RadarPlot[] plots\n"
    ),
    BIAS_ESTIMATE: (
        "std_msgs/Header header    # header.stamp: time of the newest plot used\n"
        "string[] radar_ids        # order of every per-radar array and of the matrix below\n"
        "float64[] azimuth_bias    # estimated λ_k [rad]; NaN where not observable\n"
        "float64[] covariance      # P_λλ, row-major M×M [rad²]; NaN rows/columns where not observable\n"
        "bool[] observable         # λ_k can be estimated from the current window\n"
        "uint32 segment_count      # straight-line segments used\n"
        "uint32 plot_count         # plots in those segments\n"
        "float64 accuracy          # J = trace of P_λλ over the observable radars [rad²]\n"
        "string[] parameters       # every estimated quantity, `<radar_id>/<kind>`: the order of full_covariance\n"
        "float64[] range_bias      # b_k [m] per radar_ids; NaN where not estimated or not observable\n"
        "float64[] range_gain      # g_k [1] per radar_ids; NaN likewise\n"
        "float64[] time_bias       # τ_k [s] per radar_ids; NaN likewise\n"
        "float64[] full_covariance # covariance of all `parameters`, row-major; `covariance` above is its λ block\n"
    ),
    REFERENCE: (
        "# One position report of an aircraft by a reference source without bias (ADS-B, multilateration).\n"
        "std_msgs/Header header    # header.stamp: time of applicability of the position (GNSS time)\n"
        "string source_id          # one of the configured reference_ids\n"
        "string target_id          # same identity as RadarPlot.target_id (Mode S address)\n"
        "float64 x                 # position in plane Π [m]\n"
        "float64 y\n"
        "float64 sigma             # 1-σ error of each horizontal coordinate [m]\n"
    ),
    REFERENCE_ARRAY: (
        "std_msgs/Header header\n"
        "ReferencePlot[] plots\n"
    ),
}

# Direct dependencies as rosbag2's LocalMessageDefinitionSource finds them (sorted set of the
# field types as written in the .msg, a bare name prefixed with the message's own package).
_DEPENDENCIES = {
    HEADER: ["builtin_interfaces/Time"],
    TIME: [],
    PLOT: ["std_msgs/Header"],
    PLOT_ARRAY: ["radar_bias_msgs/RadarPlot", "std_msgs/Header"],
    BIAS_ESTIMATE: ["std_msgs/Header"],
    REFERENCE: ["std_msgs/Header"],
    REFERENCE_ARRAY: ["radar_bias_msgs/ReferencePlot", "std_msgs/Header"],
}

# RIHS01 type hashes, read from the built package's rosidl JSON (share/<pkg>/msg/<Name>.json,
# "type_hashes") on 2026-12-15 from the built package; used only when no ament prefix is found.
TYPE_HASHES = {
    PLOT: "RIHS01_36b388b4c8f30eaf9e6a70619fbf79b3004d6d87f63fd672fe995a5b9d4e03c9",
    PLOT_ARRAY: "RIHS01_90a2f4a854bdfda3d3c46bea1b22caf18afbbb2812ede6ed4bf2eeb39d0dc903",
    BIAS_ESTIMATE: "RIHS01_d0dd43b428a8bf57691c5437430613b162d266c8ddc271c850333af37198892b",
    REFERENCE: "RIHS01_c97bd74193b49b68ffe1b8a8d45512868de94ee4c9850c904f06bd331133e1d7",
    REFERENCE_ARRAY: "RIHS01_31194dea02951491cbe2834ce16f1a232513bfd734fdcfc03eec2312bc4b5bc4",
    HEADER: "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    TIME: "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
}

_SEPARATOR = "=" * 80 + "\n"


def _full_name(name: str) -> str:
    """'std_msgs/Header' → 'std_msgs/msg/Header'."""
    parts = name.split("/")
    return name if len(parts) == 3 else f"{parts[0]}/msg/{parts[1]}"


def ament_prefixes() -> list[Path]:
    """Install prefixes to search: AMENT_PREFIX_PATH entries, then sys.prefix."""
    paths = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) for p in [*paths, sys.prefix]]


def _share_file(type_name: str, suffix: str) -> Path | None:
    pkg, ns, name = _full_name(type_name).split("/")
    for prefix in ament_prefixes():
        candidate = prefix / "share" / pkg / ns / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def msg_text(type_name: str) -> str:
    """The .msg file of a type: from an ament prefix when installed there, else the copy above."""
    found = _share_file(type_name, ".msg")
    return found.read_text(encoding="utf-8") if found else _MSG_TEXT[_full_name(type_name)]


def schema_text(type_name: str) -> str:
    """ros2msg schema as rosbag2 writes it: the .msg, then every dependency once (depth first)
    after a line of 80 '=' and 'MSG: pkg/Name'."""
    seen: set[str] = set()

    def append(name: str) -> str:
        out = msg_text(name)
        for dep in _DEPENDENCIES[_full_name(name)]:
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _SEPARATOR + f"MSG: {dep}\n" + append(dep)
        return out

    return append(type_name)


def type_hash(type_name: str) -> str:
    """RIHS01 hash of a type from rosidl's share/<pkg>/msg/<Name>.json, else TYPE_HASHES."""
    full = _full_name(type_name)
    found = _share_file(full, ".json")
    if found:
        try:
            for entry in json.loads(found.read_text(encoding="utf-8")).get("type_hashes", []):
                if entry.get("type_name") == full:
                    return str(entry["hash_string"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return TYPE_HASHES[full]


def parse_fields(text: str) -> dict[str, list[tuple[str, str]]]:
    """(type, name) field list of every message in a ros2msg schema (constants and comments
    dropped), keyed by full type name; the first block is keyed ''."""
    blocks: dict[str, list[tuple[str, str]]] = {}
    current = ""
    blocks[current] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if raw.startswith("MSG:"):
            current = _full_name(raw[4:].strip())
            blocks[current] = []
        elif line and not line.startswith("="):
            words = line.split()
            if len(words) >= 2 and "=" not in line:
                blocks[current].append((words[0], words[1]))
    return blocks


# --------------------------------------------------------------------------- columns


@dataclass
class PlotColumns:
    """The plots of one RadarPlotArray (or one RadarPlot, N = 1) as arrays.

    stamp_ns: (N,) int64 plot header.stamp [ns since the epoch];
    radar_id, target_id, frame_id: (N,) numpy unicode arrays;
    range: (N,) float64 [m]; azimuth: (N,) float64 [rad], clockwise from north;
    header_stamp_ns, header_frame_id: the array's own header.
    """

    stamp_ns: np.ndarray
    radar_id: np.ndarray
    target_id: np.ndarray
    range: np.ndarray
    azimuth: np.ndarray
    frame_id: np.ndarray
    header_stamp_ns: int = 0
    header_frame_id: str = ""

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @property
    def time(self) -> np.ndarray:
        """(N,) plot times [s] as float (the PlotBatch convention)."""
        return ns_to_seconds(self.stamp_ns)

    @staticmethod
    def empty() -> "PlotColumns":
        s = np.empty(0, dtype="<U1")
        return PlotColumns(np.empty(0, np.int64), s, s.copy(), np.empty(0), np.empty(0), s.copy())

    @staticmethod
    def concatenate(parts: "list[PlotColumns]") -> "PlotColumns":
        if not parts:
            return PlotColumns.empty()
        cols = [np.concatenate([getattr(p, f) for p in parts])
                for f in ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id")]
        return PlotColumns(*cols, header_stamp_ns=parts[-1].header_stamp_ns,
                           header_frame_id=parts[-1].header_frame_id)


@dataclass
class BiasEstimateMsg:
    """radar_bias_msgs/msg/BiasEstimate as Python values (covariance (M, M) when M² long)."""

    stamp_ns: int = 0
    frame_id: str = ""
    radar_ids: list[str] = field(default_factory=list)
    azimuth_bias: np.ndarray = field(default_factory=lambda: np.empty(0))
    covariance: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    observable: np.ndarray = field(default_factory=lambda: np.empty(0, bool))
    segment_count: int = 0
    plot_count: int = 0
    accuracy: float = float("nan")
    parameters: list[str] | None = None
    range_bias: np.ndarray | None = None
    range_gain: np.ndarray | None = None
    time_bias: np.ndarray | None = None
    full_covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        # A message of the paper's model (or of a log written before the fields were appended):
        # λ only, the new arrays NaN and full_covariance = covariance, as interfaces.md says.
        m = len(self.radar_ids)
        if self.parameters is None:
            self.parameters = [f"{rid}/azimuth_bias" for rid in self.radar_ids]
            if self.full_covariance is None:
                self.full_covariance = np.asarray(self.covariance, float)
        for name in ("range_bias", "range_gain", "time_bias"):
            if getattr(self, name) is None:
                setattr(self, name, np.full(m, np.nan))
        if self.full_covariance is None:
            self.full_covariance = np.full((len(self.parameters),) * 2, np.nan)


def solution_message(solution, newest_time: float | None) -> BiasEstimateMsg:
    """BiasEstimate (interfaces.md) of a core BiasSolution, stamped at the newest plot used (0 when none).

    The one translation of an estimate into a message: the live node publishes its CDR, the
    offline tools write it into bags.
    """
    stamp = int(seconds_to_ns(np.array([newest_time]))[0]) if newest_time is not None else 0
    return BiasEstimateMsg(stamp_ns=stamp, radar_ids=list(solution.radar_ids),
                           azimuth_bias=np.asarray(solution.azimuth_bias, float),
                           covariance=np.asarray(solution.covariance, float),
                           observable=np.asarray(solution.observable, bool),
                           segment_count=int(solution.segment_count), plot_count=int(solution.plot_count),
                           accuracy=float(solution.accuracy), parameters=list(solution.parameters),
                           range_bias=np.asarray(solution.range_bias, float),
                           range_gain=np.asarray(solution.range_gain, float),
                           time_bias=np.asarray(solution.time_bias, float),
                           full_covariance=np.asarray(solution.full_covariance, float))


INVALID_STAMP = np.iinfo(np.int64).min  # a decoded stamp whose nanosec is not in [0, 1e9)


def _stamp(sec, nsec):
    """sec, nanosec of builtin_interfaces/Time → int64 ns; INVALID_STAMP when nanosec ≥ 1e9."""
    sec, nsec = np.asarray(sec, np.int64), np.asarray(nsec, np.int64)
    return np.where(nsec < 1_000_000_000, sec * 1_000_000_000 + nsec, INVALID_STAMP)


def ns_to_seconds(stamp_ns: np.ndarray) -> np.ndarray:
    """int64 ns → float64 s, splitting whole seconds first to keep sub-µs precision.

    INVALID_STAMP becomes NaN, so plot validation rejects it (counted as non_finite).
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    sec = np.floor_divide(stamp_ns, 1_000_000_000)
    t = sec.astype(np.float64) + (stamp_ns - sec * 1_000_000_000).astype(np.float64) * 1e-9
    return np.where(stamp_ns == INVALID_STAMP, np.nan, t)


def seconds_to_ns(t: np.ndarray) -> np.ndarray:
    """float64 s → int64 ns (nearest), splitting whole seconds first."""
    t = np.asarray(t, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError("plot times must be finite")
    sec = np.floor(t)
    return sec.astype(np.int64) * 1_000_000_000 + np.rint((t - sec) * 1e9).astype(np.int64)


def _split_ns(stamp_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int64 ns → (int32 sec, uint32 nanosec) as builtin_interfaces/Time."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    sec, nsec = np.divmod(stamp_ns, 1_000_000_000)
    if np.any(sec > np.iinfo(np.int32).max) or np.any(sec < np.iinfo(np.int32).min):
        raise ValueError("stamp outside the int32 seconds range of builtin_interfaces/Time")
    return sec.astype("<i4"), nsec.astype("<u4")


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
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        if not -2**31 <= sec < 2**31:
            raise ValueError(f"stamp {stamp_ns} ns outside the int32 seconds of builtin_interfaces/Time")
        self.pack(_TIME, sec, nsec, align=4)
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


def _plot_layout(start: np.ndarray, flen: np.ndarray, rlen: np.ndarray, tlen: np.ndarray):
    """Field offsets of plots starting at payload offsets `start` (string lengths without NUL)."""
    o_frame = start + 8
    o_radar = _align(o_frame + 4 + flen + 1, 4)
    o_target = _align(o_radar + 4 + rlen + 1, 4)
    o_range = _align(o_target + 4 + tlen + 1, 8)
    return o_frame, o_radar, o_target, o_range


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
    if header_stamp_ns is None:
        header_stamp_ns = int(stamp_ns.max()) if n else 0
    head = _Writer()
    head.header(header_stamp_ns, header_frame_id)
    head.pack(_U32, n, align=4)
    start0 = len(head.buf)
    if n == 0:
        return head.finish()
    sec, nsec = _split_ns(stamp_ns)
    fch, flen = _encoded_strings(_as_str_array(frame_id, n, "frame_id"), "frame_id")
    rch, rlen = _encoded_strings(_as_str_array(radar_id, n, "radar_id"), "radar_id")
    tch, tlen = _encoded_strings(_as_str_array(target_id, n, "target_id"), "target_id")
    # Every plot after the first starts 8-aligned (it follows a float64), so its size does not
    # depend on where it is; the first one starts where the header left off.
    size = _align(_plot_layout(np.zeros(n, np.int64), flen, rlen, tlen)[3], 8) + 16
    size[0] = _plot_layout(np.array([start0]), flen[:1], rlen[:1], tlen[:1])[3][0] + 16 - start0
    start = start0 + np.concatenate([[0], np.cumsum(size[:-1])])
    o_frame, o_radar, o_target, o_range = _plot_layout(start, flen, rlen, tlen)
    total = int(start[-1] + size[-1])
    buf = np.zeros(4 + _align(total, 4), np.uint8)
    buf[:4] = np.frombuffer(ENCAPSULATION_CDR_LE, np.uint8)
    buf[4:4 + start0] = np.frombuffer(bytes(head.buf), np.uint8)
    p = buf[4:]
    _put(p, start, sec)
    _put(p, start + 4, nsec)
    _put_strings(p, o_frame, fch, flen)
    _put_strings(p, o_radar, rch, rlen)
    _put_strings(p, o_target, tch, tlen)
    _put(p, o_range, np.column_stack([range_m, azimuth]))
    return buf.tobytes()


def encode_plot_columns(cols: PlotColumns) -> bytes:
    """CDR of a RadarPlotArray from decoded columns (exact inverse of decode_plot_array)."""
    return encode_plot_array(cols.stamp_ns, cols.radar_id, cols.target_id, cols.range, cols.azimuth,
                             frame_id=cols.frame_id, header_stamp_ns=cols.header_stamp_ns,
                             header_frame_id=cols.header_frame_id)


def encode_plot(stamp_ns: int, radar_id: str, target_id: str, range_m: float, azimuth: float,
                frame_id: str = "") -> bytes:
    """CDR of one RadarPlot."""
    w = _Writer()
    w.header(stamp_ns, frame_id)
    w.string(radar_id)
    w.string(target_id)
    w.pack(_F64X2, float(range_m), float(azimuth), align=8)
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
    if length == 0:
        return np.full(count, "", dtype="<U1")
    return _strided(data, offset, count, stride, f"S{length}").astype(f"<U{length}")


def _uniform_tail(r: _Reader, first: int, n: int, stride: int, lens: tuple[int, int, int]):
    """Columns of plots 1..n-1 when they share one layout of `stride` bytes, else None.

    The layout is proved by induction: if every length field sits where the stride predicts
    with the predicted value, a sequential parse would find exactly these offsets.
    """
    m = n - 1
    if first + m * stride > r.end:
        return None
    fl, rl, tl = lens  # CDR lengths including NUL
    o_radar = _align(8 + 4 + fl, 4)
    o_target = _align(o_radar + 4 + rl, 4)
    o_range = _align(o_target + 4 + tl, 8)
    data = r.data
    for off, expect in ((8, fl), (o_radar, rl), (o_target, tl)):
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
    starts = np.empty(m, np.int64)
    lens = np.empty((m, 3), np.int64)
    data, unpack = r.data, _U32.unpack_from
    pos = r.pos
    try:
        for i in range(m):
            pos += -pos % 4
            starts[i] = pos
            p = pos + 8
            for j in range(3):
                p += -p % 4
                n = unpack(data, p)[0]
                if n < 1:
                    raise CdrError(f"{r.what}: zero-length CDR string at byte {p + 4}")
                lens[i, j] = n
                p += 4 + n
            pos = p + (-p % 8) + 16
    except struct.error:
        raise CdrError(f"{r.what}: truncated inside plot {i}") from None
    if pos > r.end:
        raise CdrError(f"{r.what}: truncated inside plot {m - 1}")
    r.pos = pos
    raw = np.frombuffer(data, np.uint8)
    o_radar = _align(starts + 12 + lens[:, 0], 4)
    o_target = _align(o_radar + 4 + lens[:, 1], 4)
    o_range = _align(o_target + 4 + lens[:, 2], 8)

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
            out[sel] = chars.copy().view(f"S{length - 1}").reshape(-1).astype(f"<U{length - 1}")
        return out

    stamp = _stamp(gather(starts, "<i4"), gather(starts + 4, "<u4"))
    return (stamp, strings(starts + 12, lens[:, 0]), strings(o_radar + 4, lens[:, 1]),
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
        second_lens = _peek_lengths(r, start)
        if second_lens is not None:
            stride = _align(_align(_align(12 + second_lens[0], 4) + 4 + second_lens[1], 4)
                            + 4 + second_lens[2], 8) + 16
            tail = _uniform_tail(r, start, n, stride, second_lens)
        if tail is None:
            tail = _general_tail(r, n - 1)
    return _assemble(first, tail, header_stamp, header_frame)


def decode_plot_arrays(messages: list[bytes], small: int = 16
                       ) -> tuple[PlotColumns, np.ndarray, np.ndarray, list[str]]:
    """Many RadarPlotArray CDR at once (a node's receive queue) → (their plots as one PlotColumns
    in message order, (K,) plots per message with -1 for an undecodable one, (K,) header stamps
    [ns], one error line per undecodable message). Values are decode_plot_array's exactly. Messages of up to `small` plots are read plot by plot into lists and turned into
    arrays once for all (a 4-plot message costs a few µs instead of decode_plot_array's ~0.1 ms
    of numpy calls); larger ones go through decode_plot_array."""
    counts = np.empty(len(messages), np.int64)
    heads = np.empty(len(messages), np.int64)
    errors: list[str] = []
    parts: list[PlotColumns] = []
    rows: list[tuple] = []
    for i, data in enumerate(messages):
        try:
            r = _Reader(data, "RadarPlotArray")
            heads[i] = r.header()[0]
            n = r.count(24)
            if n > small:
                cols = decode_plot_array(data)
                if rows:
                    parts.append(_rows_to_columns(rows))
                    rows = []
                parts.append(cols)
            else:
                rows.extend(_small_plots(r, n))
            counts[i] = n
        except CdrError as exc:
            counts[i] = -1
            errors.append(str(exc))
    if rows or not parts:
        parts.append(_rows_to_columns(rows))
    out = PlotColumns.concatenate(parts) if len(parts) > 1 else parts[0]
    return out, counts, heads, errors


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
    """The three CDR string lengths of the plot at `start`, or None when out of bounds."""
    try:
        p = start + 8
        lens = []
        for _ in range(3):
            p += -p % 4
            n = _U32.unpack_from(r.data, p)[0]
            lens.append(n)
            p += 4 + n
        return tuple(lens) if p <= r.end else None
    except struct.error:
        return None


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
