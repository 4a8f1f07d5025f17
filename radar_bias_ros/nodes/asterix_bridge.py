"""asterix_bridge: ASTERIX CAT048 (and CAT021) from UDP or a recording → RadarPlotArray (ReferencePlotArray).

Each datagram is decoded and converted by radar_bias_ros.io.asterix (slant → plane Π with the
configured geodetic sites) and published as one RadarPlotArray per radar on `topic`
(default `radar_plots`, the estimator's default subscription), QoS reliable keep_last(1000).
Records that give no plot are counted by reason and reported on /diagnostics; bad datagrams
never stop the node, and a feed that stops (or a file that ends) leaves the node waiting.
With `reference_ids` set, CAT021 (ADS-B) reports are decoded by radar_bias_ros.io.cat021 and
published as one ReferencePlotArray per burst on the first of `reference_topics`.

Network (radar_ids, origin, radars.<id>.{latitude, longitude, altitude, sac, sic, ...}) comes
from the parameters file (interfaces.md), e.g.
    asterix_bridge --ros-args --params-file config/asterix_sample.yaml -p source:=file -p file_path:=x.pcap
"""

from __future__ import annotations

import errno
import os
import socket
import struct
import time
from collections import Counter
from typing import Iterator

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from radar_bias_msgs.msg import RadarPlotArray, ReferencePlotArray

from ..core.plots import PlotBatch
from ..io import asterix as ax
from ..io import cat021 as c21
from ..io import cdr
from ..io.names import check_topic
from .common import (DIAGNOSTICS_QOS, PLOT_QOS, check_overrides, declare_network, describe, diagnostic,
                     diagnostic_array, spin_node)

TICK = 0.02                 # [s] period of the socket drain / replay timer (plots wait ≤ this)
TICK_BUDGET = 0.015         # [s] of reading per tick at most, so the executor stays responsive
MAX_BURST = 2000            # datagrams converted together at most
RECV_BUFFER = 1 << 23       # [bytes] socket receive buffer requested (bursts of a whole scan)
STALE_AFTER = 10.0          # [s] without data before diagnostics say the feed is silent


class AsterixBridge(Node):

    def __init__(self) -> None:
        super().__init__("asterix_bridge")
        config = declare_network(self)
        self.network = config.network
        s = self._declare_settings()
        check_overrides(self)  # refused before a socket or file is opened or anything is logged
        check_topic(s["topic"], "parameter topic")
        sources = dict(config.sources)
        sources.update(ax.parse_source_map(s["source_map"], self.network.radar_ids))
        reference_ids = [r for r in s["reference_ids"] if r]
        if not sources and not reference_ids:
            raise ValueError("no radar has an ASTERIX source: give radars.<id>.sac/sic or source_map")
        geometry = ax.geometry_from_config(config)
        self.pipeline = ax.AsterixToPlots(
            self.network, geometry, sources, date=ax.parse_date(s["date"]),
            default_altitude=s["default_altitude"] if s["default_altitude"] >= 0 else None, dedupe=s["dedupe"])
        self._setup_references(s, geometry, reference_ids)
        self.reference_messages = 0
        self.read_counts: Counter = Counter()
        self.per_radar = np.zeros(len(self.network), dtype=np.int64)
        self.messages = 0
        self._last_data = None
        self.publisher = self.create_publisher(RadarPlotArray, s["topic"], PLOT_QOS)
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.source = s["source"]
        self.sock = None
        self.replay: Iterator[ax.Datagram] | None = None
        self._pending: tuple[ax.Datagram, PlotBatch | None] | None = None
        self._clock0: tuple[float, float] | None = None   # (wall, feed time) at the first replayed datagram
        self._ready_since: float | None = None
        where = self._open_source(s)
        self.create_timer(TICK, self._on_tick)
        self.create_timer(s["diagnostics_period"], self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"bridging ASTERIX CAT048 from {self.source} {where} for "
                               f"{', '.join(f'{a}/{b}={r}' for (a, b), r in sorted(sources.items()))} "
                               f"onto {self.publisher.topic_name}"
                               + (f"; CAT021 edition {self.references.edition} onto "
                                  f"{self.reference_publisher.topic_name}" if self.references is not None else ""))

    def _setup_references(self, s: dict, geometry, reference_ids: list[str]) -> None:
        """CAT021 → ReferencePlotArray on the first reference_topics entry, when reference_ids is set."""
        self.references: c21.Cat021ToReferences | None = None
        self.reference_publisher = None
        if reference_ids:
            topics = [t for t in s["reference_topics"] if t]
            if not topics:
                raise ValueError("reference_ids is set but reference_topics is empty: where to publish CAT021")
            self.references = c21.Cat021ToReferences(
                geometry, c21.parse_reference_map(s["reference_source_map"], reference_ids),
                s["cat021_edition"], date=ax.parse_date(s["date"]), dedupe=s["dedupe"])
            self.reference_publisher = self.create_publisher(ReferencePlotArray, topics[0], PLOT_QOS)

    def _open_source(self, s: dict) -> str:
        """Open the UDP socket or the recording to replay; returns where the data comes from (for the log)."""
        if self.source == "udp":
            self.sock = _open_socket(s["address"], s["port"], s["multicast_group"], s["interface"])
            where = f"{s['multicast_group'] or s['address']}:{s['port']}"
        elif self.source == "file":
            if not s["file_path"]:
                raise ValueError("source 'file' needs file_path")
            if os.path.exists(s["file_path"]) and not os.path.isfile(s["file_path"]):  # /dev/zero, a FIFO
                raise ValueError(f"file_path {s['file_path']}: not a regular file (a pcap or raw ASTERIX recording)")
            try:
                self.replay = ax.read_recording(s["file_path"], self.read_counts)
                if not s["date"] and not ax.is_pcap(s["file_path"]):
                    raise ValueError(f"{s['file_path']}: a raw ASTERIX file has no capture time: set date")
            except OSError as exc:
                raise ValueError(f"cannot read {s['file_path']}: {exc.strerror or exc}") from None
            self.replay_rate = s["replay_rate"]
            self.wait_for_subscribers = s["wait_for_subscribers"]
            where = f"{s['file_path']} at ×{self.replay_rate:g}" if self.replay_rate > 0 else s["file_path"]
        else:
            raise ValueError(f"source must be 'udp' or 'file', got {self.source!r}")
        return where

    # -- parameters -------------------------------------------------------------------------
    def _declare_settings(self) -> dict:
        p = self.declare_parameter
        d = {
            "source": p("source", "udp", describe("'udp' (live feed) or 'file' (pcap or raw ASTERIX replay)", True)),
            "address": p("address", "0.0.0.0", describe("udp: local address to bind", True)),
            "port": p("port", 21112, describe("udp: local UDP port", True, integer_range=[_range(1, 65535)])),
            "multicast_group": p("multicast_group", "", describe("udp: multicast group to join; '' = unicast", True)),
            "interface": p("interface", "", describe(
                "udp: address of the local interface for the multicast join; '' = any", True)),
            "file_path": p("file_path", "", describe("file: the recording (pcap or raw ASTERIX)", True)),
            "replay_rate": p("replay_rate", 1.0, describe(
                "file: replay speed, × real time (capture times, or plot times for raw files); 0 = at once",
                True, floating_point_range=[_range(0.0, 1e6)])),
            "date": p("date", "", describe(
                "UTC date YYYY-MM-DD of the I048/140 times of day; '' = the capture (pcap) or reception date",
                True)),
            "default_altitude": p("default_altitude", -1.0, describe(
                "Target height [m] for plots without a valid flight level (I048/090); < 0 = skip them", True)),
            "wait_for_subscribers": p("wait_for_subscribers", 0, describe(
                "file: start the replay once this many subscriptions listen on the plot topic (+0.5 s "
                "for matching), so a replay into a starting estimator loses nothing", True,
                integer_range=[_range(0, 1000)])),
            "dedupe": p("dedupe", True, describe("Drop records repeated by redundant feeds (LAN A/B)", True)),
            "source_map": p("source_map", [""], describe(
                "Extra SAC/SIC → radar_id entries 'sac/sic=radar_id' (beside radars.<id>.sac/sic)", True)),
            "topic": p("topic", "radar_plots", describe("RadarPlotArray topic", True)),
            "reference_ids": p("reference_ids", [""], describe(
                "Reference sources (ADS-B); [] = CAT021 not decoded (counted other_category)", True)),
            "reference_topics": p("reference_topics", [""], describe(
                "ReferencePlotArray topic: CAT021 reports are published on the first", True)),
            "reference_source_map": p("reference_source_map", [""], describe(
                "CAT021 SAC/SIC → reference id entries 'sac/sic=id'; [] with one reference id = every source", True)),
            "cat021_edition": p("cat021_edition", "2", describe(
                "CAT021 edition of the feed: '2' (2.x) or '0.26'", True)),
            "diagnostics_period": p("diagnostics_period", 1.0, describe(
                "Period of /diagnostics [s]", True, floating_point_range=[_range(0.01, 3600.0)])),
        }
        return {k: v.value for k, v in d.items()}

    def _on_set_parameters(self, params) -> SetParametersResult:
        names = [p.name for p in params]
        return SetParametersResult(successful=False, reason=f"{', '.join(names)}: read-only; restart the bridge")

    # -- data -------------------------------------------------------------------------------
    def _on_tick(self) -> None:
        deadline = time.monotonic() + TICK_BUDGET
        if self.sock is not None:
            self._drain_socket(deadline)
        elif (self.replay is not None or self._pending is not None) and self._listeners_ready():
            self._replay(deadline)

    def _listeners_ready(self) -> bool:
        if self.wait_for_subscribers <= 0:
            return True
        if self._ready_since is None:
            if self.publisher.get_subscription_count() < self.wait_for_subscribers:
                return False
            self._ready_since = time.monotonic()
        return time.monotonic() - self._ready_since >= 0.5

    def _drain_socket(self, deadline: float) -> None:
        """Read what the socket holds (bounded), convert it as one burst, publish."""
        payloads: list[bytes] = []
        while len(payloads) < MAX_BURST and time.monotonic() < deadline:
            try:
                payloads.append(self.sock.recv(65535))
            except BlockingIOError:
                break
            except OSError as exc:  # e.g. an ICMP error echoed on the socket: count it, go on
                self.read_counts[f"socket_error.{errno.errorcode.get(exc.errno, exc.errno)}"] += 1
                break
        if payloads:
            now = time.time()  # reception time: the day of each I048/140 time of day (±12 h)
            self._last_data = time.monotonic()
            self._publish(*self._convert([ax.Datagram(p, now) for p in payloads]))

    def _replay(self, deadline: float) -> None:
        """Convert and publish the datagrams that are due (all of them, bounded, at rate 0)."""
        datagrams: list[ax.Datagram] = []
        batches: list[PlotBatch] = []
        while len(datagrams) + len(batches) < MAX_BURST and time.monotonic() < deadline:
            if self._pending is None:
                datagram = next(self.replay, None) if self.replay is not None else None
                if datagram is None:
                    if self.replay is not None:
                        self.get_logger().info("end of the recording; waiting")
                    self.replay = None
                    break
                # a raw file has no capture time: its plots' time paces it, so convert it now
                paced_by_plots = self.replay_rate > 0 and datagram.capture_time is None
                self._pending = (datagram, self._convert([datagram]) if paced_by_plots else None)
            datagram, batch = self._pending
            feed = datagram.capture_time if batch is None else (float(batch[0].time.max()) if len(batch[0]) else None)
            if not self._due(feed):
                break
            self._pending = None
            if batch is None:
                datagrams.append(datagram)
            else:
                batches.append(batch)
        if datagrams:
            batches.append(self._convert(datagrams))
        if datagrams or batches:
            self._last_data = time.monotonic()
        for batch in batches:
            self._publish(*batch)

    def _convert(self, datagrams: list[ax.Datagram]) -> tuple[PlotBatch, cdr.ReferenceColumns | None]:
        """Plots and (with references configured) CAT021 reports of a burst of datagrams."""
        if self.references is None:
            return self.pipeline.process_many(datagrams), None
        blocks: list = []
        batch = self.pipeline.process_many(datagrams, blocks)
        return batch, self.references.process_blocks(blocks)

    def _due(self, feed: float | None) -> bool:
        """Pace the replay: feed time (capture, else newest plot) against the wall clock."""
        if self.replay_rate <= 0 or feed is None:
            return True
        now = time.monotonic()
        if self._clock0 is None:
            self._clock0 = (now, feed)
        return now >= self._clock0[0] + (feed - self._clock0[1]) / self.replay_rate

    def _publish(self, batch: PlotBatch, references: cdr.ReferenceColumns | None = None) -> None:
        if references is not None and len(references):
            self.reference_publisher.publish(cdr.encode_reference_columns(references))
            self.reference_messages += 1
        ids = self.network.radar_ids
        for k, part in ax.split_by_radar(batch):
            stamps = cdr.seconds_to_ns(part.time)
            self.publisher.publish(cdr.encode_plot_array(stamps, np.full(len(part), ids[k]), part.target,
                                                         part.range, part.azimuth, header_stamp_ns=int(stamps.max())))
            self.per_radar[k] += len(part)
            self.messages += 1

    # -- health -----------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        counts = Counter(self.pipeline.counts)
        counts.update(self.read_counts)
        skipped = ax.skipped(counts)
        age = None if self._last_data is None else time.monotonic() - self._last_data
        silent = age is None or age > STALE_AFTER
        if silent:
            level, message = DiagnosticStatus.WARN, ("waiting for data" if age is None
                                                     else f"no data for {age:.0f} s; waiting")
        else:
            level = DiagnosticStatus.OK
            message = f"{counts['plots']} plots from {counts['cat048_records']} CAT048 records"
            if self.references is not None:
                ref = self.references.counts
                message += f", {ref['references']} reports from {ref['cat021_records']} CAT021 records"
        values = {"datagrams": counts["datagrams"], "cat048_records": counts["cat048_records"],
                  "cat034_blocks": counts["cat034_blocks"], "plots": counts["plots"],
                  "messages": self.messages, "skipped": sum(skipped.values()),
                  **{f"skipped.{k}": v for k, v in skipped.items()},
                  **{f"plots.{rid}": int(n) for rid, n in zip(self.network.radar_ids, self.per_radar)},
                  "last_data_age_s": "never" if age is None else f"{age:.1f}"}
        if self.references is not None:
            ref = self.references.counts
            values.update({"cat021_blocks": ref["cat021_blocks"], "cat021_records": ref["cat021_records"],
                           "references": ref["references"], "reference_messages": self.reference_messages,
                           **{f"skipped.cat021.{k}": v for k, v in c21.skipped(ref).items()}})
        self.diagnostics.publish(diagnostic_array(self, [diagnostic("asterix_bridge: feed", level, message, values)]))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def _range(lo, hi):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange

    return IntegerRange(from_value=lo, to_value=hi, step=1) if isinstance(lo, int) else \
        FloatingPointRange(from_value=lo, to_value=hi, step=0.0)


def _open_socket(address: str, port: int, group: str, interface: str) -> socket.socket:
    """Non-blocking UDP socket bound to (address, port), joined to group on interface if given."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
        sock.bind((address or "0.0.0.0", int(port)))
        if group:
            mreq = struct.pack("=4s4s", socket.inet_aton(group), socket.inet_aton(interface or "0.0.0.0"))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    except OSError as exc:
        sock.close()
        raise ValueError(f"cannot listen on {group or address}:{port}: {exc.strerror or exc}") from None
    sock.setblocking(False)
    return sock


def main(args: list[str] | None = None) -> int:
    return spin_node(AsterixBridge, args)


if __name__ == "__main__":
    raise SystemExit(main())
