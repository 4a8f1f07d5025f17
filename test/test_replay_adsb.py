"""`radar-bias replay` of a bag with ADS-B feeds a live bias_estimator its plots and reference
reports; `radar-bias record --reference-topics` keeps them (real processes over DDS)."""

from __future__ import annotations

import json

import numpy as np
from _helpers.replay import Listener, cli, replay_to_node_and_recorder, stamp_ns, start_recorder, stop_recorder
from conftest import ROOT, requires_ros

from radar_bias_ros.io.bag import open_bag

pytestmark = requires_ros
CONFIG = ROOT / "config" / "one_radar_adsb.yaml"


def test_replay_and_record_with_references(tmp_path):
    from launch_utils import NodeProcess, wait_for

    bag = tmp_path / "one"
    code, _, err = cli("simulate", "--config", CONFIG, "--duration", "900", "--out", bag, "--adsb", "1",
                        "--adsb-topic", "/adsb/plots")
    assert code == 0, err
    code, out, err = cli("estimate", bag, "--config", CONFIG, "--json", "--quiet", "--no-flush")
    assert code == 0, err
    offline = json.loads(out)
    last_stamp = int(open_bag(bag).read_columns().stamp_ns.max())
    estimator = NodeProcess("bias_estimator", params_files=[CONFIG])
    recorded = tmp_path / "recorded"
    recorder = start_recorder(recorded, "--topics", "radar_plots", "--reference-topics", "adsb/plots")
    listener = None
    try:
        replay_to_node_and_recorder(bag, "5000", estimator)
        listener = Listener()
        # the event-time merge holds the newest seconds of plot time as `estimate --no-flush` does:
        # wait until the node is idle past its grace + merge.max_lateness, then compare
        wait_for(lambda: listener.last is not None and abs(listener.last.segment_count - offline["segment_count"]) <= 3
                 and stamp_ns(listener.last) > last_stamp - 30 * 10**9,
                 30.0, listener.spin, "bias_estimate near the end of the log", [estimator])
        listener.spin_for(11.5)
        live = listener.last
        assert live.observable[0] and offline["observable"] == [True]
        sigma = float(np.sqrt(offline["covariance"][0][0]))
        # two topics: the node takes them in arrival order, not exactly log order (plots of an
        # aircraft may come before its first report), so close to the offline estimate, not equal
        assert abs(live.azimuth_bias[0] - offline["azimuth_bias"][0]) < 0.5 * sigma
        assert abs(live.segment_count - offline["segment_count"]) <= 3
    finally:
        if listener is not None:
            listener.close()
        stop_recorder(recorder)
        estimator.stop()
    assert len(open_bag(recorded).read_references()) == len(open_bag(bag).read_references())
