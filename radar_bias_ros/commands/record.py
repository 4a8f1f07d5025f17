"""`radar-bias record OUT_BAG [--topics T ...] [--duration S]`: estimates (and plots) into a bag.

Subscribes (raw CDR, no message objects) to --estimate-topic (BiasEstimate, latched QoS, so the
newest estimate arrives at once) and to the plot topics --topics (RadarPlotArray, plot QoS),
and writes every message into a rosbag2 bag (io.bag.BagWriter: metadata.yaml + mcap, ros2
profile), logged at its reception time (wall clock [ns]) as `ros2 bag record` does. Runs until
--duration wall seconds pass, --max-estimates estimates arrived, or Ctrl-C / SIGTERM (a clean
stop: exit 0). `radar-bias estimate OUT_BAG` reads the plots of such a bag back.

A recording that fails part-way (a write error such as a full disk, a DDS error, SIGHUP when
the terminal goes away) keeps what it recorded: the bag is closed as a valid bag holding the
messages up to the failure (BagWriter.keep; after a write error the chunk being written is
lost, ≤ 1 MiB of messages) and one line on stderr says why it stopped and how many messages
the bag holds; exit 2 (129 for SIGHUP). Only a recording that holds no message leaves nothing.
The bag is built beside OUT and moved there at the end, so with --overwrite an existing bag is
replaced only at the end: by a recording stopped cleanly, or by a failed one that holds at least
one message.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from pathlib import Path

HELP = "record bias_estimate (and plot topics) from the ROS graph into a bag"
NODE_NAME = "radar_bias_record"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, help="bag directory to create")
    p.add_argument("--topics", nargs="*", default=["radar_plots"],
                   help="RadarPlotArray topics to record [default radar_plots]; none: --topics with no name")
    p.add_argument("--reference-topics", nargs="*", default=[],
                   help="ReferencePlotArray topics to record (ADS-B, e.g. adsb/plots) [default none]")
    p.add_argument("--estimate-topic", default="bias_estimate",
                   help="BiasEstimate topic [default bias_estimate]; '' to skip")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many wall seconds [0: never]")
    p.add_argument("--max-estimates", type=int, default=0, help="stop after this many estimates [0: never]")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing bag directory (only a bag: metadata.yaml and *.mcap) when this "
                        "recording ends: on a clean stop, or on a failure once it holds a message (one that "
                        "fails before any message leaves the old bag as it was)")
    p.epilog = ("Ctrl-C or SIGTERM stop the recording cleanly (exit 0). A recording that fails part-way "
                "(write error, full disk, DDS error, SIGHUP) keeps the messages recorded up to the "
                "failure as a valid bag, says so on stderr and exits 2 (SIGHUP: 129).")


class _StopFlag:
    """Set by SIGINT, SIGTERM (a clean stop) or SIGHUP (the terminal went away: a failure, the bag
    kept all the same): the spin loop ends at its next turn (≤ 0.1 s) and the bag is closed;
    never interrupts a write. Installed also when the shell started this process with SIGINT
    ignored, as it does for background jobs; not for SIGHUP under nohup (ignored: it goes on)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.set = False
        self.signum: int | None = None

    def __call__(self, signum, frame) -> None:
        self.set = True
        self.signum = self.signum or signum

    @property
    def failed(self) -> bool:
        return self.signum == signal.SIGHUP


def record(args: argparse.Namespace, node, executor, writer, stop: _StopFlag | None = None) -> dict:
    """Subscribe, spin and write until a stop condition; returns messages per topic."""
    from ..io import cdr
    from ..nodes.common import LATCHED_QOS, PLOT_QOS
    from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray, ReferencePlotArray

    counts: dict[str, int] = {}

    def subscribe(msg_type, topic: str, type_name: str, qos):
        resolved = node.resolve_topic_name(topic)
        writer.add_topic(resolved, type_name)
        counts[resolved] = 0

        def on_message(data: bytes) -> None:
            writer.write(resolved, time.time_ns(), data)
            counts[resolved] += 1
        return node.create_subscription(msg_type, topic, on_message, qos, raw=True)

    subs = []
    if args.estimate_topic:
        subs.append(subscribe(BiasEstimate, args.estimate_topic, cdr.BIAS_ESTIMATE, LATCHED_QOS))
    for t in args.topics or []:
        subs.append(subscribe(RadarPlotArray, t, cdr.PLOT_ARRAY, PLOT_QOS))
    for t in args.reference_topics or []:
        subs.append(subscribe(ReferencePlotArray, t, cdr.REFERENCE_ARRAY, PLOT_QOS))
    estimate_topic = node.resolve_topic_name(args.estimate_topic) if args.estimate_topic else None
    deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
    while time.monotonic() < deadline and not (stop and stop.set):
        executor.spin_once(timeout_sec=min(0.1, max(deadline - time.monotonic(), 0.0)))
        if args.max_estimates and estimate_topic and counts[estimate_topic] >= args.max_estimates:
            break
    return counts


def _check(args: argparse.Namespace) -> None:
    """ValueError (one line) for arguments that cannot record anything, before a bag is made."""
    from ..io.names import check_topic

    for t in [*args.topics, *args.reference_topics, *([args.estimate_topic] if args.estimate_topic else [])]:
        check_topic(t, "record")
    if not (args.topics or args.reference_topics or args.estimate_topic):
        raise ValueError("nothing to record (no --topics and no --estimate-topic)")
    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise ValueError(f"--duration must be a non-negative number of seconds, got {args.duration}")
    if args.max_estimates < 0:
        raise ValueError(f"--max-estimates must be >= 0 (0: no limit), got {args.max_estimates}")


def _summary(writer) -> str:
    """'/radar_plots 120, /bias_estimate 3' (messages per topic in the bag)."""
    topics = writer.metadata()["rosbag2_bagfile_information"]["topics_with_message_count"]
    return ", ".join(f"{t['topic_metadata']['name']} {t['message_count']}" for t in topics) or "nothing"


def _reason(failure: BaseException | None) -> str:
    if failure is None:
        return "stopped by SIGHUP (the terminal went away)"
    if isinstance(failure, KeyboardInterrupt):
        return "interrupted"
    text = " ".join(str(failure).split())[:300] or type(failure).__name__
    return text if isinstance(failure, (OSError, ValueError)) else f"{type(failure).__name__}: {text}"


def _finish(args: argparse.Namespace, writer, failure: BaseException | None, stop: _StopFlag) -> int:
    """Close the bag keeping what was recorded, whatever failed (BagWriter.keep); a clean stop
    prints the summary, a failure one line on stderr saying why and what the bag holds. Returns
    the exit status."""
    from ..io.bag import BagError

    clean = failure is None and not stop.failed
    existed = args.out.exists()
    old_bag = writer.replaces  # before keep(), which may replace it
    try:
        kept = writer.keep(keep_empty=clean)  # a clean stop with nothing received: an empty bag
    except BagError as exc:  # it could not be finished: the message names where the data is
        kept, outcome = None, str(exc)
        failure = failure or writer.error or exc
    failure = failure or writer.error  # a clean stop whose last write (close) failed failed too
    if failure is None and not stop.failed:
        if kept == 0 and old_bag:  # an old bag is replaced only by one that holds messages
            print(f"recorded nothing: {args.out} is left as it was (no message received)", file=sys.stdout)
            return 0
        print(f"recorded to {args.out}: {_summary(writer)} messages", file=sys.stdout)
        return 0
    if kept:
        lost = writer.received - kept
        outcome = (f"{args.out} holds the {kept} messages recorded up to the failure ({_summary(writer)})"
                   + (f"; the last {lost} received were lost with the chunk being written" if lost else ""))
    elif kept == 0:
        outcome = ("nothing was recorded" if not writer.received else
                   f"none of the {writer.received} messages received reached the file") + ", no bag written" + (
            f" ({args.out} is left as it was)" if existed else "")
    said = outcome if kept is None and failure is not None and str(failure) == outcome else \
        f"{_reason(failure)}; {outcome}"
    print(f"radar-bias record: error: {said}", file=sys.stderr)
    if isinstance(failure, KeyboardInterrupt):
        return 130
    return 128 + signal.SIGHUP if failure is None else 2


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from ..io.bag import BagWriter

    _check(args)
    context = rclpy.Context()
    rclpy.init(args=["radar-bias"], context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        writer = BagWriter(args.out, overwrite=args.overwrite, custom_data={"source": "radar-bias record"})
    except BaseException:
        context.try_shutdown()
        raise
    stop = _StopFlag()
    # SIGHUP ignored (nohup): the recording is meant to outlive the terminal, so it stays ignored
    old = {sig: signal.signal(sig, stop) for sig in stop.SIGNALS
           if sig != signal.SIGHUP or signal.getsignal(sig) is not signal.SIG_IGN}
    failure: BaseException | None = None
    try:
        try:
            node = None
            node = Node(NODE_NAME, context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            record(args, node, executor, writer, stop)
            executor.shutdown()
        finally:
            if node is not None:
                node.destroy_node()
            context.try_shutdown()
    except BaseException as exc:  # a write error, a DDS error, a bug: what was recorded is kept
        failure = exc
    try:
        return _finish(args, writer, failure, stop)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
