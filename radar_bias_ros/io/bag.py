"""rosbag2 logs in MCAP: write a bag directory as ROS 2 Jazzy does, read plots back fast.

Writing (BagWriter): `<dir>/metadata.yaml` (rosbag2_bagfile_information version 9) and
`<dir>/<dir name>_0.mcap` in the ros2 profile: schema encoding ros2msg (the .msg text with its
dependencies, as rosbag2 concatenates them), message encoding cdr, channel metadata
offered_qos_profiles (YAML string) and topic_type_hash (RIHS01), chunked and compressed
(zstd by default), with the summary, indexes and Statistics record of the mcap Writer.

Reading (open_bag → BagReader): a bag directory (metadata.yaml or not; a split bag
x_0.mcap, x_1.mcap, … read in order as one stream) or a bare .mcap file. Plots come from every
channel whose schema is radar_bias_msgs/msg/RadarPlotArray or RadarPlot, in log-time order,
decoded by io.cdr into columns. MCAP records are read by the mcap library's StreamReader (one
streaming pass) over a stream that never reads past the end of the file, so a truncated or
damaged file, even one claiming a record of 2^64 bytes, still yields every message before the
damage, followed by a BagWarning saying how many messages were read and where it broke. A
chunk unpacks to at most MAX_CHUNK_BYTES and to no more than it declares (decompression bombs).
Reference reports (ReferencePlotArray / ReferencePlot channels: ADS-B) are read with the mcap
library's reader too (BagReader.reference_messages): they are few beside the plots.
"""

from __future__ import annotations

import heapq
import io
import re
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np
import yaml

from radar_bias_ros.core.network import Network
from radar_bias_ros.core.plots import PlotBatch
from radar_bias_ros.io import cdr
from radar_bias_ros.io.progress import Progress

MCAP_MAGIC = b"\x89MCAP0\r\n"
PLOT_TYPES = (cdr.PLOT_ARRAY, cdr.PLOT)
REFERENCE_TYPES = (cdr.REFERENCE_ARRAY, cdr.REFERENCE)
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 stores it


class BagError(ValueError):
    """A log that cannot be used, reported as one line."""


class BagWarning(UserWarning):
    """A log that was read only in part (truncated or damaged)."""


# --------------------------------------------------------------------------- QoS


@dataclass(frozen=True)
class Qos:
    """An offered QoS profile as rosbag2 records it (rmw reports history/depth as unknown/0)."""

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "unknown"
    depth: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The profile as rosbag2 (metadata version 9) serialises it, keys in its order."""
        return {"history": self.history, "depth": self.depth, "reliability": self.reliability,
                "durability": self.durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
                "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
                "avoid_ros_namespace_conventions": False}

    def as_yaml(self) -> str:
        """The channel-metadata string (yaml-cpp's block style, no trailing newline)."""
        d = self.as_dict()
        lines = []
        for key, value in d.items():
            if isinstance(value, dict):
                lines.append(f"{key}:")
                lines += [f"  {k}: {v}" for k, v in value.items()]
            else:
                lines.append(f"{key}: {str(value).lower() if isinstance(value, bool) else value}")
        return "- " + "\n  ".join(lines)


PLOT_QOS = Qos("reliable", "volatile")
ESTIMATE_QOS = Qos("reliable", "transient_local")


# --------------------------------------------------------------------------- writing


class _IndentedDumper(yaml.SafeDumper):
    """Indents block sequences under their key, as yaml-cpp does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _):
    return dumper.represent_scalar("tag:yaml.org,2002:null", "~")


_IndentedDumper.add_representer(type(None), _represent_none)


@dataclass
class _TopicStats:
    type_name: str
    qos: Qos
    type_hash: str
    channel_id: int
    count: int = 0


class BagWriter:
    """Write a rosbag2 bag directory (Jazzy layout, one mcap file).

    path: the bag directory (created; must not exist unless overwrite=True, and then it must
    be a bag: only its metadata.yaml and *.mcap are replaced); compression: "zstd", "lz4" or
    "none" (MCAP chunk compression); chunk_size: uncompressed chunk size [bytes].
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 overwrite: bool = False, custom_data: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        from mcap.writer import __version__ as mcap_version

        from radar_bias_ros import __version__ as version

        self.path = Path(path)
        self._prepare_dir(overwrite)
        self.file_name = f"{self.path.name}_0.mcap"
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression must be one of {', '.join(kinds)}, got {compression!r}")
        self._stream: BinaryIO = open(self.path / self.file_name, "wb")
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile="ros2", library=f"radar_bias_ros {version}; mcap-python {mcap_version}")
        self._topics: dict[str, _TopicStats] = {}
        self._schemas: dict[str, int] = {}
        self._start: int | None = None
        self._end = 0
        self.custom_data = dict(custom_data or {})
        self.closed = False

    def _prepare_dir(self, overwrite: bool) -> None:
        if self.path.exists():
            if not self.path.is_dir():
                raise BagError(f"{self.path}: exists and is not a bag directory")
            contents = list(self.path.iterdir())
            if contents and not overwrite:
                raise BagError(f"{self.path}: already exists (choose another output or overwrite)")
            foreign = [p.name for p in contents if p.name != "metadata.yaml" and p.suffix != ".mcap"]
            if foreign:
                raise BagError(f"{self.path}: not a bag directory (holds {foreign[0]}); not overwriting")
            for p in contents:
                p.unlink()
        else:
            self.path.mkdir(parents=True)

    def add_topic(self, topic: str, type_name: str, qos: Qos | None = None) -> int:
        """Register a channel (once per topic); returns its MCAP channel id."""
        if topic in self._topics:
            if self._topics[topic].type_name != type_name:
                raise ValueError(f"topic {topic} already holds {self._topics[topic].type_name}")
            return self._topics[topic].channel_id
        if qos is None:
            qos = ESTIMATE_QOS if type_name == cdr.BIAS_ESTIMATE else PLOT_QOS
        if type_name not in self._schemas:
            self._schemas[type_name] = self._mcap.register_schema(
                type_name, "ros2msg", cdr.schema_text(type_name).encode("utf-8"))
        digest = cdr.type_hash(type_name)
        cid = self._mcap.register_channel(topic, "cdr", self._schemas[type_name],
                                          {"offered_qos_profiles": qos.as_yaml(), "topic_type_hash": digest})
        self._topics[topic] = _TopicStats(type_name, qos, digest, cid)
        return cid

    def write(self, topic: str, log_time_ns: int, data: bytes, type_name: str | None = None) -> None:
        """Append one serialised message (publish time = log time, as rosbag2 records)."""
        if self.closed:
            raise ValueError("bag already closed")
        if topic not in self._topics:
            if type_name is None:
                raise ValueError(f"topic {topic} not added (give type_name or call add_topic)")
            self.add_topic(topic, type_name)
        stats = self._topics[topic]
        t = int(log_time_ns)
        self._mcap.add_message(stats.channel_id, t, data, t, 0)
        stats.count += 1
        self._start = t if self._start is None else min(self._start, t)
        self._end = max(self._end, t)

    def write_plots(self, topic: str, log_time_ns: int, time, radar_id, target_id, range_m, azimuth,
                    *, frame_id: str = "", header_stamp_ns: int | None = None) -> None:
        """Append one RadarPlotArray from PlotBatch-like columns (time [s] float, ids as str)."""
        data = cdr.encode_plot_array(cdr.seconds_to_ns(time), radar_id, target_id, range_m, azimuth,
                                     frame_id=frame_id, header_stamp_ns=header_stamp_ns)
        self.write(topic, log_time_ns, data, cdr.PLOT_ARRAY)

    def write_plot_columns(self, topic: str, log_time_ns: int, columns: cdr.PlotColumns) -> None:
        """Append one RadarPlotArray from decoded columns (exact ns stamps)."""
        self.write(topic, log_time_ns, cdr.encode_plot_columns(columns), cdr.PLOT_ARRAY)

    def write_plot_batch(self, topic: str, log_time_ns: int, batch: PlotBatch, network: Network,
                         frame_id: str = "") -> None:
        """Append one RadarPlotArray from a PlotBatch (radar index → id through network)."""
        ids = np.asarray(network.radar_ids)[np.asarray(batch.radar, dtype=np.int64)]
        self.write_plots(topic, log_time_ns, batch.time, ids, batch.target, batch.range, batch.azimuth,
                         frame_id=frame_id)

    def write_references(self, topic: str, log_time_ns: int, columns: cdr.ReferenceColumns) -> None:
        """Append one ReferencePlotArray (reference reports: ADS-B, multilateration)."""
        self.write(topic, log_time_ns, cdr.encode_reference_columns(columns), cdr.REFERENCE_ARRAY)

    def write_estimate(self, topic: str, log_time_ns: int, estimate: cdr.BiasEstimateMsg) -> None:
        """Append one BiasEstimate."""
        self.write(topic, log_time_ns, cdr.encode_bias_estimate(estimate), cdr.BIAS_ESTIMATE)

    def metadata(self) -> dict[str, Any]:
        """rosbag2_bagfile_information (version 9), fields in rosbag2's order."""
        start = self._start or 0
        duration = self._end - start if self._start is not None else 0
        count = sum(t.count for t in self._topics.values())
        topics = [{"topic_metadata": {"name": name, "type": t.type_name, "serialization_format": "cdr",
                                      "offered_qos_profiles": [t.qos.as_dict()],
                                      "type_description_hash": t.type_hash},
                   "message_count": t.count} for name, t in self._topics.items()]
        return {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION, "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count, "topics_with_message_count": topics,
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": count}],
            "custom_data": self.custom_data or None, "ros_distro": ROS_DISTRO}}

    def close(self) -> None:
        """Finish the mcap file (summary, statistics) and write metadata.yaml."""
        if self.closed:
            return
        self.closed = True
        self._mcap.finish()
        self._stream.close()
        text = yaml.dump(self.metadata(), Dumper=_IndentedDumper, sort_keys=False,
                         default_flow_style=False, allow_unicode=True)
        (self.path / "metadata.yaml").write_text(text, encoding="utf-8")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- MCAP records

# A chunk may not unpack to more than this [bytes] (writers use ~1 MiB chunks; rosbag2 at most a
# few MiB): a few KB of zstd claiming gigabytes is a decompression bomb, not a log.
MAX_CHUNK_BYTES = 64 << 20
LOOSE_BATCH = 1000  # messages outside chunks are handed on in runs of this many
_U64 = struct.Struct("<Q")
OP_FOOTER, OP_CHUNK = 2, 6


class _Short(Exception):
    """A read past the end of the data, or a negative length: the record is damaged."""


class _Bounded:
    """A read-only stream that never reads past its end, whatever length a record claims
    (so a bogus length can neither allocate gigabytes nor overflow), and remembers where it is
    and whether a read came up short."""

    def __init__(self, f: BinaryIO, size: int, pos: int = 0) -> None:
        self._f, self.size, self.pos, self.short = f, size, pos, False

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            raise _Short("negative length")
        want = min(n, self.size - self.pos)
        data = self._f.read(want)
        self.pos += len(data)
        if len(data) < n:
            self.short = True
        return data


@dataclass
class Channel:
    """A channel of a log: topic, type (schema name) and what it needs to be decoded."""

    id: int
    topic: str
    type_name: str
    message_encoding: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str] = field(default_factory=dict)


class _Damage(Exception):
    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(reason)
        self.offset, self.reason = offset, reason


def _read_limited(reader, limit: int, partial: bool) -> bytes:
    """Up to limit + 1 bytes from a decompressing reader (a truncated stream: what came out)."""
    pieces, total = [], 0
    try:
        while total <= limit:
            piece = reader.read(min(1 << 20, limit + 1 - total))
            if not piece:
                break
            pieces.append(piece)
            total += len(piece)
    except Exception:  # zstd/lz4 errors: damaged or, when partial, truncated data
        if not partial:
            raise
    return b"".join(pieces)


def _decompress(compression: str, data: bytes, size: int, partial: bool) -> bytes:
    """A chunk's records, never more than MAX_CHUNK_BYTES nor more than it declares (size)."""
    if compression == "":
        return data
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES} allowed")
    if compression == "zstd":
        import zstandard

        out = _read_limited(zstandard.ZstdDecompressor().stream_reader(data), size, partial)
    elif compression == "lz4":
        import lz4.frame

        out = _read_limited(lz4.frame.LZ4FrameFile(__import__("io").BytesIO(data)), size, partial)
    else:
        raise ValueError(f"unsupported chunk compression {compression[:40]!r}")
    if len(out) > size:
        raise ValueError(f"chunk unpacks to more than the {size} bytes it declares")
    return out


def _records(stream: _Bounded, base: int, skip_magic: bool) -> Iterator[tuple[int, object]]:
    """(offset, record) of the mcap library's StreamReader over a bounded stream; _Damage (with
    the offset of the record that broke) on anything malformed or cut short."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import StreamReader

    reader = StreamReader(stream, skip_magic=skip_magic, emit_chunks=True, record_size_limit=None)
    offset = base + stream.pos
    cut = "record runs past the end of its chunk" if skip_magic else "file ends inside a record"
    try:
        for record in reader.records:
            if stream.short:
                raise _Damage(offset, cut)
            yield offset, record
            offset = base + stream.pos
    except EndOfFile:
        if base + stream.pos != offset:
            raise _Damage(offset, cut) from None
        if not skip_magic:
            raise _Damage(offset, "file ends without a footer") from None
    except _Damage:
        raise
    except (McapError, _Short, struct.error, UnicodeDecodeError, ValueError, OverflowError) as exc:
        raise _Damage(offset, cut if stream.short else f"malformed record ({type(exc).__name__})") from None


class _FileScan:
    """One streaming pass over an MCAP file: schemas, channels and raw messages in file order,
    records read by the mcap library's StreamReader; a damaged record ends the pass (damage),
    after everything before it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, Channel] = {}
        self.damage: _Damage | None = None

    def _record(self, record, out: list) -> None:
        from mcap.records import Channel as McapChannel, Message, Schema

        if isinstance(record, Message):
            out.append((record.log_time, record.channel_id, record.data))
        elif isinstance(record, Schema):
            self.schemas[record.id] = (record.name, record.encoding, bytes(record.data))
        elif isinstance(record, McapChannel):
            name, senc, sdata = self.schemas.get(record.schema_id, ("", "", b""))
            self.channels.setdefault(record.id, Channel(record.id, record.topic, name, record.message_encoding,
                                                        senc, sdata, dict(record.metadata)))

    def _chunk(self, chunk, offset: int, out: list, partial: bool) -> None:
        try:
            records = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size, partial)
        except ValueError as exc:
            raise _Damage(offset, str(exc)) from None
        except Exception as exc:  # zstd/lz4 errors on damaged data
            raise _Damage(offset, f"chunk does not decompress ({str(exc)[:80]})") from None
        if not partial and chunk.uncompressed_crc and zlib.crc32(records) != chunk.uncompressed_crc:
            raise _Damage(offset, "chunk CRC mismatch")
        try:
            for _, record in _records(_Bounded(io.BytesIO(records), len(records)), 0, skip_magic=True):
                self._record(record, out)
        except _Damage as exc:
            if not partial:
                raise _Damage(offset, exc.reason) from None

    def batches(self) -> Iterator[tuple[int, list]]:
        """(chunk start time, [(log_time, channel_id, data), …]) per chunk or loose message run."""
        from mcap.records import Chunk, DataEnd, Footer

        with open(self.path, "rb") as f:
            if f.read(8) != MCAP_MAGIC:
                raise BagError(f"{self.path}: not an MCAP file")
            f.seek(0, 2)
            size = f.tell()
            f.seek(0)
            stream = _Bounded(f, size)
            loose: list = []
            try:
                for offset, record in _records(stream, 0, skip_magic=False):
                    if isinstance(record, (DataEnd, Footer)):
                        break
                    if isinstance(record, Chunk):
                        out: list = []
                        try:
                            self._chunk(record, offset, out, partial=False)
                        except _Damage as exc:
                            self.damage = exc
                        if out:
                            yield min(m[0] for m in out), out
                        if self.damage is not None:
                            break
                        continue
                    self._record(record, loose)
                    if len(loose) >= LOOSE_BATCH:
                        yield min(m[0] for m in loose), loose
                        loose = []
            except _Damage as exc:
                self.damage = exc
                partial = self._truncated_chunk(f, exc.offset, size)
                if partial:
                    yield min(m[0] for m in partial), partial
            if loose:
                yield min(m[0] for m in loose), loose

    def _truncated_chunk(self, f: BinaryIO, offset: int, size: int) -> list:
        """The messages of a chunk cut off by the end of the file (what decompresses of it)."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        f.seek(offset)
        head = f.read(9)
        if len(head) < 9 or head[0] != OP_CHUNK:
            return []
        try:
            chunk = Chunk.read(ReadDataStream(_Bounded(f, size, offset + 9)))
        except Exception:
            return []
        out: list = []
        try:
            self._chunk(chunk, offset, out, partial=True)
        except _Damage:
            return []
        return out


def _summary_channels(path: Path) -> list[Channel] | None:
    """Channels from the summary section (None when the file has no readable summary)."""
    from mcap.records import Footer

    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            if size < 8 + 9 + 20 + 8:
                return None
            f.seek(size - 8 - 29)
            tail = f.read(29 + 8)
            if tail[-8:] != MCAP_MAGIC or tail[0] != OP_FOOTER:
                return None
            summary_start = _U64.unpack_from(tail, 9)[0]
            if not 8 <= summary_start < size - 8 - 29:
                return None
            f.seek(summary_start)
            scan = _FileScan(path)
            for _, record in _records(_Bounded(f, size - 8, summary_start), 0, skip_magic=True):
                if isinstance(record, Footer):
                    break
                scan._record(record, [])
        return list(scan.channels.values())
    except (OSError, struct.error, _Damage):
        return None


# --------------------------------------------------------------------------- reading


def _normalise_type(t: str) -> str:
    base, arr = re.match(r"([^\[]*)(.*)", t).groups()
    return base.split("/")[-1] + arr


def _check_definition(ch: Channel, where: str) -> None:
    """BagError when a channel named like our types carries a different definition."""
    if ch.message_encoding != "cdr":
        raise BagError(f"{where}: channel {ch.topic} ({ch.type_name}) has message encoding "
                       f"{ch.message_encoding!r}, expected 'cdr'")
    if not ch.schema_data or ch.schema_encoding != "ros2msg":
        return  # nothing to compare (no definition stored, or IDL)
    try:
        got = cdr.parse_fields(ch.schema_data.decode("utf-8"))
    except UnicodeDecodeError:
        raise BagError(f"{where}: channel {ch.topic}: schema {ch.type_name} is not text") from None
    want = cdr.parse_fields(cdr.schema_text(ch.type_name))
    for block, fields in want.items():
        if block not in got:
            continue
        g = [(_normalise_type(t), n) for t, n in got[block]]
        w = [(_normalise_type(t), n) for t, n in fields]
        if g != w:
            name = block or ch.type_name
            raise BagError(f"{where}: channel {ch.topic}: schema {name} differs from radar_bias_msgs' "
                           f"(fields {' '.join(f'{t} {n}' for t, n in g)}; expected "
                           f"{' '.join(f'{t} {n}' for t, n in w)})")


@dataclass
class PlotMessage:
    """One decoded plot message: topic, log time [ns] and its plots as columns."""

    topic: str
    log_time_ns: int
    plots: cdr.PlotColumns


@dataclass
class ReadStats:
    """What a read found: messages and plots decoded, and what was rejected and why."""

    messages: int = 0
    plots: int = 0
    rejected_messages: int = 0
    rejected_plots: int = 0
    unknown_radars: dict[str, int] = field(default_factory=dict)
    reference_messages: int = 0
    rejected_reference_messages: int = 0


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def _is_mcap(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == MCAP_MAGIC
    except OSError:
        return False


def read_metadata(path: str | Path) -> dict[str, Any]:
    """rosbag2_bagfile_information of a metadata.yaml (any version); offered_qos_profiles
    normalised to a list of dicts (older versions store a YAML string with integer enums)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        int(info["version"])
    except (OSError, yaml.YAMLError, TypeError, KeyError, ValueError) as exc:
        raise BagError(f"{path}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from None
    for t in info.get("topics_with_message_count") or []:
        meta = t.get("topic_metadata", {})
        qos = meta.get("offered_qos_profiles", [])
        if isinstance(qos, str):
            try:
                meta["offered_qos_profiles"] = yaml.safe_load(qos) or []
            except yaml.YAMLError:
                meta["offered_qos_profiles"] = []
    return info


class BagReader:
    """Plots of a rosbag2 bag directory, a split bag, or a bare .mcap file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.metadata: dict[str, Any] | None = None
        self.warnings: list[str] = []
        self.stats = ReadStats()
        self.files = self._resolve()

    def _resolve(self) -> list[Path]:
        p = self.path
        if p.name == "metadata.yaml" and p.is_file():
            p = self.path = p.parent
        if not p.exists():
            raise BagError(f"{p}: no such bag directory or .mcap file")
        if p.is_file():
            if not _is_mcap(p):
                raise BagError(f"{p}: not an MCAP file")
            return [p]
        meta = p / "metadata.yaml"
        if meta.is_file():
            self.metadata = read_metadata(meta)
            storage = self.metadata.get("storage_identifier", "mcap")
            if storage != "mcap":
                raise BagError(f"{p}: bag storage is {storage!r}; only mcap bags are supported")
            files = [p / Path(f).name for f in self.metadata.get("relative_file_paths") or []]
            missing = [f.name for f in files if not f.is_file()]
            if missing:
                raise BagError(f"{p}: metadata.yaml lists {missing[0]}, which is missing")
        else:
            files = sorted(p.glob("*.mcap"), key=_natural_key)
        if not files:
            raise BagError(f"{p}: no .mcap file in this directory")
        bad = [f.name for f in files if not _is_mcap(f)]
        if bad:
            raise BagError(f"{p}: {bad[0]} is not an MCAP file")
        return files

    def channels(self) -> list[Channel]:
        """Every channel of the log (from the summaries; a scan where a summary is missing)."""
        seen: dict[tuple[str, str], Channel] = {}
        for f in self.files:
            chans = _summary_channels(f)
            if chans is None:
                scan = _FileScan(f)
                for _ in scan.batches():
                    pass
                chans = list(scan.channels.values())
            for c in chans:
                seen.setdefault((c.topic, c.type_name), c)
        return list(seen.values())

    def _describe(self, chans: list[Channel]) -> str:
        return ", ".join(f"{c.topic} ({c.type_name or 'no schema'})" for c in chans) or "no channels"

    def _no_plots(self, chans: list[Channel]) -> BagError:
        return BagError(f"{self.path}: no plot channels ({' or '.join(PLOT_TYPES)}); "
                        f"the log has {self._describe(chans)}")

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        warnings.warn(text, BagWarning, stacklevel=3)

    def plot_messages(self, progress: bool = False) -> Iterator[PlotMessage]:
        """Decoded plot messages of every plot channel, in log-time order.

        BagError first if no file holds a plot channel (naming the channels it has) or a
        plot channel's definition differs from ours. Messages that fail to decode are counted
        in stats.rejected_messages; damage to a file ends that file with a BagWarning.
        """
        summaries = [_summary_channels(f) for f in self.files]
        if all(s is not None for s in summaries):
            chans = [c for s in summaries for c in s]
            if not any(c.type_name in PLOT_TYPES for c in chans):
                raise self._no_plots(self.channels())
            for f, s in zip(self.files, summaries):
                for c in s:
                    if c.type_name in PLOT_TYPES:
                        _check_definition(c, str(f))
        meter = Progress("plots") if progress else None
        seen_plot_channel = False
        all_channels: list[Channel] = []
        first_error = ""
        for f in self.files:
            scan = _FileScan(f)
            checked: dict[int, str | None] = {}
            read_before = self.stats.messages
            for msg in self._merged(scan):
                log_time, cid, data = msg
                kind = checked.get(cid, "?")
                if kind == "?":
                    ch = scan.channels.get(cid)
                    kind = None
                    if ch is not None and ch.type_name in PLOT_TYPES:
                        _check_definition(ch, str(f))
                        kind = ch.type_name
                        seen_plot_channel = True
                    checked[cid] = kind
                if kind is None:
                    continue
                try:
                    cols = cdr.decode_plot_array(data) if kind == cdr.PLOT_ARRAY else cdr.decode_plot(data)
                except cdr.CdrError as exc:
                    self.stats.rejected_messages += 1
                    first_error = first_error or str(exc)
                    continue
                self.stats.messages += 1
                self.stats.plots += len(cols)
                if meter:
                    meter.update(len(cols))
                yield PlotMessage(scan.channels[cid].topic, log_time, cols)
            all_channels += list(scan.channels.values())
            if scan.damage is not None:
                d = scan.damage
                self._warn(f"{f}: damaged or truncated at byte {d.offset} ({d.reason}); "
                           f"read {self.stats.messages - read_before} plot messages of this file before it")
        if meter:
            meter.close()
        if self.stats.rejected_messages:
            self._warn(f"{self.path}: {self.stats.rejected_messages} plot messages could not be decoded "
                       f"(first: {first_error})")
        if not seen_plot_channel and not any(c.type_name in PLOT_TYPES for c in all_channels):
            raise self._no_plots(all_channels)

    @staticmethod
    def _merged(scan: _FileScan) -> Iterator[tuple[int, int, bytes]]:
        """Messages of a file in log-time order: each chunk sorted, overlapping chunks merged
        (a message is released once the next chunk starts later than it)."""
        heap: list = []
        seq = 0
        for start, batch in scan.batches():
            while heap and heap[0][0] <= start:
                t, _, cid, data = heapq.heappop(heap)
                yield t, cid, data
            for t, cid, data in batch:
                heapq.heappush(heap, (t, seq, cid, data))
                seq += 1
        while heap:
            t, _, cid, data = heapq.heappop(heap)
            yield t, cid, data

    def reference_messages(self) -> Iterator[tuple[str, int, cdr.ReferenceColumns]]:
        """(topic, log time [ns], reports) of every ReferencePlotArray / ReferencePlot channel, in
        log-time order per file, read like the plots (_FileScan: damage ends the file with a
        BagWarning). A log without such channels yields nothing; undecodable messages are
        counted in stats.rejected_reference_messages."""
        for f in self.files:
            scan = _FileScan(f)
            kinds: dict[int, str | None] = {}
            for log_time, cid, data in self._merged(scan):
                kind = kinds.get(cid, "?")
                if kind == "?":
                    ch = scan.channels.get(cid)
                    kind = ch.type_name if ch is not None and ch.type_name in REFERENCE_TYPES else None
                    if kind is not None:
                        _check_definition(ch, str(f))
                    kinds[cid] = kind
                if kind is None:
                    continue
                try:
                    decode = cdr.decode_reference_array if kind == cdr.REFERENCE_ARRAY else cdr.decode_reference
                    cols = decode(data)
                except cdr.CdrError:
                    self.stats.rejected_reference_messages += 1
                    continue
                self.stats.reference_messages += 1
                yield scan.channels[cid].topic, log_time, cols
            if scan.damage is not None:
                self._warn(f"{f}: damaged or truncated at byte {scan.damage.offset} ({scan.damage.reason}); "
                           f"reference reports after it not read")

    def read_references(self) -> cdr.ReferenceColumns:
        """Every reference report of the log as one ReferenceColumns (empty when there are none)."""
        return cdr.ReferenceColumns.concatenate([cols for _, _, cols in self.reference_messages()])

    def read_columns(self, progress: bool = False) -> cdr.PlotColumns:
        """Every plot of the log as one PlotColumns (log-time order of messages)."""
        return cdr.PlotColumns.concatenate([m.plots for m in self.plot_messages(progress)])

    def read_plot_batch(self, network: Network, progress: bool = False) -> PlotBatch:
        """Every plot as a PlotBatch over `network`; plots of unconfigured radars are counted
        in stats.rejected_plots / stats.unknown_radars (never silently dropped)."""
        return to_plot_batch(self.read_columns(progress), network, self.stats)


def to_plot_batch(cols: cdr.PlotColumns, network: Network, stats: ReadStats | None = None) -> PlotBatch:
    """PlotColumns → PlotBatch: radar ids → indices k; unknown ids rejected and counted."""
    uniq, inverse = np.unique(cols.radar_id, return_inverse=True)
    index = network.indices(uniq.tolist())[inverse.reshape(-1)] if len(cols) else np.empty(0, np.int64)
    keep = index >= 0
    if stats is not None and not np.all(keep):
        stats.rejected_plots += int(np.count_nonzero(~keep))
        bad, counts = np.unique(cols.radar_id[~keep], return_counts=True)
        for rid, c in zip(bad.tolist(), counts.tolist()):
            stats.unknown_radars[rid] = stats.unknown_radars.get(rid, 0) + c
    return PlotBatch(cols.time[keep], index[keep], cols.target_id[keep], cols.range[keep],
                     cols.azimuth[keep])


def open_bag(path: str | Path) -> BagReader:
    """A reader for a bag directory (with or without metadata.yaml, split or not) or a .mcap."""
    return BagReader(path)
