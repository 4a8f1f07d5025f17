"""Process-level (real DDS, loopback): `radar-bias record` that fails part-way keeps what it
recorded. The failures are real: a file size limit (RLIMIT_FSIZE, set in the recorder's process:
its write fails with EFBIG as on a full disk) and SIGHUP (the terminal going away). The feed is
a real rclpy publisher in this process; the bag must hold exactly the first messages it sent."""

from __future__ import annotations

import contextlib
import os
import re
import resource
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import yaml
from _helpers.replay import RADAR_BIAS
from conftest import requires_ros
from mcap.reader import make_reader

from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagWriter, open_bag

pytestmark = requires_ros

TOPIC = "/record_failure/feed"
PLOTS = 200  # per message: ≈ 5 KB of poorly compressible plots


def _message(k: int) -> bytes:
    rng = np.random.default_rng(k)
    return cdr.encode_plot_array(1_700_000_000 * 10**9 + k * 10**8 + np.arange(PLOTS), np.full(PLOTS, "R1"),
                                 np.array([f"{a:06X}" for a in rng.integers(0, 2**24, PLOTS)]),
                                 rng.uniform(1e3, 4e5, PLOTS), rng.uniform(0, 6, PLOTS))


class _Feed:
    """A RadarPlotArray publisher (plot QoS, as synthetic_radars) on its own rclpy context."""

    def __init__(self) -> None:
        import rclpy

        from radar_bias_msgs.msg import RadarPlotArray
        from radar_bias_ros.nodes.common import PLOT_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("record_failure_feed", context=self.context)
        self.pub = self.node.create_publisher(RadarPlotArray, TOPIC, PLOT_QOS)
        self.sent: list[bytes] = []

    def wait_for_recorder(self, recorder: subprocess.Popen, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while self.pub.get_subscription_count() < 1:
            assert recorder.poll() is None, recorder.communicate()
            assert time.monotonic() < deadline, "the recorder never subscribed"
            time.sleep(0.05)

    def publish(self, k: int) -> None:
        data = _message(k)
        self.pub.publish(data)  # serialised bytes: exactly what the bag must hold
        self.sent.append(data)

    @staticmethod
    def seconds(s: float):
        from rclpy.duration import Duration

        return Duration(seconds=s)

    def publish_until_exit(self, recorder: subprocess.Popen, most: int) -> None:
        """Publish messages 0, 1, … until the recorder ends (its write failed) or `most` are sent."""
        k = 0
        while recorder.poll() is None and k < most:
            self.publish(k)
            k += 1
            time.sleep(0.002)

    def close(self) -> None:
        self.node.destroy_node()
        self.context.try_shutdown()


@contextlib.contextmanager
def _fed(recorder: subprocess.Popen):
    """A _Feed the recorder has subscribed to; closed, and the recorder killed if still running, after."""
    feed = _Feed()
    try:
        feed.wait_for_recorder(recorder)
        yield feed
    finally:
        feed.close()
        if recorder.poll() is None:
            recorder.kill()


def _recorder(out: Path, *options: str, file_size_limit: int | None = None, nohup: bool = False) -> subprocess.Popen:
    def limit() -> None:
        if file_size_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))
        if nohup:  # as nohup(1) starts it
            signal.signal(signal.SIGHUP, signal.SIG_IGN)

    return subprocess.Popen([str(RADAR_BIAS), "record", str(out), "--topics", TOPIC, "--estimate-topic=", *options],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ,
                            start_new_session=True, preexec_fn=limit)


def _recorded(bag: Path) -> list[bytes]:
    """The messages of the bag in file order, read by the mcap library (not our reader)."""
    with open(bag / f"{bag.name}_0.mcap", "rb") as f:
        return [bytes(m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)
                if c.topic == TOPIC]


def _metadata_count(bag: Path) -> dict[str, int]:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert info["message_count"] == sum(counts.values())
    return counts


def _old_bag(path: Path) -> dict[str, bytes]:
    with BagWriter(path) as w:
        w.write("/old/radar_plots", 5, _message(99), cdr.PLOT_ARRAY)
    return {p.name: p.read_bytes() for p in path.iterdir()}


def test_a_write_error_part_way_keeps_the_messages_before_it(tmp_path):
    """The recorder's bag may not grow past 2 MiB: the chunk write that crosses it fails (EFBIG);
    the bag at OUT is closed with every message of the chunks before, exactly the first n sent."""
    out = tmp_path / "rec"
    limit = 2 << 20
    recorder = _recorder(out, file_size_limit=limit)
    with _fed(recorder) as feed:
        feed.publish_until_exit(recorder, 4000)  # ≈ 420 messages fill 2 MiB
        _, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    said = re.fullmatch(r"radar-bias record: error: \[Errno 27\] File too large; (\S+) holds the (\d+) messages "
                        r"recorded up to the failure \((\S+) (\d+)\); the last (\d+) received were lost with the "
                        r"chunk being written", lines[0])
    assert said, lines[0]
    n = int(said[2])
    assert said[1] == str(out) and said[3] == TOPIC and int(said[4]) == n and int(said[5]) > 0
    got = _recorded(out)
    assert 100 < n < len(feed.sent) and got == feed.sent[:n]  # the first n, in order, byte for byte
    assert _metadata_count(out) == {TOPIC: n}
    assert (out / "rec_0.mcap").stat().st_size <= limit
    reader = open_bag(out)  # our reader too, to the end without a warning
    assert len(reader.read_columns()) == PLOTS * n and not reader.warnings
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no temporary directory left


def test_sighup_keeps_the_recording_and_replaces_the_old_bag_with_it(tmp_path):
    """SIGHUP (terminal gone): not a clean stop (exit 129), but the bag, closed as usual, holds
    every message received; with --overwrite it replaces the old bag, now that it holds some."""
    out = tmp_path / "rec"
    _old_bag(out)
    recorder = _recorder(out, "--overwrite")
    with _fed(recorder) as feed:
        for k in range(60):
            feed.publish(k)
        assert feed.pub.wait_for_all_acked(timeout=feed.seconds(30))
        time.sleep(2.0)  # acknowledged by the recorder's reader; its callback then writes them
        recorder.send_signal(signal.SIGHUP)
        _, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 128 + signal.SIGHUP, err
    assert err.strip() == (f"radar-bias record: error: stopped by SIGHUP (the terminal went away); {out} holds the "
                           f"60 messages recorded up to the failure ({TOPIC} 60)")
    assert _recorded(out) == feed.sent and _metadata_count(out) == {TOPIC: 60}
    with open(out / "rec_0.mcap", "rb") as f:  # closed as a clean stop closes: with its summary
        assert make_reader(f).get_summary().statistics.message_count == 60
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


def test_a_failure_before_any_message_leaves_the_old_bag_as_it_was(tmp_path):
    out = tmp_path / "rec"
    before = _old_bag(out)
    recorder = _recorder(out, "--overwrite")
    with _fed(recorder) as feed:  # subscribed: its handlers are in place
        recorder.send_signal(signal.SIGHUP)
        _, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 128 + signal.SIGHUP, err
    assert err.strip() == (f"radar-bias record: error: stopped by SIGHUP (the terminal went away); nothing was "
                           f"recorded, no bag written ({out} is left as it was)")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


def test_a_clean_stop_with_no_message_leaves_the_old_bag_as_it_was(tmp_path):
    """record --overwrite over an old bag, stopped cleanly (--duration) before any message came:
    the old bag must stay (it was replaced by an empty bag: the old recording lost)."""
    out = tmp_path / "rec"
    before = _old_bag(out)
    recorder = _recorder(out, "--overwrite", "--duration", "0.5")
    out_text, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 0, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]
    assert "Traceback" not in err and f"{out} is left as it was" in out_text + err, (out_text, err)


def test_a_write_error_before_the_first_chunk_is_whole_keeps_the_old_bag(tmp_path):
    """The first chunk write fails (40 kB limit): no message reached the file whole, so nothing
    replaces the old bag (--overwrite); the error, and that none of them reached the file, are said."""
    out = tmp_path / "rec"
    before = _old_bag(out)
    recorder = _recorder(out, "--overwrite", file_size_limit=40_000)
    with _fed(recorder) as feed:
        feed.publish_until_exit(recorder, 2000)
        _, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 2, err
    said = re.fullmatch(r"radar-bias record: error: \[Errno 27\] File too large; none of the (\d+) messages "
                        r"received reached the file, no bag written \((\S+) is left as it was\)", err.strip())
    assert said and said[2] == str(out) and 0 < int(said[1]) <= len(feed.sent), err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


def test_under_nohup_sighup_is_ignored_and_the_recording_goes_on(tmp_path):
    out = tmp_path / "rec"
    recorder = _recorder(out, nohup=True)
    with _fed(recorder) as feed:
        for k in range(10):
            feed.publish(k)
        assert feed.pub.wait_for_all_acked(timeout=feed.seconds(30))
        recorder.send_signal(signal.SIGHUP)
        for k in range(10, 20):  # taken after the hangup too
            feed.publish(k)
        assert feed.pub.wait_for_all_acked(timeout=feed.seconds(30))
        time.sleep(2.0)
        recorder.send_signal(signal.SIGINT)
        got_out, err = recorder.communicate(timeout=60)
    assert recorder.returncode == 0 and "error" not in err, err
    assert got_out.strip() == f"recorded to {out}: {TOPIC} 20 messages"
    assert _recorded(out) == feed.sent
