"""The ROS side of `radar-bias demo`: node processes, a monitor node, the live table, pictures."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node

from radar_bias_msgs.msg import BiasEstimate

from ..nodes.common import LATCHED_QOS
from ..nodes.launch import NodeProcess

START_TIME = 1.8e9  # fixed stamp of simulated t = 0, so a demo run is reproducible


def stamp_seconds(msg) -> float:
    """header.stamp of a message [s]."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class Monitor(Node):
    """Keeps every bias_estimate (for the convergence plot) and the truth."""

    def __init__(self) -> None:
        super().__init__("radar_bias_demo")
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.latest: BiasEstimate | None = None
        self.truth: np.ndarray | None = None
        self.create_subscription(BiasEstimate, "bias_estimate", self._on_estimate, LATCHED_QOS)
        self.create_subscription(BiasEstimate, "true_bias", self._on_truth, LATCHED_QOS)

    def _on_estimate(self, msg: BiasEstimate) -> None:
        t = stamp_seconds(msg)
        m = len(msg.radar_ids)
        cov = np.asarray(msg.covariance, dtype=float).reshape(m, m) if m else np.zeros((0, 0))
        self.latest = msg
        if t > 0:
            self.history.append((t, np.asarray(msg.azimuth_bias, dtype=float), np.sqrt(np.diag(cov))))

    def _on_truth(self, msg: BiasEstimate) -> None:
        self.truth = np.asarray(msg.azimuth_bias, dtype=float)


class DemoSession:

    def __init__(self, config: Path, cfg, args) -> None:
        self.config, self.cfg, self.args = Path(config), cfg, args
        self.procs: list[NodeProcess] = []
        self.monitor: Monitor | None = None

    def run(self) -> None:
        a = self.args
        self.procs = [
            NodeProcess("accuracy_server", [self.config]),
            NodeProcess("bias_estimator", [self.config]),
        ]
        rclpy.init()
        self.monitor = Monitor()
        time.sleep(1.0)  # let discovery settle before plots flow
        self.procs.append(NodeProcess("synthetic_radars", [self.config], params={
            "time_scale": a.time_scale, "duration": a.duration, "seed": a.seed, "start_time": START_TIME,
            "wait_for_subscribers": 1}))
        end = START_TIME + a.duration
        deadline = time.monotonic() + a.duration / a.time_scale + 60.0
        shown = 0.0
        while time.monotonic() < deadline:
            rclpy.spin_once(self.monitor, timeout_sec=0.1)
            dead = [p for p in self.procs if not p.alive()]
            if dead:
                raise RuntimeError(f"{dead[0].args[0]} stopped:\n{dead[0].output()[-2000:]}")
            if time.monotonic() - shown > 1.0:
                shown = time.monotonic()
                self._show()
            if self._settled(end):
                break
        self._show(final=True)

    def _settled(self, end: float) -> bool:
        """The simulation is over and the estimator has digested it: the estimate stopped changing
        for 2 s of wall time (so the final table does not depend on when the loop looked)."""
        msg = self.monitor.latest
        if msg is None or stamp_seconds(msg) < end - 30.0:
            return False
        key = (msg.segment_count, msg.plot_count)
        if key != getattr(self, "_last_key", None):
            self._last_key, self._since = key, time.monotonic()
        return time.monotonic() - self._since > 2.0

    def _show(self, final: bool = False) -> None:
        msg = self.monitor.latest if self.monitor else None
        if msg is None:
            return
        lines = table(msg, self.monitor.truth, START_TIME)
        if sys.stdout.isatty() and not final:
            sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(lines) + "\n")
        elif final:
            sys.stdout.write("\n".join(lines) + "\n")
        sys.stdout.flush()

    def stop(self) -> None:
        for p in self.procs:
            p.stop()
        if self.monitor is not None:
            self.monitor.destroy_node()
        rclpy.try_shutdown()

    def write_pictures(self, out: Path) -> list[Path]:
        from .accuracy_map import render_accuracy_map
        paths = []
        if self.monitor is not None and self.monitor.history:
            paths.append(convergence_plot(self.monitor.history, self.monitor.truth,
                                          self.cfg.network.radar_ids, out / "convergence.png", START_TIME))
        paths.append(render_accuracy_map(self.cfg, out / "accuracy_map.png", title_source=self.config))
        return paths


def table(msg: BiasEstimate, truth: np.ndarray | None, t0: float) -> list[str]:
    """The live table: λ̂ ± σ against the truth, in degrees (what operators read)."""
    m = len(msg.radar_ids)
    cov = np.asarray(msg.covariance, dtype=float).reshape(m, m) if m else np.zeros((0, 0))
    t = stamp_seconds(msg) - t0
    lines = [f"simulated t = {t / 60:6.1f} min   segments {msg.segment_count}   plots {msg.plot_count}",
             f"{'radar':<14}{'λ̂ [deg]':>10}{'σ [deg]':>10}{'true [deg]':>12}{'error/σ':>10}"]
    for k, rid in enumerate(msg.radar_ids):
        lam, sig = msg.azimuth_bias[k], math.sqrt(cov[k, k]) if np.isfinite(cov[k, k]) else math.nan
        tru = truth[k] if truth is not None and len(truth) == m else math.nan
        if not msg.observable[k]:
            lines.append(f"{rid:<14}{'not observable':>20}{math.degrees(tru):>12.3f}")
            continue
        z = (lam - tru) / sig if sig > 0 else math.nan
        lines.append(f"{rid:<14}{math.degrees(lam):>10.4f}{math.degrees(sig):>10.4f}{math.degrees(tru):>12.3f}{z:>10.2f}")
    return lines


def convergence_plot(history, truth, radar_ids, path: Path, t0: float) -> Path:
    """λ̂_k with ±σ bands over simulated time, one panel per radar, truth dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([h[0] for h in history])
    t = (t - t0) / 60.0
    lam = np.degrees(np.array([h[1] for h in history]))
    sig = np.degrees(np.array([h[2] for h in history]))
    m = len(radar_ids)
    fig, axes = plt.subplots(m + 1, 1, figsize=(9, 1.9 * (m + 1) + 1), sharex=True, squeeze=False)
    known = truth is not None and len(truth) == m
    for k, ax in enumerate(axes[:m, 0]):
        ax.fill_between(t, lam[:, k] - sig[:, k], lam[:, k] + sig[:, k], color="tab:blue", alpha=0.25,
                        label="±σ reported")
        ax.plot(t, lam[:, k], color="tab:blue", lw=1.2, label="λ̂")
        if known:
            ax.axhline(math.degrees(truth[k]), color="k", ls="--", lw=1, label="true λ")
        ax.set_ylabel(f"{radar_ids[k]}\n[deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    # σ shrinks below what the panels above can show: the normalised error says whether it is honest
    ax = axes[m, 0]
    if known:
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (lam - np.degrees(truth)) / sig
        for k in range(m):
            ax.plot(t, z[:, k], lw=1, label=radar_ids[k])
        ax.legend(loc="upper right", fontsize=7, ncol=min(m, 4))
    for level in (-3, 3):
        ax.axhline(level, color="tab:red", ls=":", lw=1)
    ax.set_ylim(-5, 5)
    ax.set_ylabel("(λ̂ − λ) / σ")
    ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("simulated time [min]")
    fig.suptitle("Azimuth bias estimates converging (live bias_estimator)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
