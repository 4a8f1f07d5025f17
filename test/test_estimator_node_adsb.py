"""bias_estimator with reference_ids: one synthetic radar plus ADS-B over DDS (real processes);
the lone radar's azimuth bias becomes observable, within 3σ of the truth."""

from __future__ import annotations

import numpy as np

from conftest import ROOT, requires_ros

pytestmark = requires_ros
CONFIG = ROOT / "config" / "one_radar_adsb.yaml"
START = 1.8e9
TRUE = 0.005236


def test_one_radar_with_adsb_over_dds():
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from launch_utils import NodeProcess, wait_for
    from radar_bias_msgs.msg import BiasEstimate
    from radar_bias_ros.nodes.common import LATCHED_QOS

    rclpy.init()
    ns = "/one_radar_adsb"
    node = Node("listener", namespace=ns)
    estimates: list = []
    status: dict = {}

    def on_diag(msg):
        for s in msg.status:
            status[s.name] = {"level": s.level, "message": s.message, **{kv.key: kv.value for kv in s.values}}

    node.create_subscription(BiasEstimate, "bias_estimate", estimates.append, LATCHED_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    est = NodeProcess("bias_estimator", [CONFIG], remaps={"__ns": ns})
    syn = NodeProcess("synthetic_radars", [CONFIG], remaps={"__ns": ns}, params={
        "start_time": START, "duration": 900.0, "time_scale": 60.0, "wait_for_subscribers": 1})
    procs = [est, syn]
    try:
        spin = lambda t: rclpy.spin_once(node, timeout_sec=t)  # noqa: E731
        wait_for(lambda: estimates and estimates[-1].observable and estimates[-1].observable[0]
                 and estimates[-1].segment_count >= 30, 90.0, spin, "an observable estimate", procs)
        wait_for(lambda: "bias_estimator: references" in status, 10.0, spin, "reference diagnostics", procs)
        last = estimates[-1]
        sigma = float(np.sqrt(last.covariance[0]))
        assert abs(last.azimuth_bias[0] - TRUE) < 3 * sigma and sigma < 1e-4
        ref = status["bias_estimator: references"]
        assert int(ref["used"]) > 1000 and ref["failing_sources"] == "none"
        # bad reference input is counted, never fatal, and leaves the estimate alone
        from radar_bias_msgs.msg import ReferencePlotArray
        from radar_bias_ros.io import cdr
        from radar_bias_ros.nodes.common import PLOT_QOS

        pub = node.create_publisher(ReferencePlotArray, "adsb/plots", PLOT_QOS)
        wait_for(lambda: pub.get_subscription_count() >= 1, 10.0, spin, "the estimator's subscription", procs)
        pub.publish(b"\x00\x01\x00\x00\xff\xff")  # truncated CDR
        pub.publish(cdr.encode_reference_array([int(START * 1e9)] * 3, ["ADSB", "ADSB", "SPOOF"], ["A", "B", "C"],
                                               [float("nan"), 1.0, 1.0], [0.0, 1.0, 1.0], [30.0, 0.0, 30.0]))
        wait_for(lambda: int(status["bias_estimator: references"].get("undecodable_message", 0)) == 1
                 and int(status["bias_estimator: references"].get("non_finite", 0)) == 1, 10.0, spin,
                 "bad reference input counted", procs)
        bad = status["bias_estimator: references"]
        assert int(bad["bad_sigma"]) == 1 and int(bad["unknown_source"]) == 1
        assert est.alive()
        for p in procs:
            assert p.stop() == 0, p.output()[-2000:]
    finally:
        for p in procs:
            p.kill()
        node.destroy_node()
        rclpy.try_shutdown()
