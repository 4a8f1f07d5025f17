"""Process-level (real DDS, loopback): `radar-bias replay` feeds a live bias_estimator, whose
final estimate equals `radar-bias estimate --no-flush` on the same bag; `radar-bias record`
writes what it saw into a bag that estimates the same (issue 4)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from _helpers.replay import RADAR_BIAS, replay_to_node_and_recorder, start_recorder, stop_recorder
from _helpers.replay import Listener as _Listener
from _helpers.replay import cli as _cli
from _helpers.replay import stamp_ns as _stamp_ns
from conftest import requires_ros

from radar_bias_ros.commands.replay import Pacer, topic_map
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import open_bag

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
# A paced replay (the recorder takes every message too); --fast unpaced: test_live_merge.py.
REPLAY_RATE = "5000"


def _estimate(bag: Path) -> dict:
    code, out, err = _cli("estimate", bag, "--config", CONFIG, "--json", "--quiet", "--no-flush")
    assert code == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "scenario"
    code, _, err = _cli("simulate", "--config", CONFIG, "--duration", "600", "--out", out, "--seed", "11",
                        "--targets", "15", "--true-bias", "0.1,-0.2,0.3,-0.05", "--turn-fraction", "0.2",
                        "--gross-error-probability", "0.002", "--range-bias", "120,-80,200,-150",
                        "--range-gain", "1e-4,-2e-4,0,1.5e-4", "--time-bias", "0.4,-0.6,1.0,0")
    assert code == 0, err
    return out


def test_topic_map_and_pacer_arguments():
    name = topic_map(["/radar_plots:=/feed/plots"], "")
    assert name("/radar_plots") == "/feed/plots" and name("/other") == "/other"
    assert topic_map([], "/replay")("/radar_plots") == "/replay/radar_plots"
    with pytest.raises(ValueError, match="OLD:=NEW"):
        topic_map(["nonsense"], "")
    with pytest.raises(ValueError, match="--rate"):
        Pacer(0.0, 1000.0)
    with pytest.raises(ValueError, match="--max-plot-rate"):
        Pacer(1.0, -1.0)


def _assert_same(node_msg, offline: dict) -> None:
    """The node's BiasEstimate equals the offline JSON to 1e-12 relative (NaN ⇔ null)."""
    m = len(offline["radar_ids"])
    assert list(node_msg.radar_ids) == offline["radar_ids"]
    assert node_msg.segment_count == offline["segment_count"] and node_msg.plot_count == offline["plot_count"]
    assert list(node_msg.observable) == offline["observable"]
    as_float = lambda v: np.array([math.nan if x is None else x for x in v], dtype=float)  # noqa: E731
    np.testing.assert_allclose(np.array(node_msg.azimuth_bias), as_float(offline["azimuth_bias"]), rtol=1e-12)
    cov = np.array([as_float(row) for row in offline["covariance"]]).reshape(m * m)
    np.testing.assert_allclose(np.array(node_msg.covariance), cov, rtol=1e-12, atol=0)
    np.testing.assert_allclose(node_msg.accuracy, offline["accuracy"], rtol=1e-12)
    # every estimated bias (the config estimates all four kinds) and their full covariance
    assert list(node_msg.parameters) == offline["parameters"] and len(offline["parameters"]) == 4 * m
    for key in ("range_bias", "range_gain", "time_bias"):
        np.testing.assert_allclose(np.array(getattr(node_msg, key)), as_float(offline[key]), rtol=1e-12)
    full = np.array([as_float(row) for row in offline["full_covariance"]]).reshape(-1)
    np.testing.assert_allclose(np.array(node_msg.full_covariance), full, rtol=1e-12, atol=0)


@requires_ros
def test_live_node_fed_by_replay_equals_offline_estimate_and_record_keeps_it(bag, tmp_path):
    from launch_utils import NodeProcess, wait_for

    offline = _estimate(bag)
    last_stamp = int(open_bag(bag).read_columns().stamp_ns.max())
    total_plots = int(open_bag(bag).read_columns().stamp_ns.size)
    recorded = tmp_path / "recorded"
    estimator = NodeProcess("bias_estimator", params_files=[CONFIG])
    recorder = start_recorder(recorded, "--topics", "radar_plots")
    listener = None
    try:
        # the node and the recorder must both be subscribed before the first plot goes out
        replay = replay_to_node_and_recorder(bag, REPLAY_RATE, estimator)
        assert f"{total_plots} plots on /radar_plots" in replay.stdout, replay.stdout
        listener = _Listener()
        # the node has taken the last message once it has the offline segments; idle past
        # its 5 s grace + merge.max_lateness (5 s), it holds exactly the plots estimate --no-flush holds
        wait_for(lambda: listener.last is not None and listener.last.segment_count == offline["segment_count"],
                 30.0, listener.spin, "bias_estimate with the offline segments", [estimator])
        listener.spin_for(11.5)
        _assert_same(listener.last, offline)
        last_stamp = _stamp_ns(listener.last)
        time.sleep(1.5)  # the recorder gets the node's periodic (unchanged) estimate too
    finally:
        if listener is not None:
            listener.close()
        rec_out, rec_err = stop_recorder(recorder)
        estimator.stop()
    assert recorder.returncode == 0, rec_err
    assert "/radar_plots" in rec_out and "/bias_estimate" in rec_out
    # the recorded plots (in arrival order) estimate exactly as the original bag
    assert _estimate(recorded) == offline
    estimates = []
    from mcap.reader import make_reader

    with open(recorded / "recorded_0.mcap", "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=["/bias_estimate"]):
            estimates.append(cdr.decode_bias_estimate(msg.data))
    final = estimates[-1]
    assert final.segment_count == offline["segment_count"] and abs(final.stamp_ns - last_stamp) < 1000
    np.testing.assert_allclose(final.azimuth_bias, offline["azimuth_bias"], rtol=1e-12)


@requires_ros
def test_replay_without_subscribers_times_out_with_one_line(bag):
    proc = subprocess.run([str(RADAR_BIAS), "replay", str(bag), "--topic-prefix", "/nobody_listens",
                           "--wait-timeout", "1"], capture_output=True, text=True, timeout=60, env=os.environ)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no 1 subscriber(s) on /nobody_listens/radar_plots" in lines[0]
