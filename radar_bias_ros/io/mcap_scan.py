"""MCAP files read as a stream of records, safe against damaged and hostile files.

Records are parsed by the mcap library's StreamReader (one streaming pass) over a stream that
never reads past the end of the file (_Bounded), so a truncated or damaged file, even one
claiming a record of 2^64 bytes, still yields every message before the damage; where it broke
is kept in _FileScan.damage. What stays hand-written, and why the library cannot do it:
- chunk decompression (_decompress): the library unpacks a chunk whole, to whatever size its
  frame claims; here a chunk unpacks to at most MAX_CHUNK_BYTES and to no more than it
  declares (decompression bombs), and a chunk cut off by the end of the file gives what
  decompresses of it (_FileScan._truncated_chunk);
- the split of a chunk holding only Message records (_message_records): one struct call per
  message instead of the library's per-field reads (measured: the bag-reading fast path);
  anything else in a chunk goes through the library.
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


_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
OP_MESSAGE = 5


def _message_records(records: bytes) -> list | None:
    """[(log_time, channel_id, data)] of a decompressed chunk that holds only Message records,
    each length within the chunk and the last ending at its end; None for anything else (other
    record kinds, a bad length), which the mcap library's reader then decides. One struct call
    per message instead of the library's per-field reads: the chunk's messages in one pass."""
    out, pos, end = [], 0, len(records)
    head, msg = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    try:
        while pos < end:
            op, length = head(records, pos)
            body = pos + 9
            if op != OP_MESSAGE or length < 22 or body + length > end:
                return None
            channel, _, log_time, _ = msg(records, body)
            out.append((log_time, channel, records[body + 22:body + length]))
            pos = body + length
    except struct.error:
        return None
    return out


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
        fast = _message_records(records)
        if fast is not None:
            out += fast
            return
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
