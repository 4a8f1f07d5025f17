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
REALISTIC = {"true_range_bias": [150.0, -100.0, 200.0, -150.0], "true_range_gain": [1e-4, -2e-4, 0.5e-4, 2e-4],
             "true_time_bias": [0.5, -0.3, 0.8, 0.0]}  # the issue-9 scenario, cycled over the radars


def realistic_biases(m: int) -> dict:
    """synthetic_radars parameters of realistic range and time biases for m radars."""
    return {k: [v[i % len(v)] for i in range(m)] for k, v in REALISTIC.items()}


def stamp_seconds(msg) -> float:
    """header.stamp of a message [s]."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


KIND_ROWS = (("azimuth_bias", "λ", "deg", 180.0 / math.pi, 4), ("range_bias", "b", "m", 1.0, 2),
             ("range_gain", "g", "ppm", 1e6, 2), ("time_bias", "τ−τ̄", "ms", 1e3, 2),
             ("time_bias_absolute", "τ", "ms", 1e3, 2))
ABSOLUTE_TIME_SIGMA = 0.1  # [s] τ̂ known this well is absolute (an unbiased reference, ADS-B, fixes it)


def _absolute_time(sol) -> bool:
    """τ_k itself is observable: every σ(τ_k) far below the weak gauge prior's (1 s)."""
    sd = sol.sigma("time_bias")
    return bool(len(sd)) and bool(np.all(np.isfinite(sd) & (sd < ABSOLUTE_TIME_SIGMA)))


def solution_of(msg: BiasEstimate):
    """The core BiasSolution a BiasEstimate carries (parameters, full covariance and all)."""
    from ..core.information import BiasSolution

    m = len(msg.radar_ids)
    n = len(msg.parameters)
    cov = np.asarray(msg.covariance, dtype=float).reshape(m, m) if m else np.zeros((0, 0))
    full = np.asarray(msg.full_covariance, dtype=float).reshape(n, n) if n else cov
    as_array = lambda v: np.asarray(v, dtype=float) if len(v) == m else np.full(m, np.nan)  # noqa: E731
    return BiasSolution(list(msg.radar_ids), np.asarray(msg.azimuth_bias, dtype=float), cov,
                        np.asarray(msg.observable, dtype=bool), float(msg.accuracy), int(msg.segment_count),
                        int(msg.plot_count), parameters=list(msg.parameters) if n else None,
                        range_bias=as_array(msg.range_bias), range_gain=as_array(msg.range_gain),
                        time_bias=as_array(msg.time_bias), full_covariance=full if n else None)


def estimates(sol, truth: dict | None) -> dict:
    """kind -> (estimate (M,), σ (M,), truth (M,) or None) of the kinds estimated, in their units
    of KIND_ROWS; time biases relative to their mean (all radars alone observe), or absolute
    when a reference makes them observable (_absolute_time)."""
    out = {}
    absolute = any(p.endswith("/time_bias") for p in sol.parameters) and _absolute_time(sol)
    for kind, *_ in KIND_ROWS:
        base = "time_bias" if kind == "time_bias_absolute" else kind
        if not any(p.endswith("/" + base) for p in sol.parameters):
            continue
        tv = None if truth is None else truth.get(base)
        if base == "time_bias" and absolute != (kind == "time_bias_absolute"):
            continue
        if kind == "time_bias_absolute":
            est, sd = np.asarray(sol.time_bias, float), sol.sigma("time_bias")
        elif kind == "time_bias":
            est, sd = sol.relative_time_bias()
            if tv is not None:
                tv, ok = np.asarray(tv, float), np.isfinite(est)
                tv = tv - np.mean(tv[ok]) if ok.any() else np.full(tv.shape, np.nan)
        elif kind == "azimuth_bias":
            est, sd = np.where(sol.observable, sol.azimuth_bias, np.nan), np.sqrt(np.abs(np.diag(sol.covariance)))
        else:
            est, sd = np.asarray(getattr(sol, kind), float), sol.sigma(kind)
        out[kind] = (est, sd, None if tv is None else np.asarray(tv, float))
    return out


class Monitor(Node):
    """Keeps every bias_estimate (for the convergence plot) and the truth."""

    def __init__(self) -> None:
        super().__init__("radar_bias_demo")
        self.history: list[tuple[float, object]] = []  # (stamp [s], BiasSolution)
        self.latest: BiasEstimate | None = None
        self.truth: dict | None = None  # kind -> (M,) true values
        self.create_subscription(BiasEstimate, "bias_estimate", self._on_estimate, LATCHED_QOS)
        self.create_subscription(BiasEstimate, "true_bias", self._on_truth, LATCHED_QOS)

    def _on_estimate(self, msg: BiasEstimate) -> None:
        t = stamp_seconds(msg)
        self.latest = msg
        if t > 0:
            self.history.append((t, solution_of(msg)))

    def _on_truth(self, msg: BiasEstimate) -> None:
        m = len(msg.radar_ids)
        self.truth = {"azimuth_bias": np.asarray(msg.azimuth_bias, dtype=float)}
        for kind in ("range_bias", "range_gain", "time_bias"):
            values = getattr(msg, kind)
            if len(values) == m:
                self.truth[kind] = np.asarray(values, dtype=float)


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
        params = {"time_scale": a.time_scale, "duration": a.duration, "seed": a.seed, "start_time": START_TIME,
                  "wait_for_subscribers": 1}
        if getattr(a, "biases", "config") == "realistic":
            params.update(realistic_biases(len(self.cfg.network)))
        self.procs.append(NodeProcess("synthetic_radars", [self.config], params=params))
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
        try:
            paths.append(render_accuracy_map(self.cfg, out / "accuracy_map.png", title_source=self.config))
        except ValueError as exc:  # e.g. one radar: the radars-only map (eq. 8) is empty
            print(f"accuracy map not drawn: {exc}", file=sys.stderr)
        return paths


def table(msg: BiasEstimate, truth: dict | None, t0: float) -> list[str]:
    """The live table: every estimated bias ± σ against the truth (λ in degrees, what operators
    read; b [m], g [ppm], τ − mean τ [ms])."""
    t = stamp_seconds(msg) - t0
    sol = solution_of(msg)
    lines = [f"simulated t = {t / 60:6.1f} min   segments {msg.segment_count}   plots {msg.plot_count}",
             f"{'radar':<14}{'bias':<6}{'estimate':>12}{'σ':>10}{'true':>12}{'error/σ':>9}  unit"]
    rows = {kind: (name, unit, scale, digits) for kind, name, unit, scale, digits in KIND_ROWS}
    for kind, (est, sd, tv) in estimates(sol, truth).items():
        name, unit, scale, digits = rows[kind]
        for k, rid in enumerate(msg.radar_ids):
            tru = tv[k] if tv is not None and len(tv) == len(msg.radar_ids) else math.nan
            if not np.isfinite(est[k]):
                lines.append(f"{rid:<14}{name:<6}{'not observable':>22}{tru * scale:>12.{digits}f}")
                continue
            z = (est[k] - tru) / sd[k] if sd[k] > 0 else math.nan
            lines.append(f"{rid:<14}{name:<6}{est[k] * scale:>12.{digits}f}{sd[k] * scale:>10.{digits}f}"
                         f"{tru * scale:>12.{digits}f}{z:>9.2f}  {unit}")
    return lines


def convergence_plot(history, truth, radar_ids, path: Path, t0: float) -> Path:
    """Every estimated bias over simulated time: one panel per kind (all radars, ±σ bands, truth
    dashed), and a last panel of (estimate − truth)/σ of them all."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = (np.array([h[0] for h in history]) - t0) / 60.0
    series = [estimates(sol, truth) for _, sol in history]
    kinds = [k for k in (r[0] for r in KIND_ROWS) if all(k in s for s in series)]
    rows = {kind: (name, unit, scale) for kind, name, unit, scale, _ in KIND_ROWS}
    m = len(radar_ids)
    fig, axes = plt.subplots(len(kinds) + 1, 1, figsize=(9, 2.2 * (len(kinds) + 1) + 1), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    zax = axes[len(kinds), 0]
    styles = ["-", "--", "-.", ":"]
    for j, kind in enumerate(kinds):
        name, unit, scale = rows[kind]
        est = np.array([s[kind][0] for s in series]) * scale
        sd = np.array([s[kind][1] for s in series]) * scale
        tv = series[-1][kind][2]
        ax = axes[j, 0]
        for k in range(m):
            c = colors[k % len(colors)]
            ax.fill_between(t, est[:, k] - sd[:, k], est[:, k] + sd[:, k], color=c, alpha=0.2)
            ax.plot(t, est[:, k], color=c, lw=1.2, label=radar_ids[k] if j == 0 else None)
            if tv is not None and len(tv) == m:
                ax.axhline(tv[k] * scale, color=c, ls="--", lw=0.8)
                with np.errstate(invalid="ignore", divide="ignore"):
                    zax.plot(t, (est[:, k] - tv[k] * scale) / sd[:, k], color=c, ls=styles[j % 4], lw=0.9,
                             label=f"{name} {radar_ids[k]}")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
        late = t >= t[0] + 0.2 * (t[-1] - t[0])  # the first estimates' σ would flatten everything else
        span = np.concatenate([(est - 2 * sd)[late].ravel(), (est + 2 * sd)[late].ravel(),
                               [] if tv is None else tv * scale])
        span = span[np.isfinite(span)]
        if span.size:
            pad = 0.08 * max(span.max() - span.min(), 1e-12)
            ax.set_ylim(span.min() - pad, span.max() + pad)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=min(m, 4))
    for level in (-3, 3):
        zax.axhline(level, color="tab:red", ls=":", lw=1)
    zax.set_ylim(-5, 5)
    zax.set_ylabel("(estimate − true) / σ")
    zax.legend(loc="upper right", fontsize=6, ncol=4)
    zax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("simulated time [min]")
    fig.suptitle("Bias estimates converging (live bias_estimator; truth dashed, ±σ shaded)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
