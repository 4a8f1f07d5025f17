"""rosbag2 mcap layer: written bags read back by independent readers, real rosbag2 bags,
damaged files, definition checks."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from conftest import SHARED
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagError, BagWarning, BagWriter, open_bag, read_metadata

DATA = SHARED / "data" / "rosbag2-recorded"
T0 = 1_700_000_000 * 10**9


def make_bag(path: Path, n_msgs: int = 40, seed: int = 0, compression: str = "zstd", chunk_size: int = 1 << 20):
    """A bag with two plot topics interleaved out of order, and one estimate; returns the
    written plots as (log_time, topic, columns) in log-time order."""
    rng = np.random.default_rng(seed)
    written = []
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as w:
        for k in range(n_msgs):
            n = int(rng.integers(0, 30))
            topic = "/radar_plots" if k % 2 else "/other/radar_plots"
            log = T0 + (k + (1 if k % 2 else -1)) * 10**8  # the two topics interleave non-monotonically
            cols = cdr.PlotColumns(
                stamp_ns=T0 + rng.integers(0, 10**10, n),
                radar_id=rng.choice(["R1", "R22"] if k % 3 else ["R1"], n),
                target_id=rng.choice(["3C660C", "4CA1F3", "X"], n),
                range=rng.uniform(1e3, 4e5, n), azimuth=rng.uniform(0, 2 * np.pi, n),
                frame_id=np.full(n, "map" if k % 4 else ""), header_stamp_ns=log, header_frame_id="map")
            w.write_plot_columns(topic, log, cols)
            written.append((log, topic, cols))
        w.write_estimate("/bias_estimate", T0 + 10**10, cdr.BiasEstimateMsg(
            T0, "map", ["R1", "R22"], np.array([1e-3, np.nan]), np.full((2, 2), 1e-7),
            np.array([True, False]), 3, 60, 1e-7))
    return sorted(written, key=lambda x: x[0])


def assert_same(a: cdr.PlotColumns, b: cdr.PlotColumns):
    for f in ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_written_bag_read_back_in_log_time_order(tmp_path):
    written = make_bag(tmp_path / "b")
    reader = open_bag(tmp_path / "b")
    got = list(reader.plot_messages())
    assert [(m.log_time_ns, m.topic) for m in got] == [(t, topic) for t, topic, _ in written]
    for m, (_, _, cols) in zip(got, written):
        assert_same(m.plots, cols)
    assert reader.stats.messages == 40 and reader.warnings == []
    assert reader.stats.plots == sum(len(c) for _, _, c in written)


def test_independent_reader_mcap_ros2_decodes_the_same(tmp_path):
    written = make_bag(tmp_path / "b")
    by_time = {t: cols for t, _, cols in written}
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        assert summary.statistics.message_count == 41 and summary.statistics.channel_count == 3
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert qos[0]["reliability"] == "reliable" and qos[0]["deadline"]["sec"] == 9223372036
            assert summary.schemas[ch.schema_id].encoding == "ros2msg"
        n = 0
        for schema, channel, message, msg in r.iter_decoded_messages(log_time_order=True):
            if schema.name == cdr.BIAS_ESTIMATE:
                assert msg.radar_ids == ["R1", "R22"] and msg.plot_count == 60
                assert yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]["durability"] == "transient_local"
                continue
            cols = by_time[message.log_time]
            assert [p.radar_id for p in msg.plots] == list(cols.radar_id)
            assert [p.target_id for p in msg.plots] == list(cols.target_id)
            assert [p.range for p in msg.plots] == list(cols.range)
            assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in msg.plots] == list(cols.stamp_ns)
            assert message.publish_time == message.log_time
            n += 1
        assert n == 40


def test_metadata_yaml_is_rosbag2_v9(tmp_path):
    written = make_bag(tmp_path / "run")
    info = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["message_count"] == 41
    start = min(t for t, _, _ in written)
    assert info["starting_time"]["nanoseconds_since_epoch"] == start
    assert info["duration"]["nanoseconds"] == T0 + 10**10 - start
    assert info["files"] == [{"path": "run_0.mcap", "starting_time": {"nanoseconds_since_epoch": start},
                              "duration": {"nanoseconds": T0 + 10**10 - start}, "message_count": 41}]
    assert info["compression_format"] == "" and info["compression_mode"] == "" and "custom_data" in info
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in topics.items()} == {
        "/other/radar_plots": 20, "/radar_plots": 20, "/bias_estimate": 1}
    meta = topics["/radar_plots"]["topic_metadata"]
    assert meta["type"] == cdr.PLOT_ARRAY and meta["serialization_format"] == "cdr"
    assert meta["type_description_hash"] == cdr.type_hash(cdr.PLOT_ARRAY)
    qos = meta["offered_qos_profiles"]
    assert isinstance(qos, list) and qos[0]["history"] == "unknown" and qos[0]["liveliness"] == "automatic"


def test_bare_mcap_and_split_bag_without_metadata(tmp_path):
    a = make_bag(tmp_path / "a", seed=1)
    b = make_bag(tmp_path / "b", seed=2)
    split = tmp_path / "split"
    split.mkdir()
    shutil.copy(tmp_path / "a" / "a_0.mcap", split / "x_0.mcap")
    shutil.copy(tmp_path / "b" / "b_0.mcap", split / "x_10.mcap")  # natural order: 0 before 10
    shutil.copy(tmp_path / "b" / "b_0.mcap", split / "x_2.mcap")
    reader = open_bag(split)
    assert [f.name for f in reader.files] == ["x_0.mcap", "x_2.mcap", "x_10.mcap"]
    got = [m.plots for m in reader.plot_messages()]
    want = [c for _, _, c in a] + [c for _, _, c in b] * 2
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert_same(g, w)
    assert len(list(open_bag(tmp_path / "a" / "a_0.mcap").plot_messages())) == 40


def test_read_plot_batch_counts_unknown_radars(tmp_path):
    make_bag(tmp_path / "b")
    net = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014),))
    reader = open_bag(tmp_path / "b")
    batch = reader.read_plot_batch(net)
    cols = open_bag(tmp_path / "b").read_columns()
    assert len(batch) == int(np.sum(cols.radar_id == "R1")) and np.all(batch.radar == 0)
    assert reader.stats.rejected_plots == int(np.sum(cols.radar_id == "R22")) > 0
    assert reader.stats.unknown_radars == {"R22": reader.stats.rejected_plots}
    np.testing.assert_allclose(batch.time, cdr.ns_to_seconds(cols.stamp_ns[cols.radar_id == "R1"]))


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_truncated_file_yields_messages_before_the_damage(tmp_path, compression):
    written = make_bag(tmp_path / "b", n_msgs=60, compression=compression, chunk_size=4096)
    full = (tmp_path / "b" / "b_0.mcap").read_bytes()
    sizes = [8, 20, *(len(full) * np.arange(1, 10) // 10), len(full) - 1]
    previous, warned = -1, 0
    for cut in sorted(sizes):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(full[:cut])
        reader = open_bag(path)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                got = list(reader.plot_messages())
            except BagError as exc:  # cut before any channel was written
                assert "no plot channels" in str(exc) and cut < 1000
                continue
        # a prefix of the stream, decoded exactly, then one warning naming where it broke
        assert len(got) >= previous
        previous = len(got)
        if len(got) == 60:  # cut after the data section (summary, footer): nothing is lost
            continue
        assert reader.warnings and "damaged or truncated at byte" in reader.warnings[0]
        assert f"read {len(got)} plot messages" in reader.warnings[0]
        assert any(issubclass(w.category, BagWarning) for w in caught)
        warned += 1
        by_time = {t: c for t, _, c in written}
        for m in got:
            assert_same(m.plots, by_time[m.log_time_ns])
    assert previous == 60 and warned >= 5


def test_corrupt_chunk_stops_with_warning(tmp_path):
    make_bag(tmp_path / "b", n_msgs=60, chunk_size=4096)
    data = bytearray((tmp_path / "b" / "b_0.mcap").read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = b"\xff" * 64
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(data))
    reader = open_bag(path)
    with pytest.warns(BagWarning, match="damaged or truncated"):
        got = list(reader.plot_messages())
    assert 0 < len(got) < 60


def test_real_rosbag2_bags_answer_no_plot_channels():
    talker = open_bag(DATA / "talker")
    assert talker.metadata["version"] == 4
    qos = talker.metadata["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["reliability"] == 1  # integer QoS of older versions, parsed
    with pytest.raises(BagError) as info:
        list(talker.plot_messages())
    msg = str(info.value)
    assert "no plot channels" in msg and "/topic (std_msgs/msg/String)" in msg
    assert "/rosout (rcl_interfaces/msg/Log)" in msg and "\n" not in msg
    split = open_bag(DATA / "multiple_files")
    assert [f.name for f in split.files] == [f"multiple_files_{i}.mcap" for i in range(3)]
    with pytest.raises(BagError, match=r"/chatter \(std_msgs/msg/String\)"):
        list(split.plot_messages())
    with pytest.raises(BagError, match="no plot channels"):
        list(open_bag(DATA / "talker" / "talker.mcap").plot_messages())


def test_bad_paths(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        open_bag(tmp_path / "missing")
    (tmp_path / "notmcap.mcap").write_bytes(b"hello world, not an mcap")
    with pytest.raises(BagError, match="not an MCAP file"):
        open_bag(tmp_path / "notmcap.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no .mcap file"):
        open_bag(tmp_path / "empty")
    make_bag(tmp_path / "b", n_msgs=2)
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "b")


def test_schema_named_like_ours_with_other_fields_is_refused(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "impostor.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(cdr.PLOT_ARRAY, "ros2msg", b"std_msgs/Header header\nfloat32[] ranges\n")
        cid = w.register_channel("/radar_plots", "cdr", sid, {"offered_qos_profiles": ""})
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    with pytest.raises(BagError, match="differs from radar_bias_msgs"):
        list(open_bag(path).plot_messages())


def test_read_metadata_of_older_version():
    info = read_metadata(DATA / "talker" / "metadata.yaml")
    assert info["relative_file_paths"] == ["talker.mcap"] and info["message_count"] == 20


def test_rosbags_reads_our_bag(tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    written = make_bag(tmp_path / "b")
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / "b") as reader:
        for conn in reader.connections:
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            assert conn.digest == cdr.type_hash(conn.msgtype)
            assert store.hash_rihs01(conn.msgtype) == cdr.type_hash(conn.msgtype)
        plots = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                 if c.msgtype == cdr.PLOT_ARRAY]
    assert [len(m.plots) for m in plots] == [len(c) for _, _, c in written]
    assert [p.radar_id for m in plots for p in m.plots] == [r for _, _, c in written for r in c.radar_id]
