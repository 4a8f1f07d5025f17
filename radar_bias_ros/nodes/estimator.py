"""bias_estimator: estimates every radar's azimuth bias online from the plots it receives.

Subscribes RadarPlotArray on each of `plot_topics` (reliable, keep_all: an overloaded node
slows the publishers down instead of losing messages; message-lost events are counted anyway).
The callback only queues the raw CDR with its wall time of arrival; every `batch_period`, or
at once when `batch_messages` are queued, the queue is decoded and fed to core.merge's
MergedEstimator (event-time merge of the radars' streams -> OnlineEstimator: straight segments
-> GLS information -> sliding window), the same path `radar-bias estimate` runs with log time
as the arrival clock. Publishes `bias_estimate` (latched) on a period and as soon as segments
enter the window (closed, or referenced legs made final). Health on /diagnostics.
With `reference_ids` set, it also subscribes ReferencePlotArray on each of `reference_topics`
(ADS-B) and runs core.referenced_online.ReferencedEstimator behind the merge: aircraft with
reference reports get segments led by them (a lone radar's biases become observable).
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray, ReferencePlotArray

from ..core import kernels
from ..core.estimator import SEGMENT_KEYS, EstimatorSettings, OnlineEstimator
from ..core.merge import MergedEstimator, MergeSettings
from ..core.referenced_online import ReferencedEstimator
from ..io import cdr
from ..io.names import check_topic
from ..io.state import NotAStateFile, StateFile
from .common import (DIAGNOSTICS_QOS, LATCHED_QOS, PLOT_INPUT_QOS, PLOT_QOS, check_overrides, checked_number,
                     declare, declare_network, describe, diagnostic, diagnostic_array, qos_text, refuse_unknown,
                     spin_node)

SEGMENT_HELP = {
    "epsilon": "Segment closes when a radar's range changed by this fraction (paper's ε)",
    "delta": "Segment closes when e1/e2 of a radar turned by this angle [rad] (paper's δ)",
    "max_gap": "Segment closes after a gap in the aircraft's plots longer than this [s]",
    "max_duration": "Longest segment [s]",
    "min_plots_per_radar": "Plots a radar needs in a segment to count",
    "min_radars": "Radars a segment needs to count (>= 2: one radar cannot see its own bias)",
    "significance": "False-alarm probability of the chi-square manoeuvre test of the straight-line fit",
    "outlier_gate": "False-alarm probability of the gross-error gate on one plot's chi-square increment",
    "outlier_lookahead": "Following plots that must fit for a failing plot to count as an outlier",
    "reorder_window": "Plots wait this long [s] behind the newest so interleaved radar batches sort",
    "release_step": "Held plots are processed in steps of this many seconds (fixed time grid)",
    "min_duration": "Segments shorter than this [s] are dropped (pieces between manoeuvre cuts in turns)",
    "manoeuvre_window": "The chi-square increment of the last this-many seconds is tested on every plot [s]",
    "window_significance": "False-alarm probability of that window test (a turn's onset)",
    "max_aircraft": "Most aircraft followed at once (memory bound); beyond it the one heard longest ago is "
                    "evicted (counted: closed.evicted on /diagnostics)",
}

# Timer periods [s]: above a day is no period (and beyond ~9e9 s rclpy's timer overflows); below
# a millisecond the node would spin a core while idle.
TIMER_RANGE = {"publish_period": {"minimum": 1e-3, "maximum": 86400.0},
               "min_publish_interval": {"minimum": 0.0, "maximum": 86400.0}}


TAKE_LIMIT = 50_000  # messages taken from the reader queues before a batch is processed
BEHIND_NS = 500_000_000  # transit beyond the fastest [ns] above which the node itself is behind
IDLE_GRACE_NS = 5_000_000_000  # reader queues empty this long [ns] before the input counts as idle


class BiasEstimatorNode(Node):
    """One node, one estimator; all callbacks run in the default single-threaded executor."""

    def __init__(self) -> None:
        super().__init__("bias_estimator")
        self.network = declare_network(self).network
        self.settings = self._declare_settings()
        self.merge_settings = self._declare_merge()
        self.reference_ids = [r for r in self.declare_parameter("reference_ids", [""], describe(
            "Reference sources (ReferencePlot.source_id, e.g. ADSB); [] = radars only", read_only=True)).value if r]
        topics = self._topics = self._plot_topics()
        self._queue: deque = deque()  # (raw CDR, source stamp [s, epoch], topic)
        self._lost_messages = 0  # rmw message-lost events (total count over the topics)
        self._received = 0       # plots decoded
        self._empty_since: int | None = None  # wall clock [ns] since the reader queues were found empty
        self._min_delay: dict[str, int] = {}  # per topic: smallest transit time seen [ns]
        self._delay: dict[str, int] = {}      # per topic: newest message's transit beyond that [ns]
        self._batch_messages = declare(self, "batch_messages", 200, "Queued messages that are decoded at once, "
                                       "without waiting for batch_period", minimum=0)
        batch_period = declare(self, "batch_period", 0.02, "Queued messages are decoded and fed to the "
                               "estimator this often [s]", minimum=0.0)
        ref_topics = [check_topic(t, "parameter reference_topics") for t in self.declare_parameter(
            "reference_topics", [""], describe("ReferencePlotArray topics to subscribe (with reference_ids)",
                                               read_only=True)).value if t]
        if ref_topics and not self.reference_ids:
            raise ValueError("reference_topics given but reference_ids is empty: name the reference sources")
        check_overrides(self)  # every refusal before the state file is read or anything is logged
        self.core = self._new_core()
        self.state_file = StateFile(self.get_parameter("state_file").value)
        self._resume()
        self.publisher = self.create_publisher(BiasEstimate, "bias_estimate", LATCHED_QOS)
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        events = SubscriptionEventCallbacks(message_lost=self._on_message_lost)
        kernels.warm_up()  # the compiled hot path loaded now: not a ≈ 0.6 s stall amid the first plots
        self.subscriptions_ = [self.create_subscription(RadarPlotArray, t, self._queuer(t), PLOT_INPUT_QOS, raw=True,
                                                        event_callbacks=events) for t in topics]
        self._batch_timer = self.create_timer(batch_period, self._drain)
        self._reference_subscriptions = [self.create_subscription(ReferencePlotArray, t, self._on_references,
                                                                  PLOT_QOS, raw=True) for t in ref_topics]
        self._dirty = False
        self._unpublished = False  # closed segments not yet in a published estimate
        self._deferred = None      # one-shot timer publishing them once min_publish_interval allows
        self._last_publish = 0.0
        self._last_update = None  # wall time of the last closed segment
        self._publish_timer = self.create_timer(self.get_parameter("publish_period").value, self._on_timer)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"estimating {', '.join(self.network.radar_ids)} from {', '.join(topics)}; "
            f"window {self.settings.window_length:g} s")
        self._publish(force=True)

    # -- parameters -------------------------------------------------------------------------
    def _declare_settings(self) -> EstimatorSettings:
        d = EstimatorSettings()
        self.declare_parameter("plot_topics", ["radar_plots"], describe(
            "RadarPlotArray topics to subscribe", read_only=True))
        self.declare_parameter("state_file", "", describe(
            "JSON file keeping the window across restarts ('' = none)", read_only=True))
        window = declare(self, "window_length", d.window_length,
                         "Sliding window [s, plot time]: segments that ended longer ago than this behind the "
                         "newest plot are removed", read_only=False, minimum=0.0)
        declare(self, "publish_period", 1.0, "Period of bias_estimate publication [s]", read_only=False,
                **TIMER_RANGE["publish_period"])
        declare(self, "min_publish_interval", 0.05, "Closed segments publish at once, but not more often "
                "than this [s]", read_only=False, **TIMER_RANGE["min_publish_interval"])
        derotate = declare(self, "derotate", d.derotate, "Linearise new segments about the current estimate "
                           "(needed for biases of a degree or more)")
        jump = declare(self, "max_time_jump", d.max_time_jump, "Plots stamped this far [s] ahead of the newest "
                       "are rejected as bogus ...", minimum=0.0)
        confirm = declare(self, "jump_confirm", d.jump_confirm, "... unless this many in a row show that the "
                          "feed's clock really moved on", minimum=0)
        kinds = self.declare_parameter("estimate", list(d.estimate), describe(
            "Bias kinds solved for, for every radar: azimuth_bias (required), range_bias, range_gain, "
            "time_bias", read_only=True)).value
        prior = declare(self, "time_bias_prior", d.time_bias_prior, "σ [s] of the weak zero-mean prior on the "
                        "radars' mean time bias (not observable from radars alone)", minimum=0.0)
        seg = {n: declare(self, f"segment.{n}", getattr(d.segmenter, n), SEGMENT_HELP[n]) for n in SEGMENT_KEYS}
        self._refuse_unknown("segment.", {f"segment.{n}" for n in SEGMENT_KEYS})
        return EstimatorSettings.from_parameters({  # the check the command line makes too
            "window_length": window, "derotate": derotate, "max_time_jump": jump, "jump_confirm": confirm,
            "estimate": list(kinds), "time_bias_prior": prior, **{f"segment.{n}": v for n, v in seg.items()}})

    def _plot_topics(self) -> list[str]:
        """plot_topics, each a valid topic name, none twice (a topic subscribed twice counts every
        plot twice: the copies are rejected as duplicates and the estimate changes)."""
        topics = [check_topic(t, "parameter plot_topics") for t in self.get_parameter("plot_topics").value]
        if not topics:
            raise ValueError("parameter plot_topics must name at least one topic")
        resolved = [self.resolve_topic_name(t) for t in topics]
        twice = sorted({r for r in resolved if resolved.count(r) > 1})
        if twice:
            raise ValueError(f"parameter plot_topics names {', '.join(twice)} more than once")
        return topics

    def _declare_merge(self) -> MergeSettings:
        d = MergeSettings()
        values = {
            "max_lateness": declare(self, "merge.max_lateness", d.max_lateness, "A radar silent, or this long "
                                    "behind the others [s, wall clock of arrival], is no longer waited for; "
                                    "its plots older than those already processed count as late"),
            "slack": declare(self, "merge.slack", d.slack, "Plots wait this long [s, plot time] behind the "
                             "slowest radar still waited for (disorder within one radar's stream)",
                             )}
        self._refuse_unknown("merge.", {f"merge.{n}" for n in values})
        return MergeSettings(**values)

    def _refuse_unknown(self, prefix: str, known: set[str]) -> None:
        """A misspelt key under our own prefix must not be ignored silently."""
        unknown = sorted(n for n in self._parameter_overrides if n.startswith(prefix) and n not in known)
        refuse_unknown(self, unknown, known, f"unknown parameter(s) {', '.join(unknown)} "
                       f"(known: {', '.join(sorted(known))})")

    def _on_set_parameters(self, params) -> SetParametersResult:
        values = {}
        for prm in params:
            if prm.name in ("window_length", *TIMER_RANGE):
                try:
                    values[prm.name] = checked_number(prm.name, prm.value, float,
                                                      **TIMER_RANGE.get(prm.name, {"minimum": 0.0}))
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        if "window_length" in values:
            self.core.set_window_length(values["window_length"])
            self._dirty = True
        if "publish_period" in values:
            self._publish_timer.cancel()
            self._publish_timer = self.create_timer(values["publish_period"], self._on_timer)
        return SetParametersResult(successful=True)

    def _new_core(self) -> OnlineEstimator:
        """The estimator behind the event-time merge (self.input), the same path `estimate` runs."""
        core = ReferencedEstimator(self.network, self.settings, self.reference_ids) if self.reference_ids \
            else OnlineEstimator(self.network, self.settings)
        self.input = MergedEstimator(self.network, self.settings, self.merge_settings, core=core)
        return self.input.core

    # -- data -------------------------------------------------------------------------------
    def _on_references(self, raw: bytes) -> None:
        try:
            columns = cdr.decode_reference_array(raw)
        except ValueError as exc:
            self.core.reference_counts["undecodable_message"] += 1
            self.get_logger().warn(f"undecodable ReferencePlotArray: {exc}", throttle_duration_sec=5.0)
            return
        if self.core.add_reference_columns(columns.time, columns.source_id, columns.target_id, columns.x,
                                           columns.y, columns.sigma):
            self._dirty = self._unpublished = True
            self._last_update = time.monotonic()
            self._publish()

    def _queuer(self, topic: str):
        """The subscription callback of one topic: queue the bytes, nothing else (cheap per message).

        The arrival clock is the message's DDS source timestamp (the publisher's wall clock when
        it sent it), not the moment this node takes it: a backlog in the node or in its reader
        queues must not make a radar look late (publishers on other hosts: keep clocks in NTP
        sync, a skew adds to a radar's lateness). No timestamp: the time of the callback."""
        def on_message(raw: bytes, info: dict) -> None:
            now = time.time_ns()
            source = info.get("source_timestamp") or now
            self._empty_since = None
            self._note_delay(topic, now, source)
            self._queue.append((raw, source * 1e-9, topic))
            if len(self._queue) >= self._batch_messages:
                self._drain()
        return on_message

    def _take_all(self) -> None:
        """Empty every reader queue, round robin, before a batch is processed. The executor takes
        one message per ready subscription per turn, so under load the busier topics would lag
        in the reader queues, where the merge cannot see them, and look late."""
        subs = list(zip(self.subscriptions_, self._topics))
        took = False
        while subs and len(self._queue) < TAKE_LIMIT:
            now = time.time_ns()
            for sub, topic in list(subs):
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, True)
                if got is None:
                    subs.remove((sub, topic))
                    continue
                took = True
                source = got[1].get("source_timestamp") or now
                self._note_delay(topic, now, source)
                self._queue.append((got[0], source * 1e-9, topic))
        if took or self._queue:
            self._empty_since = None
        elif self._empty_since is None:
            self._empty_since = time.time_ns()

    def _arrival_now(self) -> float:
        """The arrival clock now [s]: the newest arrival plus the wall time the reader queues
        have been found empty, beyond IDLE_GRACE_NS. While messages come in it stays at their
        stamps; it runs on only when the input is idle, so an idle node drops radars as
        merge.idle() does. (The grace: a reliable writer whose samples a full reader refused
        resends them only after its heartbeat period, seconds later.)"""
        latest = self.input.merge.latest_arrival
        if not math.isfinite(latest) or self._empty_since is None:
            return latest
        return latest + max(time.time_ns() - self._empty_since - IDLE_GRACE_NS, 0) * 1e-9

    def _note_delay(self, topic: str, taken_ns: int, source_ns: int) -> None:
        """Transit time of a topic's newest message beyond its smallest (a clock skew cancels)."""
        d = taken_ns - source_ns
        self._min_delay[topic] = min(self._min_delay.get(topic, d), d)
        self._delay[topic] = d - self._min_delay[topic]

    def _behind(self) -> bool:
        """The node or its middleware is behind: a topic's newest message took > 0.5 s longer
        than its fastest (a constant network delay or clock skew cancels; a backlog in the
        reader or writer queues, or a resend, does not). Then which radars are waited for is
        not re-decided (merge freeze): their lag may sit in queues the merge cannot see."""
        if self._empty_since is not None or not self._delay:  # caught up: the queues were empty
            return False
        return max(self._delay.values()) > BEHIND_NS

    def _on_message_lost(self, info) -> None:
        self._lost_messages += int(info.total_count_change)
        self.get_logger().error(f"{info.total_count_change} plot message(s) lost by the middleware",
                                throttle_duration_sec=5.0)

    def _drain(self) -> None:
        """Decode the queued messages at once and feed them, each with its own arrival time, then
        release what the merge completed."""
        self._take_all()
        if self._queue:
            raws, arrivals, topics = zip(*self._queue)
            self._queue.clear()
            cols, counts, stamps, errors = cdr.decode_plot_arrays(list(raws))
            if errors:
                self.core.count_rejected("undecodable_message", len(errors))
                self.get_logger().warn(f"undecodable RadarPlotArray: {errors[-1]}", throttle_duration_sec=5.0)
            self._received += len(cols)
            self.input.push_messages(cols, counts, np.array(arrivals), list(topics), stamps * 1e-9)
        if self.input.release(self._arrival_now(), freeze=self._behind()):  # also when idle
            self._dirty = self._unpublished = True
            self._last_update = time.monotonic()
            self._publish()

    def _on_timer(self) -> None:
        self._publish(force=True)

    def _on_deferred(self) -> None:
        self.destroy_timer(self._deferred)
        self._deferred = None
        if self._unpublished:
            self._publish()

    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        wait = self._last_publish + self.get_parameter("min_publish_interval").value - now
        if not force and wait > 0:
            # not dropped until the next period (up to publish_period late): out as soon as allowed
            if self._deferred is None:
                self._deferred = self.create_timer(wait, self._on_deferred)
            return
        self._last_publish = now
        self._unpublished = False
        if self.core.expire():
            self._dirty = True
        solution = self.core.solve()
        self.publisher.publish(cdr.encode_bias_estimate(cdr.solution_message(solution, self.core.newest_time)))
        # The snapshot costs O(window) (tens of ms for thousands of segments): save on the
        # periodic publication only (publish_period), not on every closing message.
        if self._dirty and force:
            self._save()
            self._dirty = False

    # -- state ------------------------------------------------------------------------------
    def _resume(self) -> None:
        """Resume from the state file. A path that is not a state file of ours stops the node
        (NotAStateFile, one line, exit 2: it is never moved); a state file of ours that cannot be
        trusted (checksum, or content that does not fit) is set aside and the node starts empty."""
        try:
            state = self.state_file.load()
            if state is not None:
                self.core.restore(state)
        except NotAStateFile:
            raise
        except ValueError as exc:
            moved = self.state_file.set_aside()
            self.get_logger().error(f"state file not trusted ({str(exc)[:200]}); moved to {moved}, starting empty")
            self.core = self._new_core()
            return
        if state is not None:
            self.get_logger().info(f"resumed {self.core.segment_count} segments from {self.state_file.path}")

    def _save(self) -> None:
        if self.state_file.path is None:  # no state file: do not build the snapshot at all
            return
        try:
            self.state_file.save(self.core.snapshot())
        except OSError as exc:
            self.get_logger().error(f"cannot write state file: {exc}", throttle_duration_sec=30.0)

    def close(self) -> None:
        """Keep what was learnt: called on shutdown by spin_node."""
        if self._dirty:
            self._save()

    # -- health -----------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        stats = self.core.statistics()
        solution = self.core.solve()
        age = math.inf if self._last_update is None else time.monotonic() - self._last_update
        rejected = {f"rejected.{k}": v for k, v in sorted(stats["rejected"].items())}
        plots = diagnostic("bias_estimator: plots", DiagnosticStatus.WARN if rejected else DiagnosticStatus.OK,
                           f"{stats['accepted']} accepted, {sum(stats['rejected'].values())} rejected",
                           {"accepted": stats["accepted"], **rejected})
        segments = diagnostic("bias_estimator: segments", DiagnosticStatus.OK,
                              f"{stats['open_segments']} open, {solution.segment_count} in window",
                              {"open": stats["open_segments"], "in_window": solution.segment_count,
                               **{f"closed.{k}": v for k, v in sorted(stats["segments"].items())}})
        statuses = [plots, segments, self._estimate_health(solution, age), self._radar_health(),
                    self._input_health(stats)]
        if "references" in stats:
            statuses.append(self._reference_health(stats))
        self.diagnostics.publish(diagnostic_array(self, statuses))

    def _estimate_health(self, solution, age: float) -> DiagnosticStatus:
        """Observability of every estimated kind: `observable.<kind>` lists the radars whose
        parameter the data determine; of the time biases only τ_k − τ_l are, unless unbiased
        references pin their mean (`time_bias.mean`: held by the prior or observed). WARN
        while a radar's λ is not observable."""
        observable = [rid for rid, ok in zip(solution.radar_ids, solution.observable) if ok]
        level = DiagnosticStatus.OK if len(observable) == len(solution.radar_ids) else DiagnosticStatus.WARN
        prior = self.settings.time_bias_prior
        kinds = solution.observability(prior)
        values = {"observable": ",".join(observable) or "none",
                  "estimate": ",".join(k for k in kinds if "." not in k),
                  **{f"observable.{k}": v for k, v in kinds.items() if k != "time_bias.mean"}}
        message = f"{len(observable)}/{len(solution.radar_ids)} radars observable"
        if "time_bias.mean" in kinds:
            by_prior = kinds["time_bias.mean"] == "prior"
            values["time_bias.mean"] = (f"held by the prior time_bias_prior = {prior:g} s" if by_prior
                                        else "observed (reference reports)")
            if by_prior:
                values["observable.time_bias"] = f"differences only: {kinds['time_bias']}"
                message += "; time biases: only differences observable"
        values.update({"last_update_age_s": f"{age:.1f}", "accuracy_rad2": solution.accuracy})
        return diagnostic("bias_estimator: estimate", level, message, values)

    def _input_health(self, stats: dict) -> DiagnosticStatus:
        """Queue, merge and loss: received = accepted + rejected + held; lost messages are counted."""
        merge = self.input.merge
        now = self._arrival_now()
        late = self.input.not_waited()
        lateness = merge.lateness(now)
        level = DiagnosticStatus.WARN if (late and self.core.newest_time is not None) or self._lost_messages \
            else DiagnosticStatus.OK
        text = (f"not waited for: {', '.join(late)}; " if late else "") + \
            f"{self._lost_messages} messages lost, {merge.held} plots held, {len(self._queue)} messages queued"
        return diagnostic("bias_estimator: input", level, text, {
            "qos": qos_text(PLOT_INPUT_QOS), "lost_messages": self._lost_messages, "received_plots": self._received,
            "queued_messages": len(self._queue), "held_plots": merge.held,
            "late_plots": stats["rejected"].get("late", 0), "not_waited_for": ",".join(late) or "none",
            "max_lateness_s": self.merge_settings.max_lateness,
            **{f"lateness_s.{rid}": f"{x:.3f}" for rid, x in zip(self.network.radar_ids, lateness)}})

    @staticmethod
    def _reference_health(stats: dict) -> DiagnosticStatus:
        """Reference reports used and rejected by reason; WARN naming a source whose reports keep
        failing the gate, or aircraft set aside as steadily wrong."""
        counts, failing, aside = stats["references"], stats["failing_sources"], stats["set_aside"]
        problems = ([f"failing: {', '.join(failing)}"] if failing else []) + \
            ([f"set aside: {', '.join(sorted(aside))}"] if aside else [])
        level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        message = "; ".join(problems) or f"{counts.get('used', 0)} of {counts.get('received', 0)} reports used"
        values = {k: v for k, v in sorted(counts.items())}
        values.update({"failing_sources": ",".join(failing) or "none", "set_aside": ",".join(sorted(aside)) or "none"})
        return diagnostic("bias_estimator: references", level, message, values)

    def _radar_health(self) -> DiagnosticStatus:
        """A radar silent for several antenna turns (in plot time) while others report: WARN."""
        silent = self.core.silent_for()
        limit = np.maximum(6.0 * self.network.rotation_period, 60.0)
        quiet = [rid for rid, s, lim in zip(self.network.radar_ids, silent, limit) if s > lim]
        values = {f"silent_s.{rid}": ("never heard" if math.isinf(s) else f"{s:.1f}")
                  for rid, s in zip(self.network.radar_ids, silent)}
        heard_any = self.core.newest_time is not None
        waited = self.input.merge.decided
        quiet += [rid for rid, ok in zip(self.network.radar_ids, waited) if not ok and rid not in quiet]
        return diagnostic("bias_estimator: radars", DiagnosticStatus.WARN if quiet and heard_any else DiagnosticStatus.OK,
                          f"silent: {', '.join(quiet)}" if quiet and heard_any else "all radars reporting", values)


def main(args: list[str] | None = None) -> int:
    return spin_node(BiasEstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
