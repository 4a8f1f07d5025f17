"""rosbag2 bags written as ROS 2 Jazzy writes them: BagWriter.

`<dir>/metadata.yaml` (rosbag2_bagfile_information version 9, io.bag_metadata) and
`<dir>/<dir name>_0.mcap` in the ros2 profile: schema encoding ros2msg (the .msg text with its
dependencies, as rosbag2 concatenates them), message encoding cdr, channel metadata
offered_qos_profiles (YAML string) and topic_type_hash (RIHS01), chunked and compressed
(zstd by default), with the summary, indexes and Statistics record of the mcap Writer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from radar_bias_ros.core.network import Network
from radar_bias_ros.core.plots import PlotBatch
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag_errors import BagError
from radar_bias_ros.io.bag_metadata import ESTIMATE_QOS, PLOT_QOS, Qos, bag_information, metadata_yaml
from radar_bias_ros.io.staging import OutputError, StagedDirectory


@dataclass
class _TopicStats:
    type_name: str
    qos: Qos
    type_hash: str
    channel_id: int
    count: int = 0


class BagWriter:
    """Write a rosbag2 bag directory (Jazzy layout, one mcap file).

    path: the bag directory. It is built in a temporary sibling (io.staging) and appears at
    `path` only on close() or keep(): a writer aborted leaves nothing; keep(), after a failure,
    closes what was written so far as a valid bag (nothing when it holds no message). `path` must not
    exist (an empty directory is taken) unless overwrite=True, and then it must be a bag: only
    metadata.yaml, *.mcap and the `also_owned` file names may be in it, and it is replaced as a
    whole. compression: "zstd", "lz4" or "none" (MCAP chunk compression); chunk_size:
    uncompressed chunk size [bytes]. Files the caller adds to the bag go into `directory`.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 overwrite: bool = False, custom_data: dict[str, str] | None = None,
                 also_owned: tuple[str, ...] = ()) -> None:
        from mcap.writer import CompressionType, Writer
        from mcap.writer import __version__ as mcap_version

        from radar_bias_ros import __version__ as version

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression must be one of {', '.join(kinds)}, got {compression!r}")
        try:
            self._stage = StagedDirectory(path, overwrite=overwrite, what="bag", owned=lambda name: (
                name == "metadata.yaml" or name.endswith(".mcap") or name in also_owned))
        except OutputError as exc:
            raise BagError(str(exc)) from None
        self.path = self._stage.target  # absolute, as the system resolves it (staging.absolute)
        self.file_name = f"{self.path.name}_0.mcap"
        try:
            self._stream: BinaryIO = open(self._stage.path / self.file_name, "wb")
        except OSError:
            self._stage.abort()
            raise
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile="ros2", library=f"radar_bias_ros {version}; mcap-python {mcap_version}")
        self._topics: dict[str, _TopicStats] = {}
        self._schemas: dict[str, int] = {}
        self._start: int | None = None
        self._end = 0
        self.custom_data = dict(custom_data or {})
        self.closed = False
        self.received = 0     # messages handed to write()
        self.error: BaseException | None = None  # what broke the writer (a failed write), if anything
        self._broken = False  # a write raised: the mcap writer's state no longer matches the file

    @property
    def directory(self) -> Path:
        """Where the bag's files are now: the temporary sibling until close(), then `path`."""
        return self.path if self._stage.done else self._stage.path

    @property
    def replaces(self) -> bool:
        """Whether an old bag (a directory holding something) is at `path`, for close()/keep() to replace."""
        return self._stage.replaces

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
        if self._broken:
            raise BagError(f"{self.path}: an earlier write failed; the bag takes no more messages")
        self.received += 1
        try:
            self._mcap.add_message(stats.channel_id, t, data, t, 0)
        except BaseException as exc:  # e.g. a chunk half written (disk full): keep() ends the file as it is
            self._broken, self.error = True, exc
            raise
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
        return bag_information(self.file_name, self._start, self._end, self._topics, self.custom_data)

    def close(self) -> None:
        """Finish the mcap file (summary, statistics), write metadata.yaml, move the bag into place."""
        if self.closed:
            return
        self.closed = True
        try:
            self._mcap.finish()
            self._stream.close()
            (self._stage.path / "metadata.yaml").write_text(metadata_yaml(self.metadata()), encoding="utf-8")
            self._stage.commit()
        except BaseException:
            self._stage.abort()
            raise

    def keep(self, keep_empty: bool = False) -> int:
        """Close, keeping what was recorded whatever failed: returns the messages the bag at `path`
        now holds (a valid bag, metadata.yaml counting exactly those). With none (unless
        keep_empty, nothing failed and no old bag is at `path`), as abort(): nothing appears at
        `path`, an existing bag there is left alone.

        A healthy writer is closed as close() does (every message received is kept). One broken
        by a write error (error: that error; close() itself may be what fails, the disk full
        when the last chunk is written) has its file ended after its last whole record
        (io.mcap_repair: the chunk being written is lost) and its messages counted by reading
        the file back. An existing bag at `path` is replaced (overwrite) only by a bag that
        holds messages. BagError when the bag cannot be finished: the temporary directory is
        then left in place (named in the message) and nothing at `path` is touched.
        """
        if self.closed:
            raise ValueError("bag already closed")
        self.closed = True
        if not self._broken:
            try:
                self._mcap.finish()
                self._stream.close()
            except Exception as exc:  # finish() writes the last chunk and the summary: the disk may be full
                self._broken, self.error = True, exc
        try:
            if self._broken:
                self._recount()
            # an empty bag only where there is no old one: an old bag is replaced only by messages
            empty_ok = keep_empty and self.error is None and not self.replaces
            if not empty_ok and not sum(t.count for t in self._topics.values()):
                self._stage.abort()
                return 0
            (self._stage.path / "metadata.yaml").write_text(metadata_yaml(self.metadata()), encoding="utf-8")
            self._stage.commit()
        except (OSError, ValueError) as exc:
            raise BagError(f"{self.path}: could not finish the bag ({exc}); what was written is in "
                           f"{self._stage.path}") from None
        return sum(t.count for t in self._topics.values())

    def _recount(self) -> None:
        """End the torn file (io.mcap_repair) and take the counts and times from what it holds."""
        from radar_bias_ros.io.mcap_repair import end_torn

        try:
            self._stream.close()  # flushes what it still holds (it may fail again: then as it is)
        except OSError:
            pass
        kept = end_torn(self._stage.path / self.file_name)
        for stats in self._topics.values():
            stats.count = kept.counts.get(stats.channel_id, 0)
        self._start, self._end = kept.start_ns, kept.end_ns

    def abort(self) -> None:
        """Discard the bag: nothing appears at `path` (an existing bag there is left as it was)."""
        if self.closed:
            return
        self.closed = True
        self._stream.close()
        self._stage.abort()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
