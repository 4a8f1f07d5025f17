"""`radar-bias simulate` → bag → `radar-bias estimate`: truth recovered, bag readable by others,
bad logs answered with one line (issue 4)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from radar_bias_ros.cli import main
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagWriter, open_bag

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
TRUE_DEG = [0.1, -0.2, 0.3, -0.05]  # λ_k [deg], mixed signs, ≫ σ (≈ 0.001°) so the sign is tested


def _run(capsys, *argv) -> tuple[int, str, str]:
    """main(argv) in process; (exit code, stdout, stderr) through capsys, or a subprocess-free
    redirect when capsys is None (module fixtures)."""
    if capsys is None:
        import contextlib
        import io

        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in argv])
        return code, out.getvalue(), err.getvalue()
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def _simulate(out: Path, duration: float, targets: int) -> Path:
    """Every scenario knob given here, so edits of the config's synthetic_radars section do not
    change the test: turns (20 % of flight time), missed detections and gross errors included."""
    code = main(["simulate", "--config", str(CONFIG), "--duration", str(duration), "--out", str(out), "--seed", "7",
                 "--targets", str(targets), "--true-bias", ",".join(map(str, TRUE_DEG)), "--turn-fraction", "0.2",
                 "--detection-probability", "0.95", "--gross-error-probability", "0.002", "--sectors", "8",
                 "--start-time", "1.7e9"])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """The round-trip scenario: 25 aircraft for 20 min (≈ 20 000 plots)."""
    return _simulate(tmp_path_factory.mktemp("sim") / "scenario", 1200, 25)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """A short log for the format and bad-input checks (≈ 3 000 plots)."""
    return _simulate(tmp_path_factory.mktemp("sim") / "small", 400, 10)


@pytest.fixture(scope="module")
def small_estimate(small) -> dict:
    return _estimate_json(None, small)


def _estimate_json(capsys, path, *extra) -> dict:
    code, out, err = _run(capsys, "estimate", path, "--config", CONFIG, "--json", "--quiet", *extra)
    assert code == 0, err
    return json.loads(out)


def test_round_trip_recovers_true_biases_within_3_sigma(bag, capsys):
    est = _estimate_json(capsys, bag)
    truth = np.radians(TRUE_DEG)
    lam = np.array(est["azimuth_bias"], dtype=float)
    sigma = np.sqrt(np.diag(np.array(est["covariance"], dtype=float)))
    assert est["radar_ids"] == ["TOLMACHEVO_1", "TOLMACHEVO_2", "EAST_225", "NORTH_380"]
    assert all(est["observable"]) and est["segment_count"] > 50
    assert np.all(np.abs(lam - truth) < 3 * sigma), (lam - truth) / sigma
    assert np.all(np.sign(lam) == np.sign(truth))


def test_human_report_shows_truth_and_counts(bag, capsys):
    code, out, err = _run(capsys, "estimate", bag, "--config", CONFIG, "--quiet")
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert "true [mrad]" in lines[0] and "error/σ" in lines[0]
    row = next(line for line in lines if line.startswith("EAST_225"))
    assert f"{np.radians(TRUE_DEG[2]) * 1e3:+.4f}" in row and "yes" in row
    assert any(line.startswith("rejected plots:") for line in lines)
    assert any("segments in window:" in line for line in lines)


def test_ground_truth_beside_the_bag(bag):
    doc = json.loads((bag / "ground_truth.json").read_text())
    assert doc["radar_ids"][2] == "EAST_225" and doc["seed"] == 7
    np.testing.assert_allclose(doc["azimuth_bias_deg"], TRUE_DEG)
    assert doc["scenario"]["n_targets"] == 25 and len(doc["legs"]) == 25
    leg = next(iter(doc["legs"].values()))[0]
    assert set(leg) == {"leg", "start", "end", "kind"} and leg["kind"] in ("straight", "turn")
    assert doc["plots"] == open_bag(bag).read_columns().stamp_ns.size


def test_existing_out_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "again"
    args = ["simulate", "--config", CONFIG, "--duration", "60", "--out", out, "--targets", "2"]
    assert _run(capsys, *args)[0] == 0
    code, _, err = _run(capsys, *args)
    assert code == 2 and "already exists" in err and len(err.strip().splitlines()) == 1
    assert _run(capsys, *args, "--overwrite")[0] == 0
    assert (out / "ground_truth.json").is_file() and (out / "metadata.yaml").is_file()


def test_same_seed_same_bag(tmp_path, capsys):
    cols = []
    for name in ("a", "b"):
        assert _run(capsys, "simulate", "--config", CONFIG, "--duration", "120", "--out", tmp_path / name,
                    "--seed", "3", "--targets", "4")[0] == 0
        cols.append(open_bag(tmp_path / name).read_columns())
    np.testing.assert_array_equal(cols[0].azimuth, cols[1].azimuth)
    np.testing.assert_array_equal(cols[0].stamp_ns, cols[1].stamp_ns)


def _our_messages(bag: Path):
    return [(m.log_time_ns, m.plots) for m in open_bag(bag).plot_messages()]


def test_mcap_library_reader_and_ros2_decoder_agree(small):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    ours = _our_messages(small)
    theirs = []
    with open(small / f"{small.name}_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, msg, decoded in reader.iter_decoded_messages(log_time_order=True):
            assert schema.name == cdr.PLOT_ARRAY and schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert "offered_qos_profiles" in channel.metadata and channel.topic == "/radar_plots"
            theirs.append((msg.log_time, decoded))
    assert len(theirs) == len(ours)
    for (t_ours, cols), (t_theirs, m) in zip(ours, theirs):
        assert t_ours == t_theirs
        assert [p.radar_id for p in m.plots] == cols.radar_id.tolist()
        assert [p.target_id for p in m.plots] == cols.target_id.tolist()
        assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in m.plots] == cols.stamp_ns.tolist()
        np.testing.assert_array_equal([p.range for p in m.plots], cols.range)
        np.testing.assert_array_equal([p.azimuth for p in m.plots], cols.azimuth)


def test_rosbags_reads_the_same_values(small):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    ours = _our_messages(small)
    theirs = []
    with AnyReader([small], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert [c.msgtype for c in reader.connections] == [cdr.PLOT_ARRAY]
        for conn, t, raw in reader.messages():
            theirs.append((t, reader.deserialize(raw, conn.msgtype)))
    assert len(theirs) == len(ours)
    for (t_ours, cols), (t_theirs, m) in zip(ours, theirs):
        assert t_ours == t_theirs and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == cols.stamp_ns.max()
        assert [p.radar_id for p in m.plots] == cols.radar_id.tolist()
        np.testing.assert_array_equal([p.range for p in m.plots], cols.range)
        np.testing.assert_array_equal([p.azimuth for p in m.plots], cols.azimuth)


def test_bare_mcap_split_bag_and_old_metadata_give_the_same_estimate(small, small_estimate, tmp_path, capsys):
    ref = small_estimate
    assert _estimate_json(capsys, small / f"{small.name}_0.mcap") == ref
    # the same messages split over two files (no metadata.yaml: read in natural order)
    msgs = _our_messages(small)
    split = tmp_path / "split"
    split.mkdir()
    half = len(msgs) // 2
    for i, part in enumerate((msgs[:half], msgs[half:])):
        with BagWriter(tmp_path / f"part{i}") as w:
            for t, cols in part:
                w.write_plot_columns("/radar_plots", t, cols)
        shutil.move(tmp_path / f"part{i}" / f"part{i}_0.mcap", split / f"split_{i}.mcap")
    assert _estimate_json(capsys, split) == ref
    # an older metadata.yaml (version 4, QoS as a YAML string with integer enums)
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(small / f"{small.name}_0.mcap", old / "old_0.mcap")
    qos = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  avoid_ros_namespace_conventions: false"
    meta = {"rosbag2_bagfile_information": {
        "version": 4, "storage_identifier": "mcap", "relative_file_paths": ["old_0.mcap"],
        "duration": {"nanoseconds": 1}, "starting_time": {"nanoseconds_since_epoch": 0},
        "message_count": len(msgs), "compression_format": "", "compression_mode": "",
        "topics_with_message_count": [{"message_count": len(msgs), "topic_metadata": {
            "name": "/radar_plots", "type": cdr.PLOT_ARRAY, "serialization_format": "cdr",
            "offered_qos_profiles": qos}}]}}
    (old / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert _estimate_json(capsys, old) == ref


def test_estimate_sequence_written_to_out(small, small_estimate, tmp_path, capsys):
    out = tmp_path / "estimates"
    final = _estimate_json(capsys, small, "--out", out)
    assert final == small_estimate
    reader_msgs = []
    from mcap.reader import make_reader

    with open(out / "estimates_0.mcap", "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            assert schema.name == cdr.BIAS_ESTIMATE and channel.topic == "/bias_estimate"
            reader_msgs.append((msg.log_time, cdr.decode_bias_estimate(msg.data)))
    assert len(reader_msgs) > 10
    times = [t for t, _ in reader_msgs]
    assert times == sorted(times) and all(t == m.stamp_ns for t, m in reader_msgs)
    segments = [m.segment_count for _, m in reader_msgs]
    assert segments[-1] == final["segment_count"]
    last = reader_msgs[-1][1]
    np.testing.assert_array_equal(last.azimuth_bias, final["azimuth_bias"])
    np.testing.assert_array_equal(last.covariance, np.array(final["covariance"], dtype=float))
    assert last.plot_count == final["plot_count"] and last.radar_ids == final["radar_ids"]


def test_no_flush_keeps_open_segments_out(small, small_estimate, capsys):
    full, live = small_estimate, _estimate_json(capsys, small, "--no-flush")
    assert live["segment_count"] <= full["segment_count"] and live["plot_count"] < full["plot_count"]


def test_truncated_bag_estimates_from_what_is_before_the_damage(small, small_estimate, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    data = (small / f"{small.name}_0.mcap").read_bytes()
    (broken / "broken_0.mcap").write_bytes(data[: int(len(data) * 0.6)])
    full = small_estimate
    code, out, err = _run(capsys, "estimate", broken, "--config", CONFIG, "--json", "--quiet")
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "warning" in lines[0] and "truncated at byte" in lines[0]
    est = json.loads(out)
    assert 0.3 * full["plot_count"] < est["plot_count"] < full["plot_count"]
    assert all(est["observable"])
    code, out, err = _run(capsys, "estimate", broken, "--config", CONFIG, "--quiet")  # human output too
    assert code == 0 and "TOLMACHEVO_1" in out and "truncated" in err


def test_log_without_plot_channels_is_one_line_naming_its_channels(shared_data):
    talker = shared_data / "rosbag2-recorded" / "talker"
    proc = subprocess.run([sys.executable, "-m", "radar_bias_ros.cli", "estimate", str(talker), "--config",
                           str(CONFIG)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "no plot channels" in lines[0] and "/topic (std_msgs/msg/String)" in lines[0] and "/rosout" in lines[0]


def test_unknown_radar_ids_are_counted_rejections(small, tmp_path, capsys):
    mixed = tmp_path / "mixed"
    msgs = _our_messages(small)
    with BagWriter(mixed) as w:
        for i, (t, cols) in enumerate(msgs):
            if i % 10 == 0:
                cols = cdr.PlotColumns(cols.stamp_ns, np.full(len(cols), "GHOST_9"), cols.target_id, cols.range,
                                       cols.azimuth, cols.frame_id, cols.header_stamp_ns)
            w.write_plot_columns("/radar_plots", t, cols)
    ghosts = sum(len(c) for i, (_, c) in enumerate(msgs) if i % 10 == 0)
    code, out, err = _run(capsys, "estimate", mixed, "--config", CONFIG, "--quiet")
    assert code == 0
    assert f"unknown_radar {ghosts}" in out and f"'GHOST_9' ({ghosts})" in out
    code, out, err = _run(capsys, "estimate", mixed, "--config", CONFIG, "--quiet", "--json")
    assert code == 0 and "GHOST_9" in err and json.loads(out)["segment_count"] > 0


def test_schema_that_is_not_ours_is_one_line(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(cdr.PLOT_ARRAY, "ros2msg", b"std_msgs/Header header\nfloat32[] ranges\n")
        cid = w.register_channel("/radar_plots", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00" + bytes(16), 1)
        w.finish()
    proc = subprocess.run([sys.executable, "-m", "radar_bias_ros.cli", "estimate", str(path), "--config",
                           str(CONFIG)], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "differs from radar_bias_msgs'" in lines[0]


def test_bad_paths_and_values_are_one_line(tmp_path, capsys):
    code, _, err = _run(capsys, "estimate", tmp_path / "nothing", "--config", CONFIG)
    assert code == 2 and "no such bag" in err
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    code, _, err = _run(capsys, "estimate", tmp_path / "junk.mcap", "--config", CONFIG)
    assert code == 2 and "not an MCAP file" in err
    code, _, err = _run(capsys, "simulate", "--config", CONFIG, "--duration", "60", "--out", tmp_path / "x",
                        "--true-bias", "0.1,0.2")
    assert code == 2 and "expected 4 values" in err and not (tmp_path / "x").exists()


def test_window_option_shortens_the_window(small, small_estimate, capsys):
    short = _estimate_json(capsys, small, "--window", "60")
    assert 0 < short["segment_count"] < small_estimate["segment_count"]
    code, _, err = _run(capsys, "estimate", small, "--config", CONFIG, "--window", "-5")
    assert code == 2 and "--window" in err
