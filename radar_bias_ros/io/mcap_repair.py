"""An MCAP file whose writer stopped part-way (a write error: disk full, file size limit, I/O
error) ended as a valid file holding every record written whole: end_torn().

A writer appends, so what reached the file is a prefix of what it meant to write: records
whole up to some offset, then at most the beginning of one more (a chunk, usually). The file
is cut after its last whole record (before a DataEnd, if the writer got that far: its summary
may be torn) and ended with DataEnd, Footer and the magic, 50 bytes and no summary section
(summary_start 0, which the MCAP specification allows: readers then scan the data section, as
mcap's readers, rosbag2's mcap plugin and our own io.mcap_scan do). A summary needs chunk
indexes to be of use to rosbag2's reader, and they would have to be rebuilt from the file: a
file without one is the smaller thing to write on a disk that just filled up. The messages of
the torn record (at most one chunk, ≈ chunk_size bytes of messages) are lost.

When even those 50 bytes cannot be written (the cut fell within 50 bytes of a size limit, or
the disk stays full), the last whole record is dropped too and the end written again, record by
record back towards the start.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radar_bias_ros.io.mcap_scan import MCAP_MAGIC, _FileScan

_HEAD = struct.Struct("<BQ")  # opcode, record length
_OP_HEADER, _OP_DATA_END = 0x01, 0x0F


@dataclass
class Kept:
    """What an ended file holds: messages per channel id, log time span [ns], its size [bytes]."""

    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int = 0
    size: int = 0

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _cut_points(path: Path) -> list[int]:
    """Offsets at which the file can be cut to end it: after the Header, then after each whole
    record up to the last (stopping at a DataEnd); ascending. Empty when not even the magic
    and a whole Header record are there (nothing to keep)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(0)
        if f.read(8) != MCAP_MAGIC:
            return []
        pos, points = 8, []
        while pos + _HEAD.size <= size:
            f.seek(pos)
            op, length = _HEAD.unpack(f.read(_HEAD.size))
            end = pos + _HEAD.size + length
            if end > size or (not points and op != _OP_HEADER) or op == _OP_DATA_END:
                break
            points.append(end)
            pos = end
    return points


def _ending() -> bytes:
    """DataEnd (no CRC), Footer without a summary, magic: the library's own records."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import DataEnd, Footer

    builder = RecordBuilder()
    DataEnd(data_section_crc=0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP_MAGIC


def end_torn(path: str | Path) -> Kept:
    """Cut the MCAP file at `path` after its last whole record and end it there (see module);
    returns what it then holds, counted by reading it back. OSError when no end can be written
    (the file is then as the writer left it); Kept with no messages when nothing was kept."""
    path = Path(path)
    points = _cut_points(path)
    if not points:
        return Kept()
    ending, error = _ending(), None
    for cut in reversed(points):
        try:
            with open(path, "r+b") as f:
                f.truncate(cut)
                f.seek(cut)
                f.write(ending)
            break
        except OSError as exc:  # no room for the end even now: give up the last chunk as well
            error = exc
    else:
        raise error
    return _count(path)


def _count(path: Path) -> Kept:
    """Messages per channel and their time span, read back (ValueError if the file does not read
    cleanly to its end, which an ended file must)."""
    scan = _FileScan(path)
    kept = Kept(size=path.stat().st_size)
    for _, table in scan.tables():
        ids, n = np.unique(table.channel, return_counts=True)
        for cid, k in zip(ids.tolist(), n.tolist()):
            kept.counts[cid] = kept.counts.get(cid, 0) + k
        lo, hi = int(table.log_time.min()), int(table.log_time.max())
        kept.start_ns = lo if kept.start_ns is None else min(kept.start_ns, lo)
        kept.end_ns = max(kept.end_ns, hi)
    if scan.damage is not None:
        raise ValueError(f"{path}: still damaged at byte {scan.damage.offset} ({scan.damage.reason})")
    return kept
