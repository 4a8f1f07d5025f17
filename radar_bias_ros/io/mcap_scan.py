"""MCAP files read as a stream of records, safe against damaged and hostile files.

Records are parsed by the mcap library's StreamReader (one streaming pass) over a stream that
never reads past the end of the file (_Bounded), so a truncated or damaged file, even one
claiming a record of 2^64 bytes, still yields every message before the damage; where it broke
is kept in _FileScan.damage. What stays hand-written, and why the library cannot do it:
- chunk decompression (_decompress): the library unpacks a chunk whole, to whatever size its
  frame claims; here a chunk unpacks to at most MAX_CHUNK_BYTES and to no more than it
  declares (decompression bombs), and a chunk cut off by the end of the file gives what
  decompresses of it (_FileScan._truncated_chunk);
- the split of a chunk holding only Message records (_message_table): one struct call per
  message instead of the library's per-field reads, the messages kept as offsets into the
  chunk (MessageTable: no bytes object per message; measured: the bag-reading fast path);
  anything else in a chunk goes through the library;
- MessageIndex records (unused here) are stepped over as the library reads them, without
  building their entries (_StreamReader: 2 × 8-byte reads of Python per message otherwise).
The summary section (channels without a scan) is read with the library's records too.
"""

from __future__ import annotations

import heapq
import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np

from radar_bias_ros.io.bag_errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"

# A chunk may not unpack to more than this [bytes] (writers use ~1 MiB chunks; rosbag2 at most a
# few MiB): a few KB of zstd claiming gigabytes is a decompression bomb, not a log.
MAX_CHUNK_BYTES = 64 << 20
LOOSE_BATCH = 1000  # messages outside chunks are handed on in runs of this many
OP_CHUNK = 6
FOOTER_SIZE = 9 + 8 + 8 + 4  # opcode, length; summary_start, summary_offset_start, summary_crc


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

        out = _read_limited(lz4.frame.LZ4FrameFile(io.BytesIO(data)), size, partial)
    else:
        raise ValueError(f"unsupported chunk compression {compression[:40]!r}")
    if len(out) > size:
        raise ValueError(f"chunk unpacks to more than the {size} bytes it declares")
    return out


def _stream_reader():
    """The mcap library's StreamReader, MessageIndex records stepped over (their entries empty)
    byte for byte as its MessageIndex.read consumes them: 6 bytes, then 16 per entry until the
    declared length is covered (EndOfFile where the stream ends first, as there)."""
    from mcap.exceptions import EndOfFile
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    class _StreamReader(StreamReader):
        def _read_record(self, opcode: int, length: int):
            if opcode != Opcode.MESSAGE_INDEX:
                return super()._read_record(opcode, length)
            channel_id, records_length = struct.unpack("<HI", self._stream.read(6))
            left = 16 * -(-records_length // 16)
            while left:
                piece = self._stream.read(min(left, 1 << 20))
                if len(piece) < min(left, 1 << 20):
                    raise EndOfFile()
                left -= len(piece)
            return MessageIndex(channel_id, [])

    return _StreamReader


def _records(stream: _Bounded, base: int, skip_magic: bool) -> Iterator[tuple[int, object]]:
    """(offset, record) of the mcap library's StreamReader over a bounded stream; _Damage (with
    the offset of the record that broke) on anything malformed or cut short."""
    from mcap.exceptions import EndOfFile, McapError

    reader = _stream_reader()(stream, skip_magic=skip_magic, emit_chunks=True, record_size_limit=None)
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


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
OP_MESSAGE = 5


@dataclass
class MessageTable:
    """Messages of one chunk (or of a run of loose messages) as arrays over one buffer: the CDR
    of message i is raw[start[i]:start[i] + size[i]]; log_time (K,) uint64 [ns], channel (K,)."""

    raw: bytes
    start: np.ndarray
    size: np.ndarray
    log_time: np.ndarray
    channel: np.ndarray

    def __len__(self) -> int:
        return len(self.start)

    @staticmethod
    def of(messages: list) -> "MessageTable":
        """A table of [(log_time, channel_id, data)] (the library's records, loose messages)."""
        size = np.fromiter((len(m[2]) for m in messages), np.int64, len(messages))
        return MessageTable(b"".join(m[2] for m in messages), np.r_[0, np.cumsum(size)[:-1]].astype(np.int64),
                            size, np.fromiter((m[0] for m in messages), np.uint64, len(messages)),
                            np.fromiter((m[1] for m in messages), np.int64, len(messages)))

    def messages(self) -> list:
        """[(log_time, channel_id, data)] of the table (one bytes object per message)."""
        raw = self.raw
        return [(t, c, raw[a:a + n]) for t, c, a, n in
                zip(self.log_time.tolist(), self.channel.tolist(), self.start.tolist(), self.size.tolist())]


def _message_table(records: bytes) -> MessageTable | None:
    """The MessageTable of a decompressed chunk that holds only Message records, each length
    within the chunk and the last ending at its end; None for anything else (other record kinds,
    a bad length), which the mcap library's reader then decides. One struct call per message
    (the walk over the lengths); the fields are then read for all messages at once."""
    at, pos, end = [], 0, len(records)
    head = _RECORD_HEAD.unpack_from
    try:
        while pos < end:
            op, length = head(records, pos)
            if op != OP_MESSAGE or length < 22 or pos + 9 + length > end:
                return None
            at.append(pos)
            pos += 9 + length
    except struct.error:
        return None
    pos = np.array(at, np.int64)
    if not at:
        return MessageTable(records, pos, pos.copy(), np.empty(0, np.uint64), pos.copy())
    buf = np.frombuffer(records, np.uint8)
    length = _gather(buf, pos + 1, 8).view("<u8").reshape(-1).astype(np.int64)
    return MessageTable(records, pos + 9 + 22, length - 22, _gather(buf, pos + 9 + 6, 8).view("<u8").reshape(-1),
                        _gather(buf, pos + 9, 2).view("<u2").reshape(-1).astype(np.int64))


def _gather(buf: np.ndarray, at: np.ndarray, size: int) -> np.ndarray:
    """(K, size) bytes of buf at offsets at (contiguous, for a .view)."""
    return np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(buf, size)[at])


def _message_records(records: bytes) -> list | None:
    """[(log_time, channel_id, data)] of a decompressed chunk holding only Message records
    (_message_table), None for anything else."""
    table = _message_table(records)
    return None if table is None else table.messages()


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

    def _chunk(self, chunk, offset: int, out: list, partial: bool) -> MessageTable | None:
        """A chunk's messages: a MessageTable (only Message records) or, read by the library,
        appended to out (as far as they go when it breaks: _Damage after them)."""
        try:
            records = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size, partial)
        except ValueError as exc:
            raise _Damage(offset, str(exc)) from None
        except Exception as exc:  # zstd/lz4 errors on damaged data
            raise _Damage(offset, f"chunk does not decompress ({str(exc)[:80]})") from None
        if not partial and chunk.uncompressed_crc and zlib.crc32(records) != chunk.uncompressed_crc:
            raise _Damage(offset, "chunk CRC mismatch")
        fast = _message_table(records)
        if fast is not None:
            return fast
        try:
            for _, record in _records(_Bounded(io.BytesIO(records), len(records)), 0, skip_magic=True):
                self._record(record, out)
        except _Damage as exc:
            if not partial:
                raise _Damage(offset, exc.reason) from None
        return None

    def batches(self) -> Iterator[tuple[int, list]]:
        """(chunk start time, [(log_time, channel_id, data), …]) per chunk or loose message run."""
        for start, table in self.tables():
            yield start, table.messages()

    def tables(self) -> Iterator[tuple[int, MessageTable]]:
        """(start time, MessageTable) per chunk or loose message run, in file order; the start
        time is the table's earliest log time [ns]."""
        from mcap.records import Chunk, DataEnd, Footer

        def table(fast, out):
            t = fast if fast is not None else MessageTable.of(out)
            return int(t.log_time.min()), t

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
                        fast = None
                        try:
                            fast = self._chunk(record, offset, out, partial=False)
                        except _Damage as exc:
                            self.damage = exc
                        if out or (fast is not None and len(fast)):
                            yield table(fast, out)
                        if self.damage is not None:
                            break
                        continue
                    self._record(record, loose)
                    if len(loose) >= LOOSE_BATCH:
                        yield table(None, loose)
                        loose = []
            except _Damage as exc:
                self.damage = exc
                partial = self._truncated_chunk(f, exc.offset, size)
                if partial is not None and len(partial):
                    yield table(None, partial) if isinstance(partial, list) else table(partial, [])
            if loose:
                yield table(None, loose)

    def _truncated_chunk(self, f: BinaryIO, offset: int, size: int) -> MessageTable | list | None:
        """The messages of a chunk cut off by the end of the file (what decompresses of it)."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Chunk

        f.seek(offset)
        head = f.read(9)
        if len(head) < 9 or head[0] != OP_CHUNK:
            return None
        try:
            chunk = Chunk.read(ReadDataStream(_Bounded(f, size, offset + 9)))
        except Exception:
            return None
        out: list = []
        try:
            fast = self._chunk(chunk, offset, out, partial=True)
        except _Damage:
            return None
        return fast if fast is not None else out


def _summary_channels(path: Path) -> list[Channel] | None:
    """Channels from the summary section (None when the file has no readable summary): the
    Footer record at the end (the mcap library's reader) points at it."""
    from mcap.records import Footer

    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            footer_at = size - 8 - FOOTER_SIZE
            if footer_at < 8:
                return None
            f.seek(size - 8)
            if f.read(8) != MCAP_MAGIC:
                return None
            f.seek(footer_at)
            _, footer = next(_records(_Bounded(f, size - 8, footer_at), 0, skip_magic=True))
            if not isinstance(footer, Footer) or not 8 <= footer.summary_start < footer_at:
                return None
            f.seek(footer.summary_start)
            scan = _FileScan(path)
            for _, record in _records(_Bounded(f, size - 8, footer.summary_start), 0, skip_magic=True):
                if isinstance(record, Footer):
                    break
                scan._record(record, [])
        return list(scan.channels.values())
    except (OSError, StopIteration, _Damage):
        return None

def merged(scan: _FileScan) -> Iterator[tuple[int, int, bytes]]:
    """(log_time, channel_id, data) of a file in log-time order: each chunk sorted, overlapping
    chunks merged (a message is released once the next chunk starts later than it)."""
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


def is_mcap(path: Path) -> bool:
    """Whether the file starts with the MCAP magic."""
    try:
        with open(path, "rb") as f:
            return f.read(8) == MCAP_MAGIC
    except OSError:
        return False
