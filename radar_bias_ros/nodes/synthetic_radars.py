"""synthetic_radars: the configured radars, simulated, publishing RadarPlotArray per scan sector.

Rotating antennas, aircraft on straight legs joined by coordinated turns, exact polar noise,
configured true biases (core.simulator). Seeded, so a run is reproducible. Simulated time runs
`time_scale` times faster than the wall clock; plot stamps are simulated time from `start_time`.
The true biases are published latched on `true_bias` (BiasEstimate, zero covariance).
With adsb_share > 0, that share of the aircraft broadcast ADS-B (core.reference_sim), published
as one ReferencePlotArray per simulated second on `adsb_topic`.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node

from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray, ReferencePlotArray

from ..core.model import KINDS
from ..core.plots import PlotBatch
from ..core.reference_sim import AdsbSettings, AdsbSimulator
from ..core.simulator import Scenario, Simulator, scan_batches
from ..io import cdr
from ..io.names import check_topic
from .common import DIAGNOSTICS_QOS, LATCHED_QOS, PLOT_QOS, check_overrides, declare, declare_network, describe, \
    diagnostic, diagnostic_array, spin_node


CHUNK = 30.0  # simulated seconds generated at a time (simulate(..., chunk_duration=CHUNK) gives the same plots)


class SyntheticRadars(Node):

    def __init__(self) -> None:
        super().__init__("synthetic_radars")
        self.network = declare_network(self).network
        m = len(self.network)
        scenario, topic, per_radar = self._declare_scenario(m)
        self.simulator = Simulator(scenario)  # sets up the aircraft only; plots come lazily from chunks()
        self.adsb = self._declare_adsb(scenario.seed)
        check_overrides(self)  # refused before anything is published or logged
        self.true_bias = scenario.azimuth_bias
        self.t0 = scenario.t0
        self.chunks = self.simulator.chunks(chunk_duration=CHUNK, until=self.duration or None)
        self.pending: deque[tuple[int, PlotBatch]] = deque()
        self.pending_references: deque[tuple[float, bytes]] = deque()  # (newest time [s], CDR)
        self.references_published = 0
        self._chunk_start = 0.0
        self.publishers_ = ([self.create_publisher(RadarPlotArray, f"{topic}/{rid}", PLOT_QOS)
                             for rid in self.network.radar_ids] if per_radar
                            else [self.create_publisher(RadarPlotArray, topic, PLOT_QOS)] * m)
        self._publish_truth(scenario)
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.sim_time = 0.0
        self.published = 0
        self.finished = False
        self._wall = time.monotonic()
        if self.adsb is not None:
            self.reference_publisher = self.create_publisher(ReferencePlotArray, self._adsb_topic, PLOT_QOS)
        self.create_timer(0.01, self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f"simulating {scenario.n_targets} aircraft for {', '.join(self.network.radar_ids)}"
                               f" at ×{self.time_scale:g}, seed {scenario.seed}")

    def _declare_scenario(self, m: int) -> tuple[Scenario, str, bool]:
        """The scenario's parameters, declared and checked (the true biases: m values each), and the
        pacing ones (time_scale, duration, max_plot_rate, …) set on self; (scenario, plot topic,
        per_radar_topics)."""
        bias = self.declare_parameter("true_azimuth_bias", [0.0] * m, describe(
            "True λ_k [rad], in radar_ids order", True)).value
        others = {name: self.declare_parameter(f"true_{name}", [0.0] * m, describe(
            f"True {text}, in radar_ids order", True)).value
            for name, text in (("range_bias", "range bias b_k [m]"), ("range_gain", "range gain g_k [1]"),
                               ("time_bias", "time-stamp bias τ_k [s]"))}
        # limits as radar-bias simulate's (README "Bad input"): int64 ns stamps, aircraft in memory
        start = declare(self, "start_time", 0.0, "Stamp of simulated t = 0 [s, epoch]; 0 = wall clock now",
                        maximum=4e9)
        self.time_scale = declare(self, "time_scale", 1.0, "Simulated seconds per wall second", minimum=0.0,
                                  maximum=1e4)
        self.duration = declare(self, "duration", 0.0, "Simulated seconds to publish (0 = forever)", maximum=1e9)
        for name, value in (("start_time", start), ("duration", self.duration)):
            if value < 0:
                raise ValueError(f"parameter {name} must be >= 0, got {value:g}")
        self.max_rate = declare(self, "max_plot_rate", 50000.0, "Cap on published plots per wall second: "
                                "paces bursts so reliable DDS loses nothing", minimum=0.0)
        self.sectors = declare(self, "sectors_per_scan", 8, "RadarPlotArray messages per antenna revolution",
                               minimum=0)
        per_radar = declare(self, "per_radar_topics", False, "Publish radar k on '<topic>/<id>' instead of one topic")
        topic = check_topic(declare(self, "topic", "radar_plots", "Plot topic"), "parameter topic")
        self.wait_subscribers = declare(self, "wait_for_subscribers", 0,
                                        "Hold simulated time at 0 until this many subscribers match the plot topic")
        for name, values in {"azimuth_bias": bias, **others}.items():
            if len(values) != m:
                raise ValueError(f"true_{name} needs {m} values (one per radar of radar_ids), got {len(values)}")
        scenario = Scenario(
            network=self.network, azimuth_bias=np.asarray(bias, dtype=float),
            **{name: np.asarray(values, dtype=float) for name, values in others.items()},
            n_targets=declare(self, "n_targets", 20, "Aircraft in the air", minimum=-1, maximum=10_000),
            duration=0.0, seed=declare(self, "seed", 1, "Master seed of the scenario"),
            turn_fraction=declare(self, "turn_fraction", 0.0, "Share of flight time in turns"),
            detection_probability=declare(self, "detection_probability", 1.0, "P_D per beam crossing"),
            gross_error_probability=declare(self, "gross_error_probability", 0.0, "Share of plots with a gross error"),
            t0=float(start) if start > 0 else float(math.floor(time.time())))
        return scenario, topic, per_radar

    def _publish_truth(self, scenario: Scenario) -> None:
        """The scenario's true biases on true_bias (latched), as a BiasEstimate of zero covariance."""
        m = len(self.network)
        truth = self.create_publisher(BiasEstimate, "true_bias", LATCHED_QOS)
        truth.publish(BiasEstimate(radar_ids=self.network.radar_ids, azimuth_bias=scenario.azimuth_bias.tolist(),
                                   covariance=[0.0] * (m * m), observable=[True] * m,
                                   parameters=[f"{rid}/{kind}" for kind in KINDS for rid in self.network.radar_ids],
                                   range_bias=scenario.range_bias.tolist(), range_gain=scenario.range_gain.tolist(),
                                   time_bias=scenario.time_bias.tolist(), full_covariance=[0.0] * (16 * m * m)))

    def _tick(self) -> None:
        now = time.monotonic()
        dt, self._wall = now - self._wall, now
        if self.wait_subscribers and self.publishers_[0].get_subscription_count() < self.wait_subscribers:
            return
        budget = int(self.max_rate * dt) + 1
        self.sim_time += dt * self.time_scale
        while budget > 0:
            if not self.pending and not self._refill():
                break
            k, batch = self.pending[0]
            if batch.time[-1] - self.t0 > self.sim_time:
                break
            self.pending.popleft()
            self.publishers_[k].publish(self._encode(k, batch))
            self.published += len(batch)
            budget -= len(batch)
        while self.pending_references and self.pending_references[0][0] - self.t0 <= self.sim_time:
            self.reference_publisher.publish(self.pending_references.popleft()[1])
            self.references_published += 1
        if self.duration and self.finished and not self.pending:
            self.sim_time = min(self.sim_time, self.duration)

    def _declare_adsb(self, seed: int) -> AdsbSimulator | None:
        share = declare(self, "adsb_share", 0.0, "Share of aircraft broadcasting ADS-B [0, 1]; 0 = none")
        rate = declare(self, "adsb_rate", 1.0, "ADS-B reports per second per aircraft [Hz]", minimum=0.0)
        sigma = declare(self, "adsb_sigma", 30.0, "ADS-B σ per coordinate [m]", minimum=0.0)
        gross = declare(self, "adsb_gross_error_probability", 0.0, "Share of ADS-B reports off by 2 km")
        self._adsb_topic = declare(self, "adsb_topic", "adsb/plots", "ReferencePlotArray topic of the ADS-B")
        if share <= 0:
            return None
        return AdsbSimulator(self.simulator, AdsbSettings(share=share, rate=rate, sigma=sigma,
                                                          gross_probability=gross, seed=seed))

    def _refill(self) -> bool:
        chunk = next(self.chunks, None)
        if chunk is None:
            self.finished = True
            return False
        self.pending.extend(scan_batches(chunk[0], self.network, self.sectors))
        ta = self._chunk_start
        self._chunk_start = tb = ta + CHUNK if not self.duration else min(ta + CHUNK, self.duration)
        if self.adsb is not None:
            self._queue_references(ta, tb)
        return True

    def _queue_references(self, ta: float, tb: float) -> None:
        """ADS-B of [ta, tb) as one message per simulated second, queued in time order."""
        batch, _ = self.adsb.reports(ta, tb)
        if not len(batch):
            return
        stamps = cdr.seconds_to_ns(batch.time)
        bounds = np.flatnonzero(np.r_[True, np.diff(np.floor(batch.time)) != 0, True])
        source = self.adsb.settings.source_id
        for a, b in zip(bounds[:-1], bounds[1:]):
            data = cdr.encode_reference_array(stamps[a:b], np.full(b - a, source), batch.target[a:b],
                                              batch.x[a:b], batch.y[a:b], batch.sigma[a:b],
                                              header_stamp_ns=int(stamps[b - 1]))
            self.pending_references.append((float(batch.time[b - 1]), data))

    def _encode(self, k: int, batch: PlotBatch) -> bytes:
        stamps = cdr.seconds_to_ns(batch.time)
        return cdr.encode_plot_array(stamps, np.full(len(batch), self.network.radar_ids[k]), batch.target,
                                     batch.range, batch.azimuth, header_stamp_ns=int(stamps[-1]))

    def _publish_diagnostics(self) -> None:
        done = self.finished and not self.pending
        status = diagnostic("synthetic_radars", DiagnosticStatus.OK, "finished" if done else "publishing",
                            {"plots_published": self.published, "simulated_time_s": f"{self.sim_time:.1f}",
                             "pending_messages": len(self.pending),
                             "reference_messages_published": self.references_published})
        self.diagnostics.publish(diagnostic_array(self, [status]))


def main(args: list[str] | None = None) -> int:
    return spin_node(SyntheticRadars, args)


if __name__ == "__main__":
    raise SystemExit(main())
