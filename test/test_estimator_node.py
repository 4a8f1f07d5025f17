"""Launch-style tests of the live estimator (issue 3): real node processes talking over DDS.

synthetic_radars and bias_estimator run as child processes with the Novosibirsk parameter
file; this test process listens to the latched bias_estimate. Simulated time runs fast.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from conftest import ROOT, requires_ros

pytestmark = requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"
START = 1.8e9
TRUE_BIAS = np.array([0.005236, -0.003491, 0.004363, -0.006109])  # as in the config file


@pytest.fixture
def ros():
    import rclpy
    from rclpy.node import Node

    from radar_bias_msgs.msg import BiasEstimate
    from radar_bias_ros.nodes.common import LATCHED_QOS

    rclpy.init()
    node = Node("estimator_test_listener")
    node.estimates = []
    node.create_subscription(BiasEstimate, "bias_estimate", node.estimates.append, LATCHED_QOS)
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def spin(node):
    import rclpy
    return lambda t: rclpy.spin_once(node, timeout_sec=t)


def solution_of(msg):
    m = len(msg.radar_ids)
    cov = np.asarray(msg.covariance, dtype=float).reshape(m, m)
    return np.asarray(msg.azimuth_bias, dtype=float), np.sqrt(np.diag(cov))


def stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def run_scenario(ros, tmp_path, *, duration, n_targets=30, turn_fraction=0.0, seed=5, extra=None,
                 estimator_params=None):
    """Publish a scenario into a fresh estimator; returns (estimator process, last estimate)."""
    from launch_utils import NodeProcess, wait_for

    est = NodeProcess("bias_estimator", [CONFIG], params={"state_file": str(tmp_path / "state.json"),
                                                          **(estimator_params or {})})
    syn = NodeProcess("synthetic_radars", [CONFIG], params={
        "time_scale": 120.0, "duration": duration, "start_time": START, "seed": seed, "n_targets": n_targets,
        "turn_fraction": turn_fraction, "wait_for_subscribers": 1, **(extra or {})})
    try:
        end = START + duration - 20.0
        wait_for(lambda: ros.estimates and stamp(ros.estimates[-1]) >= end and ros.estimates[-1].segment_count,
                 timeout=duration / 120.0 + 60.0, spin=spin(ros), what="the estimate at the end of the run",
                 procs=[est, syn])
    except BaseException:
        est.stop()
        raise
    finally:
        syn.stop()
    return est, ros.estimates[-1]


def reference_sigma(duration, seed, n_targets, turn_fraction, t_from, t_to):
    """σ_k from the GLS over the true straight legs of the same plots (the yardstick, _oracle)."""
    from _oracle import true_leg_sigma
    from radar_bias_ros.core.simulator import Scenario, simulate
    from radar_bias_ros.io.config import load_network
    from radar_bias_ros.nodes.synthetic_radars import CHUNK

    net = load_network(CONFIG)
    scenario = Scenario(net, TRUE_BIAS, n_targets=n_targets, duration=duration, seed=seed,
                        turn_fraction=turn_fraction, t0=START)
    plots, truth = simulate(scenario, chunk_duration=CHUNK)
    # the node has not closed the legs still being flown at t_to: the oracle leaves them out too
    from radar_bias_ros.core.model import DEFAULT_ESTIMATE  # the node's model
    return true_leg_sigma(net, plots, truth, t_from, t_to, ended_by=t_to, kinds=DEFAULT_ESTIMATE)


@pytest.mark.parametrize("turn_fraction", [0.0, 0.3])
def test_converges_within_3_sigma_with_honest_sigma(ros, tmp_path, turn_fraction):
    duration, seed, n = 900.0, 5, 30
    est, msg = run_scenario(ros, tmp_path, duration=duration, turn_fraction=turn_fraction, seed=seed, n_targets=n)
    try:
        lam, sigma = solution_of(msg)
        assert all(msg.observable)
        assert np.all(np.abs(lam - TRUE_BIAS) < 3 * sigma), (lam - TRUE_BIAS) / sigma
        ref = reference_sigma(duration, seed, n, turn_fraction, START, stamp(msg) + 1e-6)
        ratio = sigma / ref
        # below 0.95: plots in turns were taken as straight; above 1.15: good legs were thrown away
        assert np.all((ratio >= 0.95) & (ratio <= 1.15)), ratio
    finally:
        est.stop()


def test_restarted_estimator_resumes_from_state_file(ros, tmp_path):
    from launch_utils import NodeProcess, wait_for

    est, before = run_scenario(ros, tmp_path, duration=300.0, n_targets=20)
    wait_for(lambda: (tmp_path / "state.json").exists(), 10, spin(ros), "the state file", [est])
    time.sleep(1.5)  # the last periodic publication has saved the last closed segments
    before = ros.estimates[-1]
    est.stop(signal.SIGKILL)
    spin(ros)(1.0)  # drain what the killed node had sent
    ros.estimates.clear()
    again = NodeProcess("bias_estimator", [CONFIG], params={"state_file": str(tmp_path / "state.json")})
    try:
        wait_for(lambda: "resumed" in again.output() and bool(ros.estimates), 20, spin(ros),
                 "the resumed estimate", [again])
        after = ros.estimates[-1]
        assert after.segment_count == before.segment_count > 0
        assert after.plot_count == before.plot_count
        assert list(after.azimuth_bias) == list(before.azimuth_bias)
        assert list(after.covariance) == list(before.covariance)
        assert "resumed" in again.output()
    finally:
        again.stop()


def test_corrupt_state_file_is_set_aside(ros, tmp_path):
    from launch_utils import NodeProcess, wait_for

    state = tmp_path / "state.json"
    state.write_text('{"format": "radar_bias_ros.state", "version": 1, "sha256": "00", "payload": {}}')
    est = NodeProcess("bias_estimator", [CONFIG], params={"state_file": str(state)})
    try:
        wait_for(lambda: bool(ros.estimates), 20, spin(ros), "an estimate", [est])
        assert ros.estimates[-1].segment_count == 0
        assert not any(ros.estimates[-1].observable)
        assert list(tmp_path.glob("state.json.corrupt-*")), "the bad file is kept aside for inspection"
        assert "not trusted" in est.output()
    finally:
        est.stop()


def test_restarting_the_publisher_does_not_disturb_the_estimator(ros, tmp_path):
    from launch_utils import NodeProcess, wait_for

    est = NodeProcess("bias_estimator", [CONFIG])
    common = {"time_scale": 120.0, "n_targets": 20, "wait_for_subscribers": 1}
    syn = NodeProcess("synthetic_radars", [CONFIG], params={**common, "start_time": START, "seed": 7,
                                                            "duration": 1200.0})
    try:
        wait_for(lambda: ros.estimates and stamp(ros.estimates[-1]) > START + 400, 40, spin(ros),
                 "estimates from the first publisher", [est, syn])
        syn.kill()  # mid-run, no goodbye
        first = ros.estimates[-1]
        syn = NodeProcess("synthetic_radars", [CONFIG], params={
            **common, "start_time": stamp(first) + 60.0, "seed": 8, "duration": 600.0})
        wait_for(lambda: stamp(ros.estimates[-1]) > stamp(first) + 500, 40, spin(ros),
                 "estimates from the restarted publisher", [est, syn])
        last = ros.estimates[-1]
        assert last.segment_count > first.segment_count
        lam, sigma = solution_of(last)
        assert np.all(np.abs(lam - TRUE_BIAS) < 3 * sigma)
        assert est.alive()
    finally:
        syn.stop()
        est.stop()


def test_window_length_changes_at_run_time_and_bad_values_are_refused(ros, tmp_path):
    """A shorter window takes effect on the running estimate: old segments leave it."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from launch_utils import NodeProcess, wait_for

    est = NodeProcess("bias_estimator", [CONFIG])
    syn = NodeProcess("synthetic_radars", [CONFIG], params={
        "time_scale": 60.0, "duration": 1500.0, "start_time": START, "seed": 9, "n_targets": 20,
        "wait_for_subscribers": 1})
    client = ros.create_client(SetParameters, "/bias_estimator/set_parameters")
    try:
        wait_for(client.service_is_ready, 20, spin(ros), "the parameter service", [est])

        def set_window(value: float):
            req = SetParameters.Request(parameters=[Parameter(name="window_length", value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
            from radar_bias_ros.nodes.service import call_service

            return call_service(ros, client, req, timeout=30.0).results[0]

        bad = set_window(-5.0)
        assert not bad.successful and "window_length" in bad.reason
        wait_for(lambda: ros.estimates and stamp(ros.estimates[-1]) > START + 700, 60, spin(ros),
                 "700 s of estimates in the default window", [est, syn])
        before = ros.estimates[-1]
        assert set_window(120.0).successful
        wait_for(lambda: stamp(ros.estimates[-1]) > stamp(before) + 200, 60, spin(ros),
                 "estimates after the window change", [est, syn])
        after = ros.estimates[-1]
        # 120 s of 20 aircraft's segments (each ≤ a few minutes long) against the 700 s before
        assert 0 < after.segment_count < 0.5 * before.segment_count, (before.segment_count, after.segment_count)
    finally:
        syn.stop()
        est.stop()


def test_a_radar_that_falls_silent_is_reported(ros, tmp_path):
    """Plots of one radar stop: its information stays until it expires, /diagnostics names it."""
    from diagnostic_msgs.msg import DiagnosticArray

    from launch_utils import NodeProcess, wait_for
    from radar_bias_msgs.msg import RadarPlotArray
    from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.config import load_network
    from radar_bias_ros.nodes.common import PLOT_QOS

    net = load_network(CONFIG)
    plots, _ = simulate(Scenario(net, TRUE_BIAS, n_targets=10, duration=400.0, seed=3, t0=START))
    ids = np.array(net.radar_ids)
    status = {}
    ros.create_subscription(DiagnosticArray, "/diagnostics", lambda m: status.update(
        {s.name: s for s in m.status}), 10)
    pub = ros.create_publisher(RadarPlotArray, "radar_plots", PLOT_QOS)
    est = NodeProcess("bias_estimator", [CONFIG])
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 20, spin(ros), "the estimator", [est])
        for k, batch in scan_batches(plots, net):
            if k == 2 and batch.time[0] > START + 200.0:
                continue  # EAST_225 falls silent after 200 s
            pub.publish(cdr.encode_plot_array(cdr.seconds_to_ns(batch.time), ids[batch.radar], batch.target,
                                              batch.range, batch.azimuth))
            spin(ros)(0.0)
        wait_for(lambda: "silent: EAST_225" in getattr(status.get("bias_estimator: radars"), "message", ""),
                 20, spin(ros), "the silent radar in /diagnostics", [est])
        assert est.alive()
        # observability of every estimated kind (the default: all four), never hidden
        estimate = status["bias_estimator: estimate"]
        values = {kv.key: kv.value for kv in estimate.values}
        assert values["estimate"] == "azimuth_bias,range_bias,range_gain,time_bias"
        assert values["observable.azimuth_bias"] == values["observable"] != "none"
        for kind in ("range_bias", "range_gain"):
            assert set(values[f"observable.{kind}"].split(",")) <= set(net.radar_ids), values
        assert values["observable.time_bias"].startswith("differences only: ")
        assert values["time_bias.mean"] == "held by the prior time_bias_prior = 1 s"
        assert "only differences observable" in estimate.message
    finally:
        est.stop()
