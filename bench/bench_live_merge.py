"""Benchmark: bias_estimator fed one topic per radar with small messages (issue 10).

Traffic: simulated (core.simulator, config/novosibirsk.yaml, --targets aircraft), each radar's
time-ordered plots cut into messages of exactly N plots (1, 4 or 100) on /bench/<radar>, the
four topics interleaved by each message's newest plot, published from this process as raw CDR
with the node's input QoS (reliable, keep_all; a refused publish() is retried, as `radar-bias
replay` does: that is the back-pressure of an overloaded node).

1. Rate steps, a fresh node each: target plot rate (or "fast": unpaced) → achieved plot and
   message rates (wall time of publishing, back-pressure included), plots the node counted
   (diagnostics received_plots; loss = published − counted; lost = rmw message-lost events),
   late and out_of_order plots, node CPU share, and the drain time after the last message.
   The "fast" rows give the message-rate ceiling. Targets: no loss and no out_of_order at
   ≥ 20 000 plots/s with 4-plot messages and ≥ 50 000 plots/s with 100-plot messages.
2. Latency at real-time rate: the first --warm-seconds of plot time fast (so segments are
   under way), then ×1 for --realtime-seconds of wall time. An in-process MergedEstimator fed
   the same messages with their planned arrival times tells which message closes segments and
   the count after it; latency = receipt of the first bias_estimate with that count − the
   publication of that message. Target: p99 < 200 ms.

Run: .venv/bin/python bench/bench_live_merge.py [--steps 4:5000,4:20000,4:fast,...] [--targets 600]
DDS on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_DOMAIN_ID=18 (--domain).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_estimator_node import CONFIG, NS, START, TRUE_BIAS, cpu_seconds, pct, start_node  # noqa: E402

DEFAULT_STEPS = ("1:2000,1:5000,1:10000,1:fast,4:5000,4:10000,4:20000,4:40000,4:fast,"
                 "100:20000,100:50000,100:100000,100:fast")


@dataclass
class Traffic:
    topic: np.ndarray      # (n,) topic index per message
    messages: list         # CDR bytes
    plots: np.ndarray      # (n,) plots per message
    newest_ns: np.ndarray  # (n,) newest plot stamp per message [ns]


def make_traffic(per_message: int, plot_seconds: float, targets: int, seed: int) -> Traffic:
    """The first plot_seconds of simulated traffic, each radar's plots in messages of per_message."""
    from radar_bias_ros.core.simulator import Scenario, Simulator
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.config import load_network

    net = load_network(CONFIG)
    ids = np.asarray(net.radar_ids)
    sim = Simulator(Scenario(net, TRUE_BIAS, n_targets=targets, duration=0.0, seed=seed, t0=START))
    rows = []
    carry = {k: None for k in range(len(net))}
    for plots, _ in sim.chunks(chunk_duration=30.0, until=plot_seconds):
        for k in range(len(net)):
            mine = plots[np.flatnonzero(plots.radar == k)]
            if carry[k] is not None:
                from radar_bias_ros.core.plots import PlotBatch
                mine = PlotBatch.concatenate([carry[k], mine])
            whole = len(mine) // per_message * per_message
            carry[k] = mine[whole:]
            for a in range(0, whole, per_message):
                b = mine[a:a + per_message]
                stamps = cdr.seconds_to_ns(b.time)
                rows.append((int(stamps.max()), k, cdr.encode_plot_array(
                    stamps, np.full(len(b), ids[k]), b.target, b.range, b.azimuth), len(b)))
    rows.sort(key=lambda r: (r[0], r[1]))
    return Traffic(np.array([r[1] for r in rows]), [r[2] for r in rows], np.array([r[3] for r in rows]),
                   np.array([r[0] for r in rows], dtype=np.int64))


class Bench:
    """This process's ROS side: four raw publishers, bias_estimate and /diagnostics."""

    def __init__(self, radar_ids: list[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray
        from radar_bias_ros.nodes.common import DIAGNOSTICS_QOS, LATCHED_QOS, PLOT_INPUT_QOS

        self.node = Node("bench_live_merge")
        self.topics = [f"/bench/{r}" for r in radar_ids]
        self.pubs = [self.node.create_publisher(RadarPlotArray, t, PLOT_INPUT_QOS) for t in self.topics]
        self.estimates: list = []   # (receipt [s], segment_count)
        self.diag: dict = {}
        self.node.create_subscription(BiasEstimate, "/bias_estimate",
                                      lambda m: self.estimates.append((time.perf_counter(), m.segment_count)),
                                      LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAGNOSTICS_QOS)

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            self.diag[s.name] = {kv.key: kv.value for kv in s.values}

    def spin(self, timeout: float) -> None:
        import rclpy
        rclpy.spin_once(self.node, timeout_sec=timeout)

    def wait(self, cond, timeout: float, proc) -> bool:
        end = time.perf_counter() + timeout
        while time.perf_counter() < end:
            self.spin(0.02)
            if cond():
                return True
            if not proc.alive():
                raise SystemExit(f"bias_estimator exited:\n{proc.output()[-3000:]}")
        return False

    def received(self) -> int:
        return int(self.diag.get("bias_estimator: input", {}).get("received_plots", 0))

    def publish(self, traffic: Traffic, lo: int, hi: int, rate: float, t0: float, sent: np.ndarray,
                plots_before: int = 0) -> None:
        """Messages lo..hi-1, message i due at t0 + (plots before i)/rate (rate inf: at once)."""
        from radar_bias_ros.commands.replay import _publish

        cum = plots_before + np.concatenate([[0], np.cumsum(traffic.plots[lo:hi - 1])]) if hi > lo else []
        for j, i in enumerate(range(lo, hi)):
            if math.isfinite(rate):
                while (ahead := t0 + cum[j] / rate - time.perf_counter()) > 0:
                    self.spin(min(ahead, 0.002))
            _publish(self.pubs[traffic.topic[i]], traffic.messages[i])
            sent[i] = time.perf_counter()
            if j % 500 == 0:
                self.spin(0.0)


def ready(bench: Bench, proc) -> None:
    bench.estimates.clear()
    bench.diag.clear()
    ok = bench.wait(lambda: all(p.get_subscription_count() >= 1 for p in bench.pubs) and bench.estimates
                    and "bias_estimator: input" in bench.diag, 30.0, proc)
    if not ok:
        raise SystemExit(f"bias_estimator did not come up:\n{proc.output()[-3000:]}")
    time.sleep(0.3)


def rate_step(bench: Bench, traffic: Traffic, rate: float, seconds: float) -> dict:
    n = len(traffic.messages)
    if math.isfinite(rate):
        n = int(np.searchsorted(np.cumsum(traffic.plots), rate * seconds)) or n
    total = int(traffic.plots[:n].sum())
    proc = start_node({"plot_topics": bench.topics})
    try:
        ready(bench, proc)
        sent = np.zeros(n)
        cpu0, t0 = cpu_seconds(proc.proc.pid), time.perf_counter()
        bench.publish(traffic, 0, n, rate, t0, sent)
        wall = time.perf_counter() - t0
        cpu = (cpu_seconds(proc.proc.pid) - cpu0) / wall
        done = bench.wait(lambda: bench.received() >= total, 30.0 + wall, proc)
        drain = time.perf_counter() - sent[-1] if done else math.nan
        bench.wait(lambda: False, 1.2, proc)
        d, p = bench.diag["bias_estimator: input"], bench.diag["bias_estimator: plots"]
        return {"rate": rate, "messages": n, "plots": total, "wall": wall, "received": bench.received(),
                "lost": int(d["lost_messages"]), "late": int(d["late_plots"]),
                "ooo": int(p.get("rejected.out_of_order", 0)), "held": int(d["held_plots"]), "cpu": cpu,
                "drain": drain}
    finally:
        proc.stop()


def reference_counts(traffic: Traffic, n: int, arrival: np.ndarray, topics: list[str]) -> np.ndarray:
    """segment_count after each message, from an in-process MergedEstimator (the node's path)."""
    from radar_bias_ros.commands.estimate import estimator_settings
    from radar_bias_ros.core.merge import MergedEstimator
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    est = MergedEstimator(cfg.network, estimator_settings(cfg.parameters))
    out = np.empty(n, np.int64)
    for i in range(n):
        c = cdr.decode_plot_array(traffic.messages[i])
        est.add_columns(c.time, c.radar_id, c.target_id, c.range, c.azimuth, arrival=float(arrival[i]),
                        source=topics[traffic.topic[i]], stamp=c.header_stamp_ns * 1e-9)
        out[i] = est.core.segment_count
    return out


def realtime_latency(bench: Bench, traffic: Traffic, warm: float, seconds: float, warm_rate: float) -> dict:
    """Warm-up fast, then ×1; latency of each segment-closing message in the ×1 part."""
    t_plot = (traffic.newest_ns - START * NS) / NS
    k_warm = int(np.searchsorted(t_plot, warm))
    k_end = int(np.searchsorted(t_plot, warm + seconds))
    warm_wall = traffic.plots[:k_warm].sum() / warm_rate
    # planned arrival: warm-up at warm_rate, then plot time − warm after the warm-up
    arrival = np.concatenate([np.cumsum(np.r_[0, traffic.plots[:k_warm - 1]]) / warm_rate,
                              warm_wall + (t_plot[k_warm:k_end] - t_plot[k_warm])])
    counts = reference_counts(traffic, k_end, arrival, bench.topics)
    proc = start_node({"plot_topics": bench.topics})
    try:
        ready(bench, proc)
        sent = np.zeros(k_end)
        t0 = time.perf_counter()
        bench.publish(traffic, 0, k_warm, warm_rate, t0, sent)
        t1 = t0 + warm_wall
        for i in range(k_warm, k_end):  # ×1: message i at its plot time after the warm-up
            while (ahead := t1 + (t_plot[i] - t_plot[k_warm]) - time.perf_counter()) > 0:
                bench.spin(min(ahead, 0.002))
            from radar_bias_ros.commands.replay import _publish
            _publish(bench.pubs[traffic.topic[i]], traffic.messages[i])
            sent[i] = time.perf_counter()
        bench.wait(lambda: False, 1.5, proc)
    finally:
        proc.stop()
    closing = k_warm + np.flatnonzero(np.diff(counts[k_warm - 1:k_end]) > 0)
    est_t = np.array([e[0] for e in bench.estimates])
    reached = np.maximum.accumulate(np.array([e[1] for e in bench.estimates]))
    idx = np.searchsorted(reached, counts[closing], side="left")
    ok = idx < len(est_t)
    lat = est_t[idx[ok]] - sent[closing[ok]]
    return {"closes": len(closing), "matched": int(ok.sum()), "latency": lat,
            "plot_rate": traffic.plots[k_warm:k_end].sum() / seconds}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", default=DEFAULT_STEPS, help="N:RATE,... (plots per message : plots/s or 'fast')")
    ap.add_argument("--step-seconds", type=float, default=8.0, help="wall seconds of traffic per paced step")
    ap.add_argument("--targets", type=int, default=600)
    ap.add_argument("--plot-seconds", type=float, default=1500.0, help="plot time simulated per message size")
    ap.add_argument("--warm-seconds", type=float, default=420.0)
    ap.add_argument("--realtime-seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--domain", default="18")
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = args.domain
    from radar_bias_ros.io.config import load_network

    import rclpy
    rclpy.init()
    bench = Bench(load_network(CONFIG).radar_ids)
    steps = [(int(a), math.inf if b == "fast" else float(b)) for a, b in (s.split(":") for s in args.steps.split(","))]
    traffic: dict[int, Traffic] = {}
    try:
        print(f"== rate steps: 4 topics, {args.targets} aircraft, fresh node each; loss = published − counted ==")
        print(f"{'plots/msg':>9} {'target':>8} {'achieved':>9} {'msgs/s':>8} {'published':>9} {'counted':>9} "
              f"{'loss':>5} {'lost':>5} {'late':>5} {'ooo':>5} {'held':>5} {'cpu':>5} {'drain_s':>7}")
        for n, rate in steps:
            if n not in traffic:
                traffic[n] = make_traffic(n, args.plot_seconds, args.targets, args.seed)
            r = rate_step(bench, traffic[n], rate, args.step_seconds)
            print(f"{n:9d} {('fast' if math.isinf(rate) else f'{rate:.0f}'):>8} {r['plots'] / r['wall']:9.0f} "
                  f"{r['messages'] / r['wall']:8.0f} {r['plots']:9d} {r['received']:9d} "
                  f"{r['plots'] - r['received']:5d} {r['lost']:5d} {r['late']:5d} {r['ooo']:5d} {r['held']:5d} "
                  f"{100 * r['cpu']:4.0f}% {r['drain']:7.2f}", flush=True)
        if args.realtime_seconds > 0:
            t4 = traffic.get(4) or make_traffic(4, args.plot_seconds, args.targets, args.seed)
            r = realtime_latency(bench, t4, args.warm_seconds, args.realtime_seconds, 20000.0)
            lat = r["latency"]
            print(f"\n== latency at real time (4-plot messages, {r['plot_rate']:.0f} plots/s, "
                  f"{args.realtime_seconds:.0f} s after a {args.warm_seconds:.0f} s warm-up) ==")
            print(f"segment-closing messages {r['closes']}, matched {r['matched']}; segment close → bias_estimate: "
                  f"p50 {pct(lat, 50):.1f} ms, p99 {pct(lat, 99):.1f} ms, max {pct(lat, 100):.1f} ms")
    finally:
        bench.node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
