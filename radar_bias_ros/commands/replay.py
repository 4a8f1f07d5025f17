"""`radar-bias replay BAG [--rate R | --fast]`: publish a log's plots on their topics, in order.

Every plot message of BAG (io.bag: RadarPlotArray and RadarPlot channels, log-time order, a
split bag as one stream; only the recorded topics named by --topics, if given) is published as
CDR bytes (publisher.publish(bytes), no message objects) on its recorded topic (after
--topic-prefix and --remap OLD:=NEW), reliable and keep_all (nodes.common.PLOT_INPUT_QOS, the
QoS bias_estimator subscribes with). So bias_estimator can be fed from a log and sees the same
messages as `radar-bias estimate`, each topic in its recorded order.

--fast is safe: a keep_all writer cannot overwrite a message its reader has not acknowledged;
when the node falls behind, the writer's history fills and publish() waits (the middleware
blocks, then times out; replay retries), so the log goes out as fast as the node takes it.
Reference reports (ReferencePlotArray / ReferencePlot channels: ADS-B) go out too, on their own
topics (nodes.common.PLOT_QOS), in log order among the plots.

Pacing: message i goes out at wall time  t_0 + (log_i − log_0) / rate  (--rate, default 1), or
at once with --fast; in both cases never faster than --max-plot-rate plots per wall second
(cumulative: plots sent before i / max rate). Publishing starts once every topic has
--wait-subscribers subscribers (within --wait-timeout), and ends after all messages are
acknowledged.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from pathlib import Path

from ..io.names import check_topic

HELP = "publish the plots of a bag on their topics at a chosen rate (feeds a live bias_estimator)"
NODE_NAME = "radar_bias_replay"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="rosbag2 directory (split or not) or a bare .mcap")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="log seconds per wall second [default 1]")
    speed.add_argument("--fast", action="store_true", help="as fast as --max-plot-rate allows")
    p.add_argument("--max-plot-rate", type=float, default=50_000.0,
                   help="cap on plots published per wall second [default 50000]")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                   help="publish only these recorded topics [default: every plot topic]")
    p.add_argument("--topic-prefix", default="", help="prepended to every recorded topic (e.g. /replay)")
    p.add_argument("--remap", action="append", default=[], metavar="OLD:=NEW",
                   help="publish recorded topic OLD on NEW (repeatable; applied before --topic-prefix)")
    p.add_argument("--no-references", action="store_true",
                   help="leave the log's reference channels (ReferencePlotArray: ADS-B) out")
    p.add_argument("--wait-subscribers", type=int, default=1,
                   help="subscribers each topic needs before publishing starts [default 1; 0: none]")
    p.add_argument("--wait-timeout", type=float, default=10.0, help="longest wait for them [s, default 10]")
    p.add_argument("--ack-timeout", type=float, default=10.0,
                   help="longest wait at the end for subscribers to acknowledge [s, default 10]")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def topic_map(remaps: list[str], prefix: str):
    """Recorded topic → published topic: --remap OLD:=NEW first, then --topic-prefix."""
    table = {}
    for r in remaps:
        old, sep, new = r.partition(":=")
        if not sep or not old or not new:
            raise ValueError(f"--remap: expected OLD:=NEW, got {r!r}")
        table[old] = new
    prefix = prefix.rstrip("/")
    if prefix and not prefix.startswith("/"):
        raise ValueError(f"--topic-prefix must start with '/', got {prefix!r}")

    def name(topic: str) -> str:
        t = table.get(topic, table.get(topic.lstrip("/"), topic))
        return check_topic(prefix + (t if t.startswith("/") else "/" + t) if prefix else t,
                           f"replay of {topic[:60]}")
    return name


MIN_RATE = 1e-3  # slower than this a replay would sleep for years (and time.sleep overflows)


class Pacer:
    """Wall-clock schedule: message with log time L [ns] after n plots goes out at
    start + max((L − L0)/rate, n / max_plot_rate) [s]; rate = inf means --fast."""

    def __init__(self, rate: float, max_plot_rate: float) -> None:
        if not (rate >= MIN_RATE):
            raise ValueError(f"--rate must be at least {MIN_RATE:g} (log seconds per wall second), got {rate:g}")
        if not (max_plot_rate > 0):
            raise ValueError(f"--max-plot-rate must be positive, got {max_plot_rate}")
        self.rate, self.max_plot_rate = rate, max_plot_rate
        self.start: float | None = None
        self.log0: int | None = None

    def wait(self, log_time_ns: int, plots_before: int) -> None:
        now = time.monotonic()
        if self.start is None:
            self.start, self.log0 = now, log_time_ns
        due = plots_before / self.max_plot_rate
        if math.isfinite(self.rate):
            due = max(due, (log_time_ns - self.log0) * 1e-9 / self.rate)
        delay = self.start + due - now
        if delay > 0:
            time.sleep(delay)


def _wait_subscribers(publishers: dict, n: int, timeout: float) -> None:
    from ..cli import UserError

    deadline = time.monotonic() + timeout
    while True:
        short = [t for t, p in publishers.items() if p.get_subscription_count() < n]
        if not short:
            return
        if time.monotonic() > deadline:
            raise UserError(f"no {n} subscriber(s) on {', '.join(short)} after {timeout:g} s "
                            f"(start the consumer first, or give --wait-subscribers 0)")
        time.sleep(0.02)


def _publish(pub, data: bytes, timeout: float = 60.0) -> None:
    """publish(), retried while the middleware refuses it because the writer's keep_all history
    is full of messages a slow reader has not acknowledged yet (that is the back-pressure)."""
    from rclpy._rclpy_pybind11 import RCLError

    deadline = time.monotonic() + timeout
    while True:
        try:
            pub.publish(data)
            return
        except RCLError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.001)


def _plot_topics(reader, args: argparse.Namespace) -> tuple[dict[str, str], set[str] | None]:
    """({recorded plot topic: type name} to publish, the --topics asked for as absolute names or
    None); UserError naming a --topics entry the log does not have."""
    from ..io import cdr

    kinds = {c.topic: c.type_name for c in reader.channels() if c.type_name in (cdr.PLOT_ARRAY, cdr.PLOT)}
    if args.topics is None:
        return kinds, None
    wanted = {"/" + t.lstrip("/") for t in args.topics}
    missing = sorted(wanted - {"/" + t.lstrip("/") for t in kinds})
    if missing:
        from ..cli import UserError

        raise UserError(f"--topics: {', '.join(missing)} not in {args.bag} "
                        f"(plot topics: {', '.join(sorted(kinds))})")
    return {t: k for t, k in kinds.items() if "/" + t.lstrip("/") in wanted}, wanted


class _ReferenceFeed:
    """The log's reference reports, published among the plots in log order (publishers:
    {recorded topic: publisher}; none: nothing is read)."""

    def __init__(self, reader, publishers: dict) -> None:
        self.publishers = publishers
        self._reports = reader.reference_messages()
        self._pending = next(self._reports, None) if publishers else None
        self.messages = 0

    def publish_until(self, log_time_ns: int | None, pacer: Pacer, plots: int) -> None:
        """Publish every report logged at or before log_time_ns (all that are left when None)."""
        from ..io import cdr

        while self._pending is not None and (log_time_ns is None or self._pending[1] <= log_time_ns):
            topic, log_time, reports = self._pending
            pacer.wait(log_time, plots)
            self.publishers[topic].publish(cdr.encode_reference_columns(reports))
            self.messages += 1
            self._pending = next(self._reports, None)


def _plot_cdr(kind: str, c) -> bytes:
    """The CDR of a decoded plot message as it was logged (RadarPlot or RadarPlotArray)."""
    from ..io import cdr

    if kind == cdr.PLOT:
        return cdr.encode_plot(int(c.stamp_ns[0]), str(c.radar_id[0]), str(c.target_id[0]),
                               float(c.range[0]), float(c.azimuth[0]), str(c.frame_id[0]))
    return cdr.encode_plot_columns(c)


def replay(args: argparse.Namespace, node) -> dict:
    """Publish the bag's plots through `node`; returns the counts and the achieved rates."""
    from ..io import cdr
    from ..io.bag import BagWarning, open_bag
    from ..io.progress import Progress
    from ..nodes.common import PLOT_INPUT_QOS, PLOT_QOS
    from radar_bias_msgs.msg import RadarPlot, RadarPlotArray, ReferencePlotArray

    reader = open_bag(args.bag)
    name = topic_map(args.remap, args.topic_prefix)
    kinds, wanted = _plot_topics(reader, args)
    publishers = {t: node.create_publisher(RadarPlotArray if k == cdr.PLOT_ARRAY else RadarPlot, name(t),
                                           PLOT_INPUT_QOS) for t, k in kinds.items()}
    ref_topics = [] if getattr(args, "no_references", False) else \
        sorted({c.topic for c in reader.channels() if c.type_name in (cdr.REFERENCE_ARRAY, cdr.REFERENCE)})
    references = _ReferenceFeed(reader, {t: node.create_publisher(ReferencePlotArray, name(t), PLOT_QOS)
                                         for t in ref_topics})
    if args.wait_subscribers > 0:
        _wait_subscribers({name(t): p for t, p in {**publishers, **references.publishers}.items()},
                          args.wait_subscribers, args.wait_timeout)
    pacer = Pacer(math.inf if args.fast else args.rate, args.max_plot_rate)
    meter = Progress("plots sent") if not args.quiet else None
    sent = _Sent()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagWarning)
        for m in reader.plot_messages():
            if wanted is not None and "/" + m.topic.lstrip("/") not in wanted:
                continue
            pub = publishers.get(m.topic)
            if pub is None:  # a plot channel missing from the summary of a damaged file
                kind = RadarPlotArray if len(m.plots) != 1 or kinds.get(m.topic) != cdr.PLOT else RadarPlot
                pub = publishers[m.topic] = node.create_publisher(kind, name(m.topic), PLOT_QOS)
                kinds.setdefault(m.topic, cdr.PLOT_ARRAY)
            references.publish_until(m.log_time_ns, pacer, sent.plots)  # reports due before this message
            pacer.wait(m.log_time_ns, sent.plots)
            _publish(pub, _plot_cdr(kinds[m.topic], m.plots))
            sent.add(m.log_time_ns, len(m.plots))
            if meter:
                meter.update(len(m.plots))
    references.publish_until(None, pacer, sent.plots)
    if meter:
        meter.close()
    return _summary(args, pacer, reader, name, publishers, references, sent)


class _Sent:
    """Plot messages and plots published, and the log times of the first and the last."""

    def __init__(self) -> None:
        self.messages = self.plots = 0
        self.first_log = self.last_log = None

    def add(self, log_time_ns: int, plots: int) -> None:
        self.messages += 1
        self.plots += plots
        self.first_log = log_time_ns if self.first_log is None else self.first_log
        self.last_log = log_time_ns


def _summary(args, pacer: Pacer, reader, name, publishers: dict, references: _ReferenceFeed, sent: _Sent) -> dict:
    """The replay's counts and achieved rates, once every subscriber has acknowledged (topics
    not acknowledged within --ack-timeout are listed)."""
    from rclpy.duration import Duration

    elapsed = time.monotonic() - pacer.start if pacer.start is not None else 0.0
    unacked = [name(t) for t, p in {**publishers, **references.publishers}.items()
               if args.wait_subscribers > 0 and not p.wait_for_all_acked(Duration(seconds=args.ack_timeout))]
    span = (sent.last_log - sent.first_log) * 1e-9 if sent.messages else 0.0
    return {"messages": sent.messages, "plots": sent.plots, "elapsed_s": elapsed, "log_span_s": span,
            "plot_rate": sent.plots / elapsed if elapsed > 0 else math.inf,
            "speed": span / elapsed if elapsed > 0 else math.inf, "warnings": list(reader.warnings),
            "topics": sorted(name(t) for t in publishers), "unacknowledged": unacked,
            "reference_messages": references.messages}


MAX_WAIT = 86400.0  # [s]


def check_arguments(args: argparse.Namespace) -> None:
    """Every number refused at once, before any wait (a NaN timeout would wait forever)."""
    Pacer(math.inf if args.fast else args.rate, args.max_plot_rate)
    if not 0 <= args.wait_subscribers <= 1000:
        raise ValueError(f"--wait-subscribers must be in [0, 1000], got {args.wait_subscribers}")
    for name in ("wait_timeout", "ack_timeout"):
        value = getattr(args, name)
        if not 0 <= value <= MAX_WAIT:  # NaN fails too
            raise ValueError(f"--{name.replace('_', '-')} must be in [0, {MAX_WAIT:g}] s, got {value}")


def run(args: argparse.Namespace) -> int:
    import sys

    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    check_arguments(args)
    context = rclpy.Context()
    rclpy.init(args=["radar-bias"], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = Node(NODE_NAME, context=context)
        out = replay(args, node)
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
    for w in out["warnings"]:
        print(f"radar-bias replay: warning: {w}", file=sys.stderr)
    if out["unacknowledged"]:
        print(f"radar-bias replay: warning: not every message was acknowledged on "
              f"{', '.join(out['unacknowledged'])} within {args.ack_timeout:g} s", file=sys.stderr)
    print(f"sent {out['messages']} messages, {out['plots']} plots on {', '.join(out['topics'])} in "
          f"{out['elapsed_s']:.2f} s: {out['plot_rate']:,.0f} plots/s, ×{out['speed']:.1f} log time")
    return 0
