"""`radar-bias replay` of a bag with ADS-B feeds a live bias_estimator its plots and reference
reports; `radar-bias record --reference-topics` keeps them (real processes over DDS)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from conftest import ROOT, requires_ros
from test_replay_record import _cli, _Listener, _stamp_ns

from radar_bias_ros.io.bag import open_bag

pytestmark = requires_ros
CONFIG = ROOT / "config" / "one_radar_adsb.yaml"
RADAR_BIAS = Path(sys.executable).parent / "radar-bias"


def test_replay_and_record_with_references(tmp_path):
    from launch_utils import NodeProcess, wait_for

    bag = tmp_path / "one"
    code, _, err = _cli("simulate", "--config", CONFIG, "--duration", "900", "--out", bag, "--adsb", "1",
                        "--adsb-topic", "/adsb/plots")
    assert code == 0, err
    code, out, err = _cli("estimate", bag, "--config", CONFIG, "--json", "--quiet", "--no-flush")
    assert code == 0, err
    offline = json.loads(out)
    last_stamp = int(open_bag(bag).read_columns().stamp_ns.max())
    estimator = NodeProcess("bias_estimator", params_files=[CONFIG])
    recorded = tmp_path / "recorded"
    recorder = subprocess.Popen([str(RADAR_BIAS), "record", str(recorded), "--topics", "radar_plots",
                                 "--reference-topics", "adsb/plots"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ,
                                start_new_session=True)
    listener = None
    try:
        replay = subprocess.run([str(RADAR_BIAS), "replay", str(bag), "--fast", "--max-plot-rate", "5000",
                                 "--wait-subscribers", "2", "--wait-timeout", "30"],
                                capture_output=True, text=True, timeout=120, env=os.environ)
        assert replay.returncode == 0, replay.stderr + estimator.output()[-2000:]
        listener = _Listener()
        # the event-time merge holds the newest seconds of plot time as `estimate --no-flush` does:
        # wait until the node is idle past its grace + merge.max_lateness, then compare
        wait_for(lambda: listener.last is not None and abs(listener.last.segment_count - offline["segment_count"]) <= 3
                 and _stamp_ns(listener.last) > last_stamp - 30 * 10**9,
                 30.0, listener.spin, "bias_estimate near the end of the log", [estimator])
        end = time.monotonic() + 11.5
        while time.monotonic() < end:
            listener.spin(0.05)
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
        if recorder.poll() is None:
            recorder.send_signal(signal.SIGINT)
        try:
            recorder.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            recorder.kill()
            recorder.communicate()
        estimator.stop()
    assert len(open_bag(recorded).read_references()) == len(open_bag(bag).read_references())
