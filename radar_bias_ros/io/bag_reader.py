"""Plots and reference reports read back from rosbag2 logs: open_bag → BagReader.

A bag directory (metadata.yaml or not; a split bag x_0.mcap, x_1.mcap, … read in order as one
stream) or a bare .mcap file. Plots come from every channel whose schema is
radar_bias_msgs/msg/RadarPlotArray or RadarPlot, in log-time order, decoded by io.cdr into
columns; records come from io.mcap_scan (damage ends a file with a BagWarning saying how many
messages were read and where it broke). Reference reports (ReferencePlotArray / ReferencePlot
channels: ADS-B) are read the same way (BagReader.reference_messages): they are few beside the plots.

Two routes give the same plots: plot_messages (one PlotMessage per message) and plot_groups
(PlotGroup: runs of messages as arrays, each chunk decoded in one pass over its bytes, no
Python object per message; the offline estimator's path). test_bag_groups holds them equal.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from radar_bias_ros.core.network import Network
from radar_bias_ros.core.plots import PlotBatch
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag_errors import BagError, BagWarning
from radar_bias_ros.io.bag_metadata import read_metadata
from radar_bias_ros.io.cdr_batch import decode_plot_arrays
from radar_bias_ros.io.mcap_scan import Channel, _FileScan, _summary_channels, is_mcap, merged
from radar_bias_ros.io.plot_groups import PlotGroup, released, arrived
from radar_bias_ros.io.progress import Progress

PLOT_TYPES = (cdr.PLOT_ARRAY, cdr.PLOT)
REFERENCE_TYPES = (cdr.REFERENCE_ARRAY, cdr.REFERENCE)
DECODE_BATCH = 1024  # plot messages decoded together (bounded memory: a few MB)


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


def _typed_messages(scan: _FileScan, types: tuple[str, ...]) -> Iterator[tuple[int, str, str, bytes]]:
    """(log time [ns], topic, type name, CDR) of a file's messages on channels of `types`, in
    log-time order; a channel's definition is checked when its first message comes."""
    kinds: dict[int, str | None] = {}
    for log_time, cid, data in merged(scan):
        kind = kinds.get(cid, "?")
        if kind == "?":
            ch = scan.channels.get(cid)
            kind = kinds[cid] = ch.type_name if ch is not None and ch.type_name in types else None
            if kind is not None:
                _check_definition(ch, str(scan.path))
        if kind is not None:
            yield log_time, scan.channels[cid].topic, kind, data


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



class BagReader:
    """Plots of a rosbag2 bag directory, a split bag, or a bare .mcap file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.metadata: dict[str, Any] | None = None
        self.warnings: list[str] = []
        self.stats = ReadStats()
        self._first_error = ""  # the first undecodable plot message's error
        self.files = self._resolve()

    def _resolve(self) -> list[Path]:
        p = self.path
        if p.name == "metadata.yaml" and p.is_file():
            p = self.path = p.parent
        if not p.exists():
            raise BagError(f"{p}: no such bag directory or .mcap file")
        if p.is_file():
            if not is_mcap(p):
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
        bad = [f.name for f in files if not is_mcap(f)]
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

    def _warn(self, text: str, stacklevel: int = 3) -> None:
        self.warnings.append(text)
        warnings.warn(text, BagWarning, stacklevel=stacklevel)

    def _warn_damage(self, scan: _FileScan, what: str) -> None:
        """A BagWarning when the scan of a file ended at damage (where, why, and `what` was read)."""
        if scan.damage is not None:
            d = scan.damage
            self._warn(f"{scan.path}: damaged or truncated at byte {d.offset} ({d.reason}); {what}", stacklevel=4)

    def plot_messages(self, progress: bool = False) -> Iterator[PlotMessage]:
        """Decoded plot messages of every plot channel, in log-time order.

        BagError first if no file holds a plot channel (naming the channels it has) or a
        plot channel's definition differs from ours. Messages that fail to decode are counted
        in stats.rejected_messages; damage to a file ends that file with a BagWarning.
        """
        self._check_summaries()
        meter = Progress("plots") if progress else None
        seen_plot_channel = False
        all_channels: list[Channel] = []
        pending: list = []  # raw plot messages waiting to be decoded together (_decoded)
        for f in self.files:
            scan = _FileScan(f)
            read_before = self.stats.messages
            for msg in _typed_messages(scan, PLOT_TYPES):  # (log time, topic, type, CDR)
                seen_plot_channel = True
                pending.append(msg)
                if len(pending) >= DECODE_BATCH or msg[2] != cdr.PLOT_ARRAY:
                    yield from self._decoded(pending, meter)
                    pending = []
            yield from self._decoded(pending, meter)
            pending = []
            all_channels += list(scan.channels.values())
            self._warn_damage(scan, f"read {self.stats.messages - read_before} plot messages of this file before it")
        self._finish(meter, seen_plot_channel, all_channels)

    def plot_groups(self, progress: bool = False) -> Iterator[PlotGroup]:
        """The plot messages of plot_messages (same order, values, counts, warnings and errors)
        as PlotGroups of consecutive messages: each chunk's messages decoded in one pass when
        it is read, released in log-time order as mcap_scan.merged releases them."""
        self._check_summaries()
        meter = Progress("plots") if progress else None
        seen_plot_channel = False
        all_channels: list[Channel] = []
        for f in self.files:
            scan = _FileScan(f)
            read_before = self.stats.messages
            kinds: dict[int, str | None] = {}  # as _typed_messages: decided at a channel's first message
            held, seq = None, 0
            for start, table in scan.tables():
                if held is not None:
                    now, held = held.split(held.log_time <= start)
                    seen_plot_channel |= yield from self._groups_of(now, scan, kinds, meter)
                run = arrived(table, scan.channels, seq, PLOT_TYPES)
                seq += len(table)
                held = run if held is None else held.concatenate(run)
            if held is not None:
                seen_plot_channel |= yield from self._groups_of(held, scan, kinds, meter)
            all_channels += list(scan.channels.values())
            self._warn_damage(scan, f"read {self.stats.messages - read_before} plot messages of this file before it")
        self._finish(meter, seen_plot_channel, all_channels)

    def _groups_of(self, run, scan: _FileScan, kinds: dict, meter):
        """Yield the PlotGroup of a released run (log-time order); whether it held plot messages."""
        group, rejected, first_error, any_plot = released(run, scan, kinds, PLOT_TYPES, _check_definition)
        if rejected:
            self.stats.rejected_messages += rejected
            self._first_error = self._first_error or first_error
        if group is not None and len(group):
            self.stats.messages += len(group)
            self.stats.plots += len(group.columns)
            if meter:
                meter.update(len(group.columns))
            yield group
        return any_plot

    def _check_summaries(self) -> None:
        """BagError when the summaries (all files have one) show no plot channel or a plot
        channel's definition differs from ours; without summaries the scan decides."""
        summaries = [_summary_channels(f) for f in self.files]
        if all(s is not None for s in summaries):
            chans = [c for s in summaries for c in s]
            if not any(c.type_name in PLOT_TYPES for c in chans):
                raise self._no_plots(self.channels())
            for f, s in zip(self.files, summaries):
                for c in s:
                    if c.type_name in PLOT_TYPES:
                        _check_definition(c, str(f))

    def _finish(self, meter, seen_plot_channel: bool, all_channels: list[Channel]) -> None:
        """End of a plot read: the undecodable messages' warning; BagError if no plot channel."""
        if meter:
            meter.close()
        if self.stats.rejected_messages:
            self._warn(f"{self.path}: {self.stats.rejected_messages} plot messages could not be decoded "
                       f"(first: {self._first_error})")
        if not seen_plot_channel and not any(c.type_name in PLOT_TYPES for c in all_channels):
            raise self._no_plots(all_channels)

    def _decoded(self, pending: list, meter) -> Iterator[PlotMessage]:
        """Decode raw plot messages [(log time, topic, type, CDR)]: RadarPlotArrays in one pass
        (io.cdr_batch), a RadarPlot alone; undecodable ones are counted, the others yielded."""
        arrays = [m[3] for m in pending if m[2] == cdr.PLOT_ARRAY]
        batch = decode_plot_arrays(arrays) if arrays else None
        if batch is not None and batch.errors:
            self.stats.rejected_messages += len(batch.errors)
            self._first_error = self._first_error or batch.errors[0][1]
        i = 0
        for log_time, topic, kind, data in pending:
            if kind == cdr.PLOT_ARRAY:
                cols, i = batch.message(i), i + 1
                if cols is None:
                    continue
            else:
                try:
                    cols = cdr.decode_plot(data)
                except cdr.CdrError as exc:
                    self.stats.rejected_messages += 1
                    self._first_error = self._first_error or str(exc)
                    continue
            self.stats.messages += 1
            self.stats.plots += len(cols)
            if meter:
                meter.update(len(cols))
            yield PlotMessage(topic, log_time, cols)

    def reference_messages(self) -> Iterator[tuple[str, int, cdr.ReferenceColumns]]:
        """(topic, log time [ns], reports) of every ReferencePlotArray / ReferencePlot channel, in
        log-time order per file, read like the plots (_FileScan: damage ends the file with a
        BagWarning). A log without such channels yields nothing; undecodable messages are
        counted in stats.rejected_reference_messages."""
        for f in self.files:
            scan = _FileScan(f)
            for log_time, topic, kind, data in _typed_messages(scan, REFERENCE_TYPES):
                try:
                    decode = cdr.decode_reference_array if kind == cdr.REFERENCE_ARRAY else cdr.decode_reference
                    cols = decode(data)
                except cdr.CdrError:
                    self.stats.rejected_reference_messages += 1
                    continue
                self.stats.reference_messages += 1
                yield topic, log_time, cols
            self._warn_damage(scan, "reference reports after it not read")

    def read_references(self) -> cdr.ReferenceColumns:
        """Every reference report of the log as one ReferenceColumns (empty when there are none)."""
        return cdr.ReferenceColumns.concatenate([cols for _, _, cols in self.reference_messages()])

    def read_columns(self, progress: bool = False) -> cdr.PlotColumns:
        """Every plot of the log as one PlotColumns (log-time order of messages)."""
        return cdr.PlotColumns.concatenate([g.columns for g in self.plot_groups(progress)])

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

