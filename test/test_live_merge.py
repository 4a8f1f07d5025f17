"""Process-level (real DDS, loopback), 4 radars on 4 topics, ≈ 4 plots per message (issue 10):
the live bias_estimator gives `radar-bias estimate --no-flush`'s answer bit for bit whatever the
feed rate and the delivery order of the topics, stops waiting for a radar that stops, and
accounts for every plot of a publisher faster than itself."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
from conftest import requires_ros
from test_replay_record import CONFIG, RADAR_BIAS, _assert_same, _cli, _estimate, _Listener, _stamp_ns

from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagWriter, open_bag

pytestmark = requires_ros


def _simulate(out: Path, *extra) -> Path:
    code, _, err = _cli("simulate", "--config", CONFIG, "--out", out, "--true-bias", "0.1,-0.2,0.3,-0.05",
                        "--topic-per-radar", *extra)
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """900 s, 16 aircraft: ≈ 11 000 plots in ≈ 2 700 messages on /radar_plots/<radar>."""
    return _simulate(tmp_path_factory.mktemp("live_merge") / "four_topics", "--duration", "900", "--seed", "21",
                     "--targets", "16", "--turn-fraction", "0.2", "--gross-error-probability", "0.002")


def _topics(bag: Path) -> list[str]:
    return [f"/radar_plots/{r}" for r in json.loads((bag / "ground_truth.json").read_text())["radar_ids"]]


class _Watcher(_Listener):
    """bias_estimate (every one, with its wall time of receipt) and the latest /diagnostics."""

    def __init__(self) -> None:
        super().__init__()
        from diagnostic_msgs.msg import DiagnosticArray

        self.received: list = []
        self.status: dict = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _on(self, msg) -> None:
        super()._on(msg)
        self.received.append((time.monotonic(), msg))

    def _on_diag(self, msg) -> None:
        self.status.update({s.name: {kv.key: kv.value for kv in s.values} | {"": s.message} for s in msg.status})


def _replay(bag: Path, *args) -> subprocess.Popen:
    return subprocess.Popen([str(RADAR_BIAS), "replay", str(bag), "--wait-timeout", "30", "--quiet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen, est) -> str:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err + est.output()[-2000:]
    return out


def _final(watcher: _Watcher, est, offline: dict, last_stamp: int | None = None) -> None:
    """Wait until the node has the offline segment count, then idle past max_lateness: the estimate
    must stay the offline one (an idle node drops no radar estimate would still wait for)."""
    from launch_utils import wait_for

    wait_for(lambda: watcher.last is not None and watcher.last.segment_count == offline["segment_count"], 30.0,
             watcher.spin, "bias_estimate with the offline segment count", [est])
    watcher.spin_for(11.5)  # idle: > the node's 5 s grace + merge.max_lateness (5 s), and an estimate
    _assert_same(watcher.last, offline)


def test_replay_fast_into_the_node_equals_estimate(bag):
    from launch_utils import NodeProcess

    offline = _estimate(bag)
    est = NodeProcess("bias_estimator", params_files=[CONFIG], params={"plot_topics": _topics(bag)})
    watcher = None
    try:
        replay = _replay(bag, "--fast", "--max-plot-rate", "1e9")
        out = _finish(replay, est)
        watcher = _Watcher()
        _final(watcher, est, offline)
        diag = watcher.status["bias_estimator: input"]
        assert diag["qos"] == "reliable, keep_all, volatile" and diag["lost_messages"] == "0"
        assert diag["late_plots"] == "0" and "out_of_order" not in watcher.status["bias_estimator: plots"]
        assert " ×" in out and "warning" not in out
    finally:
        if watcher is not None:
            watcher.close()
        est.stop()


def test_one_topic_two_seconds_late_at_x100_equals_estimate(bag):
    """Three topics at ×100, the fourth 2 s of wall time (200 s of plot time) behind them."""
    from launch_utils import NodeProcess

    offline = _estimate(bag)
    topics = _topics(bag)
    est = NodeProcess("bias_estimator", params_files=[CONFIG], params={"plot_topics": topics})
    watcher = None
    try:
        first = _replay(bag, "--rate", "100", "--topics", *topics[:3])
        time.sleep(2.0)
        held_back = _replay(bag, "--rate", "100", "--topics", topics[3])
        _finish(first, est), _finish(held_back, est)
        watcher = _Watcher()
        _final(watcher, est, offline)
        assert watcher.status["bias_estimator: input"]["late_plots"] == "0"
    finally:
        if watcher is not None:
            watcher.close()
        est.stop()


def test_a_radar_that_stops_halfway_does_not_stall_the_others(bag, tmp_path):
    from launch_utils import NodeProcess, wait_for

    topics = _topics(bag)
    silent = topics[3]
    messages = list(open_bag(bag).plot_messages())
    stop_ns = messages[len(messages) // 2].log_time_ns
    cut = tmp_path / "cut"
    with BagWriter(cut) as writer:
        for m in messages:
            if not (m.topic == silent and m.log_time_ns > stop_ns):
                writer.write(m.topic, m.log_time_ns, cdr.encode_plot_columns(m.plots), cdr.PLOT_ARRAY)
    (cut / "ground_truth.json").write_text((bag / "ground_truth.json").read_text())
    offline = _estimate(cut)
    end_ns = messages[-1].log_time_ns
    est = NodeProcess("bias_estimator", params_files=[CONFIG], params={"plot_topics": topics})
    watcher = _Watcher()
    try:
        replay = _replay(cut, "--rate", "100")
        # while the replay goes on (4.5 s of wall time are left after the stop), estimates close
        # segments well past the stop: the others are waited for no more than max_lateness (5 s)
        wait_for(lambda: watcher.last is not None and _stamp_ns(watcher.last) > stop_ns + 200e9, 30.0,
                 watcher.spin, "estimates past the stop", [est])
        assert replay.poll() is None or _stamp_ns(watcher.last) < end_ns - 1e9
        _finish(replay, est)
        _final(watcher, est, offline)
        name = silent.rsplit("/", 1)[1]
        assert watcher.status["bias_estimator: input"]["not_waited_for"] == name
        assert name in watcher.status["bias_estimator: radars"][""]
        assert watcher.status["bias_estimator: input"]["late_plots"] == "0"
    finally:
        watcher.close()
        est.stop()


def test_a_publisher_faster_than_the_node_loses_nothing_unaccounted(tmp_path):
    """8 000 messages of 1 or 2 plots sent unpaced on 4 topics: the node cannot take them as fast
    (keep_all back-pressure slows the publisher); every plot is accepted, rejected or held."""
    from launch_utils import NodeProcess, wait_for

    small = _simulate(tmp_path / "small", "--duration", "300", "--seed", "3", "--targets", "60",
                      "--sectors", "256")
    total = sum(len(m.plots) for m in open_bag(small).plot_messages())
    est = NodeProcess("bias_estimator", params_files=[CONFIG], params={"plot_topics": _topics(small)})
    watcher = _Watcher()
    try:
        t0 = time.monotonic()
        _finish(_replay(small, "--fast", "--max-plot-rate", "1e9"), est)
        sent_s = time.monotonic() - t0

        def counted() -> bool:
            d = watcher.status.get("bias_estimator: input")
            return d is not None and int(d["received_plots"]) == total

        wait_for(counted, 30.0, watcher.spin, f"{total} plots received", [est])
        watcher.spin_for(1.2)
        d, p = watcher.status["bias_estimator: input"], watcher.status["bias_estimator: plots"]
        rejected = sum(int(v) for k, v in p.items() if k.startswith("rejected."))
        assert d["lost_messages"] == "0" and int(p["accepted"]) + rejected + int(d["held_plots"]) == total
        assert d["late_plots"] == "0" and "rejected.out_of_order" not in p
        assert sent_s > 0.5  # the publisher was slowed down, not dropped on the floor
    finally:
        watcher.close()
        est.stop()
