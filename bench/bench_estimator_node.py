"""Benchmark: the plot rate the live bias_estimator keeps up with, its estimate latency and its memory.

Starts `bias_estimator --ros-args --params-file config/novosibirsk.yaml` as a child process (a
fresh one per measurement) and publishes from this process pre-encoded RadarPlotArray CDR (raw,
PLOT_QOS) of ~100 plots each: simulated traffic of many aircraft (--targets, default 600;
sectors_per_scan = targets/75), simulated time running as fast as the plot rate asks.

Figures (targets of issue 3):
- rate steps (default 5k, 10k, 20k, 40k plots/s), each the same --step-plot-seconds of traffic
  (default 900 s of plot time: three max_duration periods, so the bursts of segments closing
  together are in it): plots delivered vs plots the node counted (accepted + rejected, from
  /diagnostics) = loss; the node's and this process's CPU share; the node's lag behind the feed
  (wall time from publishing a message to the first bias_estimate whose stamp covers it).
  Target: >= 20 000 plots/s with no loss. The reliable queues (keep_last 1000 arrays ≈ 100 000
  plots) hide a node that falls behind for a while, so "keeps up" also asks lag p99 < 1 s.
- latency after a segment closes: the same message sequence is fed to an in-process
  OnlineEstimator (the node's settings), which tells exactly which message closes segments and
  how many are in the window after it; latency = receipt of the first bias_estimate with that
  segment_count - publication of that message. Target: < 200 ms (at the rates kept up with);
  also shown without the first 600 s of plot time (the start-up burst: every aircraft's first
  run starts with the node and reaches max_duration at the same moment).
- memory: VmRSS of the node (/proc/PID/status) sampled every second over a long run
  (--memory-seconds, traffic simulated while publishing) at --memory-rate with window_length
  --memory-window; least-squares slope once the window has filled. Target: flat.
- --profile: runs the node under cProfile (python -m cProfile -o FILE -m radar_bias_ros.nodes.estimator)
  at --profile-rate and prints where its time goes.

Run: .venv/bin/python bench/bench_estimator_node.py [--rates 5000,10000,20000,40000]
     [--step-plot-seconds 900] [--memory-seconds 300] [--profile] [--state-file]
DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_DOMAIN_ID=17 (--domain).
"""

from __future__ import annotations

import argparse
import os
import pstats
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
START = 1.8e9
TRUE_BIAS = np.array([0.005236, -0.003491, 0.004363, -0.006109])
NS = 1_000_000_000


# --------------------------------------------------------------------------- traffic

@dataclass
class Traffic:
    """Pre-encoded RadarPlotArray CDR in publish order; per message its plot count and newest stamp [ns]."""

    messages: list[bytes]
    plots: np.ndarray
    newest_ns: np.ndarray


def stream(targets: int, seed: int):
    """Endless simulated traffic (core.simulator) of the configured network, as the radars send it:
    yields (RadarPlotArray CDR, plot count, newest stamp [ns]) per radar per scan sector."""
    from radar_bias_ros.core.simulator import Scenario, Simulator, scan_batches
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.config import load_network

    net = load_network(CONFIG)
    sectors = max(1, -(-targets // 75))   # arrays of ~100 plots (aircraft are not spread evenly in azimuth)
    sim = Simulator(Scenario(net, TRUE_BIAS, n_targets=targets, duration=0.0, seed=seed, t0=START))
    for plots, _ in sim.chunks(chunk_duration=30.0, until=None):
        for k, b in scan_batches(plots, net, sectors):
            stamps = cdr.seconds_to_ns(b.time)
            yield (cdr.encode_plot_array(stamps, np.full(len(b), net.radar_ids[k]), b.target, b.range, b.azimuth),
                   len(b), int(stamps.max()))


def make_traffic(plot_seconds: float, targets: int, seed: int) -> Traffic:
    """The first plot_seconds [s of plot time] of stream(), pre-encoded."""
    messages, counts, newest = [], [], []
    for raw, n, t in stream(targets, seed):
        if t > START * NS + plot_seconds * NS:
            break
        messages.append(raw)
        counts.append(n)
        newest.append(t)
    return Traffic(messages, np.array(counts), np.maximum.accumulate(np.array(newest, dtype=np.int64)))


def reference_segments(traffic: Traffic, n_messages: int) -> np.ndarray:
    """segment_count in the window after each of the first n_messages, from an in-process OnlineEstimator."""
    from radar_bias_ros.core.estimator import EstimatorSettings
    from radar_bias_ros.core.merge import MergedEstimator
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    est = MergedEstimator(cfg.network, EstimatorSettings.from_parameters(cfg.parameters))  # the node's path
    out = np.empty(n_messages, np.int64)
    for i, raw in enumerate(traffic.messages[:n_messages]):
        c = cdr.decode_plot_array(raw)
        est.add_columns(c.time, c.radar_id, c.target_id, c.range, c.azimuth, arrival=traffic.newest_ns[i] * 1e-9,
                        source="radar_plots", stamp=c.header_stamp_ns * 1e-9)
        out[i] = est.core.segment_count
    return out


# --------------------------------------------------------------------------- node process

def start_node(params: dict, profile: Path | None = None):
    """bias_estimator as a process; with profile, under cProfile writing to that file."""
    from radar_bias_ros.nodes.launch import NodeProcess

    command = ([sys.executable, "-m", "cProfile", "-o", str(profile), "-m", "radar_bias_ros.nodes.estimator"]
               if profile else None)
    return NodeProcess("bias_estimator", [CONFIG], params=params, command=command)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s] (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


# --------------------------------------------------------------------------- listener / publisher

@dataclass
class Listener:
    """The bench's ROS side: raw plot publisher, bias_estimate and /diagnostics subscriptions."""

    node: object
    publisher: object
    estimates: list = field(default_factory=list)   # (receipt wall time, stamp [ns], segment_count, plot_count)
    counters: list = field(default_factory=list)    # (receipt wall time, {key: int}) of "bias_estimator: plots"

    def spin(self, timeout: float) -> None:
        import rclpy
        rclpy.spin_once(self.node, timeout_sec=timeout)

    def received_plots(self) -> int:
        """Plots the node has counted: accepted + every plot rejection (not undecodable messages)."""
        if not self.counters:
            return 0
        c = self.counters[-1][1]
        return sum(v for k, v in c.items() if k == "accepted" or
                   (k.startswith("rejected.") and k != "rejected.undecodable_message"))


def make_listener() -> Listener:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray
    from radar_bias_ros.nodes.common import DIAGNOSTICS_QOS, LATCHED_QOS, PLOT_QOS

    node = Node("bench_estimator_node")
    lis = Listener(node, node.create_publisher(RadarPlotArray, "radar_plots", PLOT_QOS))

    def on_estimate(msg):
        lis.estimates.append((time.perf_counter(), msg.header.stamp.sec * NS + msg.header.stamp.nanosec,
                              msg.segment_count, msg.plot_count))

    def on_diagnostics(msg):
        for s in msg.status:
            if s.name == "bias_estimator: plots":
                lis.counters.append((time.perf_counter(), {kv.key: int(kv.value) for kv in s.values}))
    node.create_subscription(BiasEstimate, "bias_estimate", on_estimate, LATCHED_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    return lis


def wait(lis: Listener, cond, timeout: float, proc=None) -> bool:
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        lis.spin(0.02)
        if cond():
            return True
        if proc is not None and not proc.alive():
            raise SystemExit(f"bias_estimator exited:\n{proc.output()[-3000:]}")
    return False


def publish_paced(lis: Listener, traffic: Traffic, n_messages: int, rate: float, proc,
                  sample=None) -> np.ndarray:
    """Publish messages 0..n_messages-1 at `rate` plots per wall second; returns their publish times.

    Between publications the listener spins (estimates are timestamped on receipt);
    sample(t) is called about every 0.5 s (memory sampling).
    """
    sent = np.empty(n_messages)
    due = np.concatenate([[0.0], np.cumsum(traffic.plots[:n_messages - 1])]) / rate
    t0 = time.perf_counter()
    next_sample = t0
    for i in range(n_messages):
        while True:
            ahead = t0 + due[i] - time.perf_counter()
            if ahead <= 0:
                break
            lis.spin(min(ahead, 0.005))
        lis.publisher.publish(traffic.messages[i])
        sent[i] = time.perf_counter()
        if sample is not None and sent[i] >= next_sample:
            sample(sent[i])
            next_sample += 0.5
        if i % 200 == 0 and not proc.alive():
            raise SystemExit(f"bias_estimator exited:\n{proc.output()[-3000:]}")
    return sent


def ready(lis: Listener, proc) -> None:
    lis.estimates.clear()
    lis.counters.clear()
    if not wait(lis, lambda: lis.publisher.get_subscription_count() >= 1 and bool(lis.estimates)
                and bool(lis.counters), 30.0, proc):
        raise SystemExit(f"bias_estimator did not come up:\n{proc.output()[-3000:]}")
    time.sleep(0.3)


# --------------------------------------------------------------------------- measurements

@dataclass
class Step:
    rate: float
    published: int
    received: int
    cpu: float              # node CPU time / wall time of the publication
    own: float              # this process's CPU share (it shares the machine with the node)
    lag: np.ndarray         # [s] per received estimate: receipt - publication of the newest message it covers
    latency: np.ndarray     # [s] per segment-closing message
    drain: float            # [s] from the last publication until the node had counted every plot (1 Hz diagnostics)
    wall: float
    worst_at: float         # plot time [s from the start] of the message with the largest latency
    closing_at: np.ndarray  # plot time [s from the start] of each segment-closing message (as latency)


def lags(lis: Listener, traffic: Traffic, sent: np.ndarray, n: int) -> np.ndarray:
    """Receipt time of each estimate minus the publication time of the newest message it covers."""
    newest = traffic.newest_ns[:n]
    out, seen = [], set()
    for t, stamp, _, _ in lis.estimates:
        k = int(np.searchsorted(newest, stamp - 1000, side="left"))   # stamps round to the ns
        if k < n and abs(int(newest[k]) - stamp) <= 1000 and k not in seen:  # first estimate covering k
            seen.add(k)
            out.append(t - sent[k])
    return np.array(out)


def latencies(lis: Listener, sent: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each message that closes segments: first receipt of an estimate with that many segments - its publication."""
    n = len(sent)
    seg = segments[:n]
    closing = np.flatnonzero(np.diff(np.r_[0, seg]) > 0)
    est_t = np.array([e[0] for e in lis.estimates])
    est_n = np.array([e[2] for e in lis.estimates])
    if not len(est_t):
        return np.array([]), np.array([], np.int64)
    reached = np.maximum.accumulate(est_n)   # estimates arrive in order of publication
    idx = np.searchsorted(reached, seg[closing], side="left")
    ok = idx < len(est_t)
    return est_t[idx[ok]] - sent[closing[ok]], closing[ok]


def run_step(lis: Listener, traffic: Traffic, segments: np.ndarray, n: int, rate: float,
             params: dict, profile: Path | None = None) -> Step:
    """Publish the first n messages at `rate` plots/s into a fresh node and measure."""
    total = int(traffic.plots[:n].sum())
    proc = start_node(params, profile)
    try:
        ready(lis, proc)
        cpu0, own0, t0 = cpu_seconds(proc.proc.pid), time.process_time(), time.perf_counter()
        sent = publish_paced(lis, traffic, n, rate, proc)
        wall = time.perf_counter() - t0
        own = (time.process_time() - own0) / wall
        cpu = (cpu_seconds(proc.proc.pid) - cpu0) / wall
        done = wait(lis, lambda: lis.received_plots() >= total, 10.0 + wall, proc)
        drain = (lis.counters[-1][0] - sent[-1]) if done else float("nan")
        wait(lis, lambda: False, 1.2)   # one more periodic estimate
        lat, closing = latencies(lis, sent, segments)
        worst = (traffic.newest_ns[closing[np.argmax(lat)]] / NS - START) if len(lat) else float("nan")
        return Step(rate, total, lis.received_plots(), cpu, own, lags(lis, traffic, sent, n), lat, drain, wall, worst,
                    traffic.newest_ns[closing] / NS - START)
    finally:
        proc.stop()


def run_memory(lis: Listener, targets: int, seed: int, rate: float, seconds: float, window: float) -> dict:
    """A long run of freshly simulated traffic (generated while publishing) at `rate` plots/s;
    VmRSS of the node sampled every second, with the plot time and window size of its estimate."""
    proc = start_node({"window_length": float(window)})
    samples: list[tuple[float, float, int, float]] = []   # (wall [s], plot time [s], segments, RSS [MB])
    published = 0
    try:
        ready(lis, proc)
        t0 = time.perf_counter()
        next_sample = t0
        for raw, n, _ in stream(targets, seed):
            due = t0 + published / rate
            while (ahead := due - time.perf_counter()) > 0:
                lis.spin(min(ahead, 0.005))
            lis.publisher.publish(raw)
            published += n
            now = time.perf_counter()
            if now >= next_sample:
                last = lis.estimates[-1] if lis.estimates else (0.0, START * NS, 0, 0)
                samples.append((now - t0, max(last[1] / NS - START, 0.0), last[2], rss_mb(proc.proc.pid)))
                next_sample += 1.0
                if not proc.alive():
                    raise SystemExit(f"bias_estimator exited:\n{proc.output()[-3000:]}")
            if now - t0 >= seconds:
                break
        wait(lis, lambda: lis.received_plots() >= published, 60.0, proc)
        received = lis.received_plots()
    finally:
        proc.stop()
    s = np.array(samples)
    t, plot_time, rss = s[:, 0], s[:, 1], s[:, 3]
    full = plot_time >= window + 300.0 + 60.0   # the window has filled: the oldest segments expire from here on
    fit = np.polyfit(t[full], rss[full], 1)[0] * 60.0 if full.sum() >= 10 else float("nan")
    halves = np.array_split(rss[full], 2) if full.sum() >= 10 else [np.array([np.nan])] * 2
    return {"published": published, "received": received, "samples": s, "full": full, "slope": float(fit),
            "halves": (float(halves[0].mean()), float(halves[1].mean()))}


# --------------------------------------------------------------------------- report

def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) * 1e3 if len(a) else float("nan")


def print_step(s: Step, target_rate: float) -> None:
    loss = s.published - s.received
    print(f"{s.rate:8.0f} {s.published:9d} {s.received:9d} {loss:6d} {s.published / s.wall:9.0f} "
          f"{100 * s.cpu:5.0f}% {100 * s.own:5.0f}% {pct(s.lag, 50):7.1f} {pct(s.lag, 99):8.1f} {s.drain * 1e3:8.0f} "
          f"{pct(s.latency, 50):7.1f} {pct(s.latency, 95):7.1f} {pct(s.latency, 100):8.1f} {s.worst_at:6.0f} "
          f"{len(s.latency):6d}")


def print_profile(path: Path, top: int = 25) -> None:
    print(f"\n== where the node's time goes (cProfile, {path}) ==")
    st = pstats.Stats(str(path))
    st.sort_stats("cumulative").print_stats(r"radar_bias_ros|rclpy/executors|numpy/linalg", top)
    st.sort_stats("tottime").print_stats(top)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="5000,10000,20000,40000", help="plots per wall second, comma separated")
    ap.add_argument("--step-plot-seconds", type=float, default=900.0, help="plot time [s] published in each rate step")
    ap.add_argument("--targets", type=int, default=600, help="aircraft in the air (arrays of ~100 plots)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--memory-seconds", type=float, default=300.0, help="wall seconds of the memory run (0 = skip)")
    ap.add_argument("--memory-rate", type=float, default=20000.0, help="plots per wall second of the memory run")
    ap.add_argument("--memory-window", type=float, default=3600.0, help="window_length of the memory run [s]")
    ap.add_argument("--state-file", action="store_true", help="also run the target rate with a state_file")
    ap.add_argument("--profile", action="store_true", help="profile the node with cProfile at --profile-rate")
    ap.add_argument("--profile-rate", type=float, default=40000.0)
    ap.add_argument("--domain", default="17", help="ROS_DOMAIN_ID (loopback only)")
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = args.domain
    rates = [float(r) for r in args.rates.split(",") if r]
    target_rate = 20000.0

    t = time.perf_counter()
    traffic = make_traffic(args.step_plot_seconds, args.targets, args.seed)
    n_step = len(traffic.messages)
    print(f"traffic: {args.targets} aircraft, {traffic.plots.sum()} plots in {n_step} arrays "
          f"(mean {traffic.plots.mean():.0f} plots/array) over {args.step_plot_seconds:.0f} s of plot time "
          f"({traffic.plots.sum() / args.step_plot_seconds:.0f} plots per simulated s); "
          f"generated in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    segments = reference_segments(traffic, n_step)
    dt = time.perf_counter() - t
    print(f"in-process OnlineEstimator on the step's {n_step} arrays ({args.step_plot_seconds:.0f} s of plot time): "
          f"{traffic.plots[:n_step].sum() / dt:.0f} plots/s ({segments[-1]} segments) - the ceiling for the node")

    import rclpy
    rclpy.init()
    lis = make_listener()
    try:
        print("\n== rate steps (fresh node each; loss = published - counted by the node) ==")
        print(f"{'rate':>8} {'published':>9} {'counted':>9} {'loss':>6} {'achieved':>9} {'cpu':>6} "
              f"{'bench':>6} {'lag50ms':>7} {'lag99ms':>8} {'drainms':>8} {'lat50ms':>7} {'lat95ms':>7} {'latmaxms':>8} {'at_s':>6} {'closes':>6}")
        steps = []
        for r in rates:
            steps.append(run_step(lis, traffic, segments, n_step, r, {}))
            print_step(steps[-1], target_rate)
        if args.state_file:
            with tempfile.TemporaryDirectory() as d:
                s = run_step(lis, traffic, segments, n_step, target_rate, {"state_file": str(Path(d) / "state.json")})
            print("with state_file:")
            print_step(s, target_rate)
        lossless = [s.rate for s in steps if s.published == s.received]
        ok = [s.rate for s in steps if s.published == s.received and pct(s.lag, 99) < 1000.0]
        print(f"\nhighest rate with no loss: {max(lossless, default=0):.0f} plots/s")
        best = max(ok, default=0.0)
        at = [s for s in steps if s.rate == target_rate] or [s for s in steps if s.rate in ok]
        lat = np.concatenate([s.latency for s in at] or [np.array([])])
        late = np.concatenate([s.latency[s.closing_at > 600.0] for s in at] or [np.array([])])
        print(f"highest rate kept up with (no loss, lag p99 < 1 s): {best:.0f} plots/s  "
              f"(target >= {target_rate:.0f}: {'MET' if best >= target_rate else 'NOT MET'})")
        print(f"segment-close -> bias_estimate latency at {', '.join(f'{s.rate:.0f}' for s in at)} plots/s: median {pct(lat, 50):.1f} ms, "
              f"p95 {pct(lat, 95):.1f} ms, max {pct(lat, 100):.1f} ms over {len(lat)} closing messages "
              f"(target < 200 ms: {'MET' if len(lat) and pct(lat, 100) < 200 else 'NOT MET'} for the max)")
        print(f"  without the start-up burst (plot time > 600 s): median {pct(late, 50):.1f} ms, "
              f"p95 {pct(late, 95):.1f} ms, max {pct(late, 100):.1f} ms over {len(late)}")

        if args.memory_seconds > 0:
            m = run_memory(lis, args.targets, args.seed, args.memory_rate, args.memory_seconds, args.memory_window)
            smp, full = m["samples"], m["full"]
            print(f"\n== memory: {args.memory_rate:.0f} plots/s for {smp[-1, 0]:.0f} s wall "
                  f"({smp[-1, 1]:.0f} s of plot time), window_length {args.memory_window:.0f} s ==")
            print(f"published {m['published']}, counted {m['received']}, loss {m['published'] - m['received']}")
            print(f"{'wall_s':>7} {'plot_s':>8} {'segments':>8} {'VmRSS_MB':>9}")
            for i in np.unique(np.linspace(0, len(smp) - 1, 13).astype(int)):
                print(f"{smp[i, 0]:7.0f} {smp[i, 1]:8.0f} {int(smp[i, 2]):8d} {smp[i, 3]:9.1f}"
                      f"{'' if full[i] else '   (window filling)'}")
            print(f"RSS slope once the window is full ({int(full.sum())} samples): {m['slope']:+.3f} MB/min; "
                  f"mean RSS first/second half {m['halves'][0]:.1f} / {m['halves'][1]:.1f} MB "
                  f"(target flat, |slope| < 0.1 MB/min: {'MET' if abs(m['slope']) < 0.1 else 'NOT MET'})")

        if args.profile:
            with tempfile.TemporaryDirectory() as d:
                out = Path(d) / "bias_estimator.prof"
                s = run_step(lis, traffic, segments, n_step, args.profile_rate, {}, profile=out)
                print(f"\nprofiled run at {args.profile_rate:.0f} plots/s (cProfile slows the node):")
                print_step(s, target_rate)
                deadline = time.time() + 20
                while not out.exists() and time.time() < deadline:
                    time.sleep(0.2)
                print_profile(out)
    finally:
        lis.node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
