"""Bad input to the live estimator (issue 3): the node survives, counts every rejection by reason,
and its estimate equals the clean run's, exactly.

The test process is the plot publisher (raw CDR on `radar_plots`, PLOT_QOS, paced). The expected
estimate is built in-process: the clean message sequence fed to an OnlineEstimator with the node's
settings (config/novosibirsk.yaml, bias_estimator section), message by message in publish order.
The same in-process estimator fed the bad sequence gives the exact rejection counts the node must
report, and must itself end where the clean run ends (the core's invariance, checked first so a
failure points at the core or at the node).
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pytest

from conftest import ROOT, requires_ros

pytestmark = requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"
START = 1.8e9
TRUE_BIAS = np.array([0.005236, -0.003491, 0.004363, -0.006109])  # as in the config file
SECTORS = 4             # RadarPlotArray messages per antenna revolution
RATE = 800.0            # published messages per wall second (the node takes ~0.3 ms each)
TWO_PI = 2.0 * np.pi
NS = 1_000_000_000


# --------------------------------------------------------------------------- message sequences

def settings_and_network():
    from radar_bias_ros.core.estimator import EstimatorSettings
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    return EstimatorSettings.from_parameters(cfg.parameters), cfg.network


def clean_messages(duration: float, n_targets: int, seed: int, gross: float = 0.0):
    """Simulated plots as the radars send them: one CDR RadarPlotArray per radar per scan sector.

    Returns (messages, plots, truth): messages in publish order.
    """
    from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate
    from radar_bias_ros.io import cdr

    _, net = settings_and_network()
    plots, truth = simulate(Scenario(net, TRUE_BIAS, n_targets=n_targets, duration=duration, seed=seed,
                                     gross_error_probability=gross, t0=START), chunk_duration=30.0)
    messages = [cdr.encode_plot_array(cdr.seconds_to_ns(b.time), np.full(len(b), net.radar_ids[k]), b.target,
                                      b.range, b.azimuth) for k, b in scan_batches(plots, net, SECTORS)]
    return messages, plots, truth


@functools.cache
def clean_run(duration: float, n_targets: int, seed: int):
    """clean_messages and their reference(), built once per scenario: both stamps of the bad-input
    test start from the same clean sequence (≈ 3.4 CPU-s), and the reference is only read after."""
    clean, _, _ = clean_messages(duration, n_targets, seed)
    return clean, reference(clean)


def reference(messages: list[bytes]):
    """The node's input path fed like the node feeds it (nodes/estimator.py _drain: core.merge's
    MergedEstimator, arrival at the publish times), left idle at the end; its OnlineEstimator."""
    from radar_bias_ros.core.merge import MergedEstimator
    from radar_bias_ros.io import cdr

    settings, net = settings_and_network()
    feed = MergedEstimator(net, settings)
    for i, raw in enumerate(messages):
        try:
            c = cdr.decode_plot_array(raw)
        except ValueError:
            feed.core.count_rejected("undecodable_message", 1)
            continue
        feed.add_columns(c.time, c.radar_id, c.target_id, c.range, c.azimuth, arrival=i / RATE,
                         source="radar_plots", stamp=c.header_stamp_ns * 1e-9)
    feed.idle()
    feed.core.expire()
    return feed.core


@dataclass
class Plot:
    """One plot as published: stamp [ns], ids, range [m], azimuth [rad]."""

    stamp_ns: int
    radar_id: str
    target_id: str
    range: float
    azimuth: float


def plots_of(raw: bytes) -> list[Plot]:
    from radar_bias_ros.io import cdr

    c = cdr.decode_plot_array(raw)
    return [Plot(int(s), str(r), str(t), float(g), float(a))
            for s, r, t, g, a in zip(c.stamp_ns, c.radar_id, c.target_id, c.range, c.azimuth)]


def encode(plots: list[Plot], header_stamp_ns: int) -> bytes:
    from radar_bias_ros.io import cdr

    return cdr.encode_plot_array([p.stamp_ns for p in plots], [p.radar_id for p in plots],
                                 [p.target_id for p in plots], [p.range for p in plots],
                                 [p.azimuth for p in plots], header_stamp_ns=header_stamp_ns)


def bad_plots(p: Plot, future: float) -> dict[str, list[Plot]]:
    """Malformed variants of a real plot p, by the rejection reason the node must count
    (future: how far ahead [s] the bogus stamp is)."""
    def v(**kw):
        return Plot(**{**p.__dict__, **kw})
    return {
        "non_finite": [v(range=np.nan), v(azimuth=np.nan), v(range=np.inf), v(azimuth=-np.inf)],
        "bad_range": [v(range=-p.range), v(range=0.0)],
        "bad_azimuth": [v(azimuth=-0.01), v(azimuth=TWO_PI), v(azimuth=7.0)],
        "unknown_radar": [v(radar_id="NOT_A_RADAR"), v(radar_id="")],
        "no_target": [v(target_id="")],
        "time_jump": [v(stamp_ns=p.stamp_ns + int(future * NS))],   # a bogus stamp
    }


def garbage(clean: bytes, rng: np.random.Generator) -> list[bytes]:
    """Byte strings that are not a RadarPlotArray (each one undecodable message).

    Not the empty string: a zero-length payload stalls the publisher's reliable stream in the
    DDS layer before it reaches the node (test_empty_payload_stalls_the_stream_in_dds).
    """
    from radar_bias_ros.io import cdr

    huge_count = bytes(clean[:4 + 8 + 4 + 1]) + b"\x00\x00\x00" + (0x0FFFFFFF).to_bytes(4, "little")
    return [rng.bytes(64), b"\x00", b"\x00\x01", clean[:len(clean) // 2], clean[:-9], huge_count,
            b"\x01\x01\x00\x00" + clean[4:],                         # big-endian encapsulation claimed
            cdr.encode_plot(int(START * NS), "EAST_225", "3C660C", 1e5, 1.0)]  # a RadarPlot, not an array


def bad_feed(clean: list[bytes], future: float = 1e6, seed: int = 11, every: int = 40, start: int = 240):
    """The clean sequence with bad input interleaved every `every` messages from `start` on.

    Alternates bad-only messages (one kind each) and clean messages with bad plots mixed in at
    random places. Also re-sends the previous message whole (exact duplicates), a message from
    ~100 s earlier (stale, out of order, known targets) and garbage bytes. Nothing is injected in
    the last minute of plot time: plots there still wait in the reorder window at the end, so
    their duplicates would not be counted yet.
    Returns (messages, injected): injected counts the rejections by reason.
    """
    rng = np.random.default_rng(seed)
    from radar_bias_ros.io import cdr

    stamps = [int(cdr.decode_plot_array(m).header_stamp_ns) for m in clean]
    out, injected, turn = [], Counter(), 0
    for i, raw in enumerate(clean):
        if i < start or (i - start) % every or stamps[i] > stamps[-1] - 60 * NS:
            out.append(raw)
            continue
        good = plots_of(raw)
        bad = bad_plots(good[len(good) // 2], future)
        if turn % 2 == 0:   # bad plots mixed into the clean message, clean order kept
            extra = [q for kind in bad.values() for q in kind] + [good[0]]   # + an exact duplicate
            pos = np.sort(rng.integers(0, len(good) + 1, len(extra)))
            mixed = list(good)
            for k, (j, q) in enumerate(zip(pos, extra)):
                mixed.insert(int(j) + k, q)
            out.append(encode(mixed, stamps[i]))
            injected.update({kind: len(qs) for kind, qs in bad.items()})
            injected["duplicate"] += 1
        else:               # the clean message, then bad-only messages of each kind
            out.append(raw)
            for kind, qs in bad.items():
                out.append(encode(qs, stamps[i]))
                injected[kind] += len(qs)
            out.append(raw)                                   # all of it again: exact duplicates
            injected["duplicate"] += len(good)
            old = next(j for j in range(i, -1, -1) if stamps[j] <= stamps[i] - 100 * NS)
            out.append(clean[old])                            # 100 s old: stale, late for the merge
            injected["late"] += len(plots_of(clean[old]))
            junk = garbage(raw, rng)
            out.extend(junk)
            injected["undecodable_message"] += len(junk)
        turn += 1
    return out, injected


# --------------------------------------------------------------------------- ROS side

@pytest.fixture
def ros():
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from radar_bias_msgs.msg import BiasEstimate, RadarPlotArray
    from radar_bias_ros.nodes.common import DIAGNOSTICS_QOS, LATCHED_QOS, PLOT_QOS

    rclpy.init()
    node = Node("bad_input_test")
    node.estimates, node.plot_stats = [], []
    node.create_subscription(BiasEstimate, "bias_estimate", node.estimates.append, LATCHED_QOS)

    def on_diagnostics(msg):
        for s in msg.status:
            if s.name == "bias_estimator: plots":
                node.plot_stats.append({kv.key: int(kv.value) for kv in s.values})
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    node.plots = node.create_publisher(RadarPlotArray, "radar_plots", PLOT_QOS)
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def spin(node):
    import rclpy
    return lambda t: rclpy.spin_once(node, timeout_sec=t)


def publish(ros, messages: list[bytes], est, rate: float = RATE) -> None:
    """Publish raw CDR messages at `rate` per wall second once the node's subscription matched."""
    from launch_utils import wait_for

    wait_for(lambda: ros.plots.get_subscription_count() >= 1 and bool(ros.estimates), 30, spin(ros),
             "the estimator's plot subscription", [est])
    t0 = time.monotonic()
    for i, raw in enumerate(messages):
        ahead = t0 + i / rate - time.monotonic()
        if ahead > 0:
            spin(ros)(ahead)
        ros.plots.publish(raw)
        if not est.alive():
            raise AssertionError(f"bias_estimator exited at message {i}:\n{est.output()[-3000:]}")


def expected_stats(est) -> dict[str, int]:
    """The diagnostics 'bias_estimator: plots' values the node must report (nodes/estimator.py)."""
    stats = est.statistics()
    return {"accepted": stats["accepted"], **{f"rejected.{k}": v for k, v in stats["rejected"].items() if v}}


def final_estimate(ros, est, want: dict[str, int], timeout: float = 60.0):
    """Wait until the node's counters reach `want`, then return a bias_estimate published after that."""
    from launch_utils import wait_for

    try:
        wait_for(lambda: bool(ros.plot_stats) and ros.plot_stats[-1] == want, timeout, spin(ros),
                 "the node's counters", [est])
    except AssertionError as exc:
        got = ros.plot_stats[-1] if ros.plot_stats else None
        raise AssertionError(f"diagnostics {got} != expected {want}\n{exc}") from None
    n = len(ros.estimates)
    wait_for(lambda: len(ros.estimates) >= n + 2, 10, spin(ros), "periodic estimates", [est])
    return ros.estimates[-1]


def assert_same_estimate(msg, ref) -> None:
    """The BiasEstimate equals the in-process solution bit for bit (NaN where not observable)."""
    sol = ref.solve()
    np.testing.assert_array_equal(np.asarray(msg.azimuth_bias), np.asarray(sol.azimuth_bias))
    np.testing.assert_array_equal(np.asarray(msg.covariance), np.asarray(sol.covariance).ravel())
    assert list(msg.observable) == [bool(b) for b in sol.observable]
    assert (msg.segment_count, msg.plot_count) == (sol.segment_count, sol.plot_count)
    assert msg.accuracy == sol.accuracy or (np.isnan(msg.accuracy) and np.isnan(sol.accuracy))


def assert_same_estimate_core(got, want) -> None:
    """Two in-process OnlineEstimators end in the same estimate, bit for bit."""
    a, b = got.solve(), want.solve()
    np.testing.assert_array_equal(a.azimuth_bias, b.azimuth_bias)
    np.testing.assert_array_equal(a.covariance, b.covariance)
    assert (a.segment_count, a.plot_count) == (b.segment_count, b.plot_count)
    assert got.newest_time == want.newest_time


def start_estimator(tmp_path):
    from launch_utils import NodeProcess

    return NodeProcess("bias_estimator", [CONFIG], params={"state_file": str(tmp_path / "state.json")})


# --------------------------------------------------------------------------- tests

# A stamp minutes ahead once made its aircraft's next clean plots look out of order (λ̂ moved by
# ~1.4 σ); the estimator's max_time_jump guard (60 s) now rejects both.
@pytest.mark.parametrize("future", [1e6, 300.0], ids=["stamp_11_days_ahead", "stamp_300_s_ahead"])
def test_bad_input_is_counted_and_leaves_the_estimate_unchanged(ros, tmp_path, future):
    clean, want = clean_run(duration=900.0, n_targets=30, seed=5)
    dirty, injected = bad_feed(clean, future)
    got = reference(dirty)
    # the core first: the bad sequence ends exactly where the clean one does
    assert_same_estimate_core(got, want)
    stats = expected_stats(got)
    for kind, n in injected.items():
        assert stats.get(f"rejected.{kind}") == n, (kind, n, stats)
    assert stats["accepted"] == expected_stats(want)["accepted"]
    assert want.solve().segment_count > 100 and all(want.solve().observable)

    est = start_estimator(tmp_path)
    try:
        publish(ros, dirty, est)
        msg = final_estimate(ros, est, stats)
        assert est.alive()
        assert_same_estimate(msg, want)
        assert msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec == pytest.approx(want.newest_time, abs=1e-6)
        for kind in injected:
            assert ros.plot_stats[-1][f"rejected.{kind}"] > 0, kind
    finally:
        est.stop()


def test_gross_errors_are_counted_as_outliers_and_the_estimate_stays_within_3_sigma(ros, tmp_path):
    clean, plots, truth = clean_messages(duration=900.0, n_targets=30, seed=5, gross=0.02)
    want = reference(clean)
    est = start_estimator(tmp_path)
    try:
        publish(ros, clean, est)
        msg = final_estimate(ros, est, expected_stats(want))
        assert est.alive()
        assert_same_estimate(msg, want)
        m = len(msg.radar_ids)
        lam = np.asarray(msg.azimuth_bias)
        sigma = np.sqrt(np.diag(np.asarray(msg.covariance).reshape(m, m)))
        assert all(msg.observable)
        assert np.all(np.abs(lam - TRUE_BIAS) < 3 * sigma), (lam - TRUE_BIAS) / sigma
        outliers = ros.plot_stats[-1].get("rejected.outlier", 0)
        assert outliers >= 0.5 * int(truth.gross.sum()), (outliers, int(truth.gross.sum()))
    finally:
        est.stop()


@pytest.mark.skip(reason=(
    "known DDS-layer fault, not ours (rmw_fastrtps_cpp, Fast DDS 2.14.5, Jazzy): publishing a "
    "zero-length serialized message stalls that writer's reliable stream to a subscriber in another "
    "process; nothing it publishes afterwards is delivered (a new writer still is), so the node "
    "never sees the bytes. Kept as a skip, not a strict xfail, so that a fixed DDS does not fail "
    "the suite; run it by hand (remove the mark) after a DDS upgrade: it should then pass."))
def test_empty_payload_stalls_the_stream_in_dds(ros, tmp_path):
    clean, _, _ = clean_messages(duration=120.0, n_targets=10, seed=2)
    want = reference(clean)
    half = len(clean) // 2
    est = start_estimator(tmp_path)
    try:
        publish(ros, clean[:half] + [b""] + clean[half:], est)
        stats = expected_stats(want)
        stats["rejected.undecodable_message"] = 1
        final_estimate(ros, est, stats, timeout=5.0)
    finally:
        est.stop()
