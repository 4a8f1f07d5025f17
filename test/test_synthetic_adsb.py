"""ADS-B from the simulator: `radar-bias simulate --adsb` writes reference channels that match the
core generator, and synthetic_radars publishes them on its ADS-B topic (a real node process)."""

from __future__ import annotations

import json

import numpy as np

from conftest import ROOT, requires_ros
from radar_bias_ros.cli import main
from radar_bias_ros.core.reference_sim import AdsbSettings, AdsbSimulator
from radar_bias_ros.core.simulator import Scenario, Simulator
from radar_bias_ros.io.bag import open_bag
from radar_bias_ros.io.config import load_config

CONFIG = ROOT / "config" / "novosibirsk.yaml"
START = 1.8e9


def expected(duration, share, seed, n_targets, rate=1.0, sigma=30.0):
    cfg = load_config(CONFIG, node_name="synthetic_radars")
    sim = Simulator(Scenario(cfg.network, np.zeros(len(cfg.network)), n_targets=n_targets, duration=duration,
                             seed=seed, t0=START))
    return AdsbSimulator(sim, AdsbSettings(share=share, rate=rate, sigma=sigma, seed=seed)).reports(0.0, duration)[0]


def test_simulate_writes_adsb(tmp_path, capsys):
    out = tmp_path / "bag"
    assert main(["simulate", "--config", str(CONFIG), "--duration", "200", "--out", str(out), "--seed", "3",
                 "--targets", "12", "--start-time", str(START), "--true-bias", "0,0,0,0", "--adsb", "0.5",
                 "--adsb-sigma", "25", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    refs = open_bag(out).read_references()
    want = expected(200.0, 0.5, 3, 12, sigma=25.0)
    assert summary["adsb_reports"] == len(refs) == len(want) > 0
    np.testing.assert_array_equal(refs.target_id, want.target)
    np.testing.assert_allclose(refs.x, want.x, rtol=0, atol=0)
    np.testing.assert_allclose(refs.time, want.time, atol=1e-6)
    assert set(refs.sigma) == {25.0} and set(refs.source_id) == {"ADSB"}
    truth = json.loads((out / "ground_truth.json").read_text())
    assert truth["adsb"]["reports"] == len(refs) and set(truth["adsb"]["equipped"]) == set(want.target)


@requires_ros
def test_synthetic_radars_publish_adsb():
    import rclpy
    from rclpy.node import Node

    from launch_utils import NodeProcess, wait_for
    from radar_bias_msgs.msg import RadarPlotArray, ReferencePlotArray
    from radar_bias_ros.nodes.common import PLOT_QOS

    rclpy.init()
    node = Node("adsb_listener", namespace="/adsb_test")
    got: list = []
    node.create_subscription(ReferencePlotArray, "adsb/plots", lambda m: got.extend(m.plots), PLOT_QOS)
    node.create_subscription(RadarPlotArray, "radar_plots", lambda m: None, PLOT_QOS)  # starts the clock
    want = expected(60.0, 1.0, 4, 6)
    syn = NodeProcess("synthetic_radars", [CONFIG], remaps={"__ns": "/adsb_test"}, params={
        "start_time": START, "seed": 4, "n_targets": 6, "duration": 60.0, "time_scale": 30.0,
        "true_azimuth_bias": [0.0] * 4, "adsb_share": 1.0, "wait_for_subscribers": 1})
    try:
        wait_for(lambda: len(got) >= len(want), 60.0, lambda t: rclpy.spin_once(node, timeout_sec=t),
                 "ADS-B reports", [syn])
        assert len(got) == len(want)
        assert [p.target_id for p in got] == list(want.target)
        np.testing.assert_allclose([p.x for p in got], want.x, rtol=0, atol=0)
        assert syn.stop() == 0
    finally:
        syn.kill()
        node.destroy_node()
        rclpy.try_shutdown()


def test_simulate_then_estimate_one_radar_with_adsb(tmp_path, capsys):
    """The offline route end to end: the lone radar's λ observable, within 3σ of the truth."""
    one = ROOT / "config" / "one_radar_adsb.yaml"
    out = tmp_path / "bag"
    assert main(["simulate", "--config", str(one), "--duration", "900", "--out", str(out), "--adsb", "1",
                 "--json"]) == 0
    truth = json.loads(capsys.readouterr().out)["azimuth_bias"][0]
    assert main(["estimate", str(out), "--config", str(one), "--json", "--quiet"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert est["observable"] == [True] and est["segment_count"] > 30
    assert abs(est["azimuth_bias"][0] - truth) < 3 * np.sqrt(est["covariance"][0][0])
    # without the reference reports the same plots say nothing about the lone radar
    plain = tmp_path / "plain.yaml"
    plain.write_text(one.read_text().replace('reference_ids: ["ADSB"]', "reference_ids: []"))
    assert main(["estimate", str(out), "--config", str(plain), "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["observable"] == [False]
