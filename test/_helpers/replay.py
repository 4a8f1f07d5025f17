"""`radar-bias replay` into a live node and `radar-bias record` beside it: the commands run in
this process or as processes, and a bias_estimate listener on its own rclpy context."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

RADAR_BIAS = Path(sys.executable).parent / "radar-bias"


def cli(*argv) -> tuple[int, str, str]:
    """radar-bias ARGV… run in this process: (exit code, stdout, stderr)."""
    from radar_bias_ros.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


class Listener:
    """A subscriber of bias_estimate (latched) in this test process, on its own context."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from radar_bias_msgs.msg import BiasEstimate
        from radar_bias_ros.nodes.common import LATCHED_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("replay_test_listener", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.last = None
        self.node.create_subscription(BiasEstimate, "/bias_estimate", self._on, LATCHED_QOS)

    def _on(self, msg) -> None:
        self.last = msg

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def spin_for(self, seconds: float) -> None:
        """Take messages for `seconds` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin(0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def stamp_ns(msg) -> int:
    """header.stamp of a message [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def start_recorder(out: Path, *options: str) -> subprocess.Popen:
    """`radar-bias record OUT OPTIONS…` as a process of its own session (stopped by stop_recorder)."""
    return subprocess.Popen([str(RADAR_BIAS), "record", str(out), *options], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=os.environ, start_new_session=True)


def stop_recorder(recorder: subprocess.Popen) -> tuple[str, str]:
    """Ctrl-C the recorder (it then closes its bag); (stdout, stderr), killed after 20 s."""
    if recorder.poll() is None:
        recorder.send_signal(signal.SIGINT)
    try:
        return recorder.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        recorder.kill()
        return recorder.communicate()


def replay_to_node_and_recorder(bag: Path, max_plot_rate: str, estimator) -> subprocess.CompletedProcess:
    """`radar-bias replay BAG --fast` at max_plot_rate once the node and the recorder (two
    subscribers) are there; asserted to succeed (the node's log on failure)."""
    replay = subprocess.run([str(RADAR_BIAS), "replay", str(bag), "--fast", "--max-plot-rate", max_plot_rate,
                             "--wait-subscribers", "2", "--wait-timeout", "30"],
                            capture_output=True, text=True, timeout=120, env=os.environ)
    assert replay.returncode == 0, replay.stderr + estimator.output()[-2000:]
    return replay
