"""Referenced segments (ADS-B legs) count as segments that entered the window: ReferencedEstimator
returns them from add()/flush()/add_references() as it returns the plot segmenter's, so
`estimate --out` writes an estimate after each call that let any in and the live node publishes
at once (fixed seeds). The counts are checked against the estimator's own `closed` counters."""

from __future__ import annotations

import json
import time

import numpy as np

from conftest import ROOT, requires_ros
from radar_bias_ros.core.estimator import EstimatorSettings
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.reference_sim import AdsbSettings, AdsbSimulator
from radar_bias_ros.core.referenced_online import ReferencedEstimator
from radar_bias_ros.core.segmenter_config import ClosedSegment
from radar_bias_ros.core.simulator import Scenario, Simulator, scan_batches

CONFIG = ROOT / "config" / "one_radar_adsb.yaml"
TWO = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 4.0, 20), Radar("R2", 60e3, 10e3, 70.0, 0.0014, 5.0, 20)))
DURATION = 900.0


def _entered(est) -> int:
    return sum(est.closed.values())


def _live_feed(est, plots, refs, network):
    """Plots per scan sector, reports up to each batch's newest plot before it, then the rest and
    flush(): (call kind, returned list, segments that entered by the closed counters) per call."""
    calls = []

    def call(kind, fn, *args):
        before = _entered(est)
        out = fn(*args)
        calls.append((kind, out, _entered(est) - before))
        if out:  # they are the window's newest segments, in the order they entered
            assert [id(c.information) for c in out] == [id(s) for s in est.window.segments[-len(out):]]

    refs = refs[np.argsort(refs.time, kind="stable")]
    sent = 0
    for _, batch in scan_batches(plots, network, 8):
        upto = int(np.searchsorted(refs.time, batch.time.max()))
        if upto > sent:
            call("references", est.add_references, refs[np.arange(sent, upto)])
            sent = upto
        call("plots", est.add, batch)
    call("references", est.add_references, refs[np.arange(sent, len(refs))])
    call("flush", est.flush)
    return calls


def test_lone_radar_returns_its_referenced_segments_from_every_call():
    """One radar, every aircraft with ADS-B: no plot segment can close (one radar), every segment
    is referenced; each call returns exactly the segments that entered with it."""
    net = Network((TWO.radars[0],))
    sc = Scenario(net, [np.radians(0.3)], n_targets=10, duration=DURATION, area=(-150e3, 150e3, -150e3, 150e3),
                  seed=4)
    sim = Simulator(sc)
    plots, _ = next(sim.chunks(DURATION, until=DURATION))
    refs, _ = AdsbSimulator(sim, AdsbSettings(sigma=30.0, rate=1.0, seed=4)).reports(0.0, DURATION)
    est = ReferencedEstimator(net, EstimatorSettings(estimate=("azimuth_bias",)))
    calls = _live_feed(est, plots, refs, net)
    assert all(len(out) == n for _, out, n in calls)
    returned = [c for _, out, _ in calls for c in out]
    assert all(isinstance(c, ClosedSegment) and c.reason == "referenced" for c in returned)
    assert len(returned) == est.closed["referenced"] == est.window.segment_count > 30
    # the plots make most legs final (their hold has passed): add() must return them
    by_plots = sum(len(out) for kind, out, _ in calls if kind == "plots")
    assert by_plots > len(returned) // 2, (by_plots, len(returned))
    assert est.statistics()["segments"]["referenced"] == len(returned)
    targets = {c.target_id for c in returned}
    assert targets <= set(np.unique(refs.target).tolist()) and len(targets) >= 8


def test_two_radars_half_the_fleet_returns_both_kinds_in_window_order():
    """Two radars, half the aircraft with ADS-B: a call returns the plot segmenter's segments and
    the referenced ones, in the order they entered the window, none twice."""
    sc = Scenario(TWO, [np.radians(0.2), np.radians(-0.1)], n_targets=12, duration=DURATION, seed=5)
    sim = Simulator(sc)
    plots, _ = next(sim.chunks(DURATION, until=DURATION))
    refs, _ = AdsbSimulator(sim, AdsbSettings(share=0.5, seed=5)).reports(0.0, DURATION)
    est = ReferencedEstimator(TWO, EstimatorSettings(estimate=("azimuth_bias",)))
    calls = _live_feed(est, plots, refs, TWO)
    assert all(len(out) == n for _, out, n in calls)
    returned = [c for _, out, _ in calls for c in out]
    kinds = {c.reason for c in returned}
    assert "referenced" in kinds and kinds - {"referenced"}, kinds
    assert len({id(c.information) for c in returned}) == len(returned) == sum(est.closed.values())
    assert est.window.segment_count == len(returned)  # 900 s inside the default hour: none expired
    equipped = set(np.unique(refs.target).tolist())
    assert {c.target_id for c in returned if c.reason == "referenced"} <= equipped
    # within a call the closed ones come first (they enter in super().add, the legs after)
    for _, out, _ in calls:
        reasons = [c.reason == "referenced" for c in out]
        assert reasons == sorted(reasons)


def _simulate(tmp_path):
    from _helpers.replay import cli

    bag = tmp_path / "one"
    code, _, err = cli("simulate", "--config", CONFIG, "--duration", "900", "--out", bag, "--adsb", "1")
    assert code == 0, err
    return bag


def _feed_calls_that_let_segments_in(bag):
    """The command's input, fed by hand in log order (reports at or before a plot message go
    first, as the command feeds them), one message per call, then flush(): the window's segment
    count after each call that let segments in (by the closed counters)."""
    from radar_bias_ros.commands.estimate import estimator_settings
    from radar_bias_ros.core.merge import MergedEstimator, MergeSettings
    from radar_bias_ros.io.bag import open_bag
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    settings = estimator_settings(cfg.parameters)
    core = ReferencedEstimator(cfg.network, settings, cfg.parameters["reference_ids"])
    feed = MergedEstimator(cfg.network, settings, MergeSettings.from_parameters(cfg.parameters), core=core)
    reader = open_bag(bag)
    refs = list(reader.reference_messages())
    counts = []

    def call(fn, *args, **kw):
        before = _entered(core)
        fn(*args, **kw)
        if _entered(core) > before:
            counts.append(core.window.segment_count)

    def references(until):
        while refs and refs[0][1] <= until:
            c = refs.pop(0)[2]
            call(core.add_reference_columns, c.time, c.source_id, c.target_id, c.x, c.y, c.sigma)

    for m in reader.plot_messages():
        references(m.log_time_ns)
        p = m.plots
        call(feed.add_columns, p.time, p.radar_id, p.target_id, p.range, p.azimuth, arrival=m.log_time_ns * 1e-9,
             source=m.topic, stamp=p.header_stamp_ns * 1e-9)
    references(np.inf)
    call(feed.flush)
    return counts, core.solve()


def test_estimate_out_writes_the_referenced_segments(tmp_path):
    """One radar + ADS-B: every segment is referenced. --out holds one estimate per feed call that
    let segments in (none twice), the last equal to the --json estimate."""
    from mcap.reader import make_reader

    from _helpers.replay import cli
    from radar_bias_ros.io import cdr

    bag = _simulate(tmp_path)
    code, out, err = cli("estimate", bag, "--config", CONFIG, "--json", "--quiet")
    assert code == 0, err
    final = json.loads(out)
    code, out, err = cli("estimate", bag, "--config", CONFIG, "--quiet", "--out", tmp_path / "est")
    assert code == 0, err
    (written,) = (tmp_path / "est").glob("*.mcap")
    with open(written, "rb") as f:
        msgs = [(msg.log_time, cdr.decode_bias_estimate(msg.data)) for _, _, msg in make_reader(f).iter_messages()]
    assert f"wrote {len(msgs)} estimates" in out
    expected, solution = _feed_calls_that_let_segments_in(bag)
    assert final["segment_count"] == solution.segment_count > 60
    segments = [m.segment_count for _, m in msgs]
    assert segments == expected, (len(segments), len(expected))
    assert len(msgs) > 30 and segments == sorted(set(segments))  # no estimate without a new segment
    times = [t for t, _ in msgs]
    assert times == sorted(times) and all(t == m.stamp_ns for t, m in msgs)
    last = msgs[-1][1]
    assert last.segment_count == final["segment_count"] and last.observable[0]
    np.testing.assert_array_equal(last.azimuth_bias, final["azimuth_bias"])
    np.testing.assert_array_equal(last.covariance, np.array(final["covariance"], dtype=float))
    assert last.plot_count == final["plot_count"]


@requires_ros
def test_node_publishes_when_referenced_segments_enter():
    """The live node, its periodic publication an hour apart: the estimates it publishes while
    one radar + ADS-B play come from referenced segments entering, one step at a time."""
    import rclpy
    from rclpy.node import Node

    from launch_utils import NodeProcess, wait_for
    from radar_bias_msgs.msg import BiasEstimate
    from radar_bias_ros.nodes.common import LATCHED_QOS

    rclpy.init()
    ns = "/referenced_output"
    node = Node("listener", namespace=ns)
    estimates: list = []
    node.create_subscription(BiasEstimate, "bias_estimate", estimates.append, LATCHED_QOS)
    est = NodeProcess("bias_estimator", [CONFIG], remaps={"__ns": ns}, params={"publish_period": 3600.0})
    syn = NodeProcess("synthetic_radars", [CONFIG], remaps={"__ns": ns}, params={
        "start_time": 1.8e9, "duration": 900.0, "time_scale": 60.0, "wait_for_subscribers": 1})
    procs = [est, syn]
    try:
        spin = lambda t: rclpy.spin_once(node, timeout_sec=t)  # noqa: E731
        t0 = time.monotonic()
        wait_for(lambda: len({m.segment_count for m in estimates} - {0}) >= 20, 90.0, spin,
                 "estimates as referenced segments enter", procs)
        elapsed = time.monotonic() - t0
        counts = [m.segment_count for m in estimates]
        # at most the start-up estimate comes from the timer (the next is an hour away)
        assert elapsed < 3600 and counts == sorted(counts) and counts[-1] >= 20, counts
        assert sum(1 for c in counts if c == 0) <= 1
        for p in procs:
            assert p.stop() == 0, p.output()[-2000:]
    finally:
        for p in procs:
            p.kill()
        node.destroy_node()
        rclpy.try_shutdown()
