"""`radar-bias record OUT_BAG [--topics T ...] [--duration S]`: estimates (and plots) into a bag.

Subscribes (raw CDR, no message objects) to --estimate-topic (BiasEstimate, latched QoS, so the
newest estimate arrives at once) and to the plot topics --topics (RadarPlotArray, plot QoS),
and writes every message into a rosbag2 bag (io.bag.BagWriter: metadata.yaml + mcap, ros2
profile), logged at its reception time (wall clock [ns]) as `ros2 bag record` does. Runs until
--duration wall seconds pass, --max-estimates estimates arrived, or Ctrl-C / SIGTERM; the bag
is always closed properly. `radar-bias estimate OUT_BAG` reads the plots of such a bag back.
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
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")


class _StopFlag:
    """Set by SIGINT or SIGTERM: the spin loop ends at its next turn (≤ 0.1 s) and the bag is
    closed; never interrupts a write. Installed also when the shell started this process with
    SIGINT ignored, as it does for background jobs."""

    def __init__(self) -> None:
        self.set = False

    def __call__(self, signum, frame) -> None:
        self.set = True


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
    if not subs:
        raise ValueError("nothing to record (no --topics and no --estimate-topic)")
    estimate_topic = node.resolve_topic_name(args.estimate_topic) if args.estimate_topic else None
    deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
    while time.monotonic() < deadline and not (stop and stop.set):
        executor.spin_once(timeout_sec=min(0.1, max(deadline - time.monotonic(), 0.0)))
        if args.max_estimates and estimate_topic and counts[estimate_topic] >= args.max_estimates:
            break
    return counts


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from ..io.bag import BagWriter
    from ..io.names import check_topic

    for t in [*args.topics, *args.reference_topics, args.estimate_topic]:
        check_topic(t, "record")

    if not (math.isfinite(args.duration) and args.duration >= 0):
        raise ValueError(f"--duration must be a non-negative number of seconds, got {args.duration}")
    writer = BagWriter(args.out, overwrite=args.overwrite, custom_data={"source": "radar-bias record"})
    context = rclpy.Context()
    rclpy.init(args=["radar-bias"], context=context, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopFlag()
    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = Node(NODE_NAME, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        record(args, node, executor, writer, stop)
        executor.shutdown()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
        writer.close()
    topics = writer.metadata()["rosbag2_bagfile_information"]["topics_with_message_count"]
    summary = ", ".join(f"{t['topic_metadata']['name']} {t['message_count']}" for t in topics) or "nothing"
    print(f"recorded to {args.out}: {summary} messages", file=sys.stdout)
    return 0
