"""Benchmark: get_geometric_accuracy round trips over DDS (loopback) to a real accuracy_server.

Starts `accuracy_server --ros-args --params-file config/novosibirsk.yaml` as a child process,
then from a client node in this process measures
- one request of 10 000 random points in the zone (target < 5 ms round trip, median of --big runs),
- single-point requests (target: median < 2 ms over --single calls),
and, for reference, the look-up itself in-process (grid interpolation vs eq. 8 at every point).
Run: .venv/bin/python bench/bench_accuracy_server.py [--big 30] [--single 500]
"""

from __future__ import annotations

import argparse
import array
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))


def doubles(values: np.ndarray) -> array.array:
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def round_trips(client, executor, x: np.ndarray, y: np.ndarray, runs: int) -> np.ndarray:
    """Wall times [s] of `runs` calls (request built, sent, answered, received)."""
    from radar_bias_msgs.srv import GetGeometricAccuracy

    times = np.empty(runs)
    for k in range(runs):
        t0 = time.perf_counter()
        req = GetGeometricAccuracy.Request()
        req.x, req.y = doubles(x), doubles(y)
        future = client.call_async(req)
        # spin_once until done: executor.spin_until_future_complete adds ≈ 2–8 ms per call here
        deadline = t0 + 10.0
        while not future.done() and time.perf_counter() < deadline:
            executor.spin_once(timeout_sec=1.0)
        res = future.result()
        times[k] = time.perf_counter() - t0
        if res is None or not res.success or len(res.accuracy) != x.size:
            raise SystemExit(f"bad response: {res}")
    return times


def in_process(n: int) -> tuple[float, float]:
    """Median [s] of the grid look-up and of eq. 8 at n points, without ROS."""
    from radar_bias_ros.core import closed_form
    from radar_bias_ros.core.accuracy_grid import build_grid, default_spec
    from radar_bias_ros.core.grid_interpolator import GridInterpolator
    from radar_bias_ros.io.config import load_network

    net = load_network(ROOT / "config" / "novosibirsk.yaml")
    spec = default_spec(net)
    lookup = GridInterpolator(build_grid(net, spec), net)
    rng = np.random.default_rng(1)
    pts = np.column_stack((rng.uniform(spec.x_min, spec.x_max, n), rng.uniform(spec.y_min, spec.y_max, n)))

    def med(f):
        ts = []
        for _ in range(30):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts))

    return med(lambda: lookup(pts)), med(lambda: closed_form.accuracy(net, pts))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--big", type=int, default=30, help="10 000-point requests to time")
    ap.add_argument("--single", type=int, default=500, help="single-point requests to time")
    ap.add_argument("--points", type=int, default=10_000)
    args = ap.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from radar_bias_msgs.srv import GetGeometricAccuracy
    from radar_bias_ros.nodes.launch import NodeProcess

    server = NodeProcess("accuracy_server", [ROOT / "config" / "novosibirsk.yaml"],
                         params={"cache_dir": tempfile.mkdtemp(prefix="bench-accuracy-")})
    rclpy.init()
    node = rclpy.create_node("bench_accuracy_client")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        client = node.create_client(GetGeometricAccuracy, "get_geometric_accuracy")
        deadline = time.monotonic() + 30
        while not client.service_is_ready():
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() > deadline or not server.alive():
                print(server.output(), file=sys.stderr)
                raise SystemExit("accuracy_server did not come up")
        from radar_bias_ros.nodes.service import call_service  # the first call, robust to DDS's race
        call_service(node, client, GetGeometricAccuracy.Request(x=[0.0], y=[0.0]), 30.0,
                     spin=lambda t: executor.spin_once(timeout_sec=t))
        rng = np.random.default_rng(0)
        x = rng.uniform(-100e3, 325e3, args.points)
        y = rng.uniform(-100e3, 480e3, args.points)
        round_trips(client, executor, x, y, 3)  # warm-up (discovery, first allocations)
        big = round_trips(client, executor, x, y, args.big)
        round_trips(client, executor, x[:1], y[:1], 20)
        single = round_trips(client, executor, x[:1], y[:1], args.single)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        server.stop()
    grid_t, exact_t = in_process(args.points)
    ms = lambda t: f"{1e3 * t:.2f} ms"  # noqa: E731
    print(f"accuracy_server over DDS (loopback, Fast DDS), Novosibirsk network, 4 radars, {os.cpu_count()} CPUs")
    print(f"  {args.points} points, one request : median {ms(np.median(big))}, p90 {ms(np.quantile(big, 0.9))}, "
          f"min {ms(big.min())} over {args.big}  (target < 5 ms) "
          f"{'OK' if np.median(big) < 5e-3 else 'MISSED'}")
    print(f"  single point round trip    : median {ms(np.median(single))}, p90 {ms(np.quantile(single, 0.9))}, "
          f"min {ms(single.min())} over {args.single}  (target < 2 ms) "
          f"{'OK' if np.median(single) < 2e-3 else 'MISSED'}")
    print(f"  in-process look-up of {args.points} points: grid interpolation {ms(grid_t)}, "
          f"eq. 8 at every point {ms(exact_t)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
