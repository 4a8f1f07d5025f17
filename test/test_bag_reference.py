"""Reference reports (ReferencePlotArray / ReferencePlot) in bags: written, read back, and read
by the independent readers (mcap_ros2, rosbags)."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagWriter, open_bag

T0 = 1_700_000_000 * 10**9


def make_bag(path, n_msgs=12, seed=1):
    rng = np.random.default_rng(seed)
    written = []
    with BagWriter(path) as w:
        for k in range(n_msgs):
            n = int(rng.integers(0, 8))
            log = T0 + k * 10**9
            w.write_plots("/radar_plots", log, (T0 + rng.integers(0, 10**9, n)) * 1e-9, np.full(n, "R1"),
                          np.full(n, "3C660C"), rng.uniform(1e3, 1e5, n), rng.uniform(0, 6, n))
            refs = cdr.ReferenceColumns(T0 + k * 10**9 + rng.integers(0, 10**9, n), np.full(n, "ADSB"),
                                        rng.choice(["3C660C", "4CA1F3"], n), rng.normal(size=n) * 1e4,
                                        rng.normal(size=n) * 1e4, rng.uniform(5, 50, n), np.full(n, ""),
                                        header_stamp_ns=log)
            w.write_references("/adsb/plots", log, refs)
            written.append((log, refs))
        w.write("/single", T0 + n_msgs * 10**9, cdr.encode_reference(T0, "MLAT", "ABC123", 1.0, 2.0, 3.0),
                cdr.REFERENCE)
    return written


def test_references_read_back_and_plots_unaffected(tmp_path):
    written = make_bag(tmp_path / "b")
    reader = open_bag(tmp_path / "b")
    got = list(reader.reference_messages())
    assert [(topic, t) for topic, t, _ in got[:-1]] == [("/adsb/plots", t) for t, _ in written]
    for (_, _, cols), (_, want) in zip(got, written):
        for name in cdr.ReferenceColumns.FIELDS:
            np.testing.assert_array_equal(getattr(cols, name), getattr(want, name))
    assert got[-1][0] == "/single" and list(got[-1][2].source_id) == ["MLAT"]
    everything = reader.read_references()
    assert len(everything) == sum(len(c) for _, c in written) + 1
    assert reader.stats.reference_messages == 2 * len(written) + 2
    assert len(open_bag(tmp_path / "b").read_columns()) > 0


def test_bag_without_references_yields_none(tmp_path):
    with BagWriter(tmp_path / "p") as w:
        w.write_plots("/radar_plots", T0, np.array([1.0]), np.array(["R1"]), np.array(["A"]),
                      np.array([1e4]), np.array([1.0]))
    assert len(open_bag(tmp_path / "p").read_references()) == 0


def test_mcap_ros2_and_rosbags_read_our_references(tmp_path):
    written = make_bag(tmp_path / "b")
    with open(tmp_path / "b" / "b_0.mcap", "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        seen = [(message.log_time, [p.sigma for p in msg.plots])
                for schema, _, message, msg in r.iter_decoded_messages(log_time_order=True)
                if schema.name == cdr.REFERENCE_ARRAY]
    assert seen == [(t, list(c.sigma)) for t, c in written]
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(tmp_path / "b") as reader:
        for conn in reader.connections:
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            assert store.hash_rihs01(conn.msgtype) == cdr.type_hash(conn.msgtype)
        refs = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                if c.msgtype == cdr.REFERENCE_ARRAY]
    assert [p.target_id for m in refs for p in m.plots] == [t for _, c in written for t in c.target_id]
