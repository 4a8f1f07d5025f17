"""CDR codec: round trips and agreement with mcap_ros2's independent decoder and encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _helpers.cdr import random_ids, rclpy_array
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from radar_bias_ros.io import cdr, msgdefs

REPO = Path(__file__).resolve().parents[1]


def decoder(type_name):
    return generate_dynamic(type_name, cdr.schema_text(type_name))[type_name]


def random_columns(rng, n, uniform):
    return dict(stamp_ns=rng.integers(-2**60, 2**60, n), radar_id=random_ids(rng, n, uniform, "R", 6),
                target_id=random_ids(rng, n, uniform, "", 8), range_m=rng.normal(size=n) * 1e5,
                azimuth=rng.uniform(0, 2 * np.pi, n), frame_id=random_ids(rng, n, uniform, "", 4))


@pytest.mark.parametrize("uniform", [True, False])
def test_plot_array_matches_mcap_ros2_decoder(uniform):
    rng = np.random.default_rng(7)
    dec = decoder(cdr.PLOT_ARRAY)
    for trial in range(150):
        n = int(rng.integers(0, 9))
        c = random_columns(rng, n, uniform)
        hdr = "h" * (trial % 5)  # odd and even lengths move the first plot's alignment
        data = cdr.encode_plot_array(c["stamp_ns"], c["radar_id"], c["target_id"], c["range_m"],
                                     c["azimuth"], frame_id=c["frame_id"], header_stamp_ns=trial,
                                     header_frame_id=hdr)
        assert data[:4] == b"\x00\x01\x00\x00" and len(data) % 4 == 0
        msg = dec(data)
        assert msg.header.frame_id == hdr and msg.header.stamp.nanosec == trial
        assert len(msg.plots) == n
        for i, p in enumerate(msg.plots):
            assert (p.radar_id, p.target_id, p.header.frame_id) == (c["radar_id"][i], c["target_id"][i], c["frame_id"][i])
            assert p.header.stamp.sec * 10**9 + p.header.stamp.nanosec == c["stamp_ns"][i]
            assert (p.range, p.azimuth) == (c["range_m"][i], c["azimuth"][i])
        cols = cdr.decode_plot_array(data)
        np.testing.assert_array_equal(cols.stamp_ns, c["stamp_ns"])
        np.testing.assert_array_equal(cols.radar_id, c["radar_id"])
        np.testing.assert_array_equal(cols.target_id, c["target_id"])
        np.testing.assert_array_equal(cols.frame_id, c["frame_id"])
        np.testing.assert_array_equal(cols.range, c["range_m"])
        np.testing.assert_array_equal(cols.azimuth, c["azimuth"])
        assert (cols.header_stamp_ns, cols.header_frame_id) == (trial, hdr)
        assert cdr.encode_plot_columns(cols) == data


def test_decoder_reads_mcap_ros2_encoding():
    """Bytes written by the independent encoder (mcap_ros2) decode to the same values."""
    enc = serialize_dynamic(cdr.PLOT_ARRAY, cdr.schema_text(cdr.PLOT_ARRAY))[cdr.PLOT_ARRAY]
    rng = np.random.default_rng(3)
    plots = [{"header": {"stamp": {"sec": int(s), "nanosec": int(ns)}, "frame_id": f},
              "radar_id": r, "target_id": t, "range": float(x), "azimuth": float(a)}
             for s, ns, f, r, t, x, a in zip(rng.integers(0, 2**31, 7), rng.integers(0, 10**9, 7),
                                             ["", "a", "bb", "ccc", "", "dddd", "e"],
                                             ["R1", "R22", "R1", "R333", "R1", "R1", "R4444"],
                                             ["3C660C", "A", "", "BB", "CCC", "3C660C", "X"],
                                             rng.normal(size=7), rng.normal(size=7))]
    data = enc({"header": {"stamp": {"sec": 5, "nanosec": 6}, "frame_id": "map"}, "plots": plots})
    cols = cdr.decode_plot_array(data)
    assert list(cols.radar_id) == [p["radar_id"] for p in plots]
    assert list(cols.target_id) == [p["target_id"] for p in plots]
    assert list(cols.range) == [p["range"] for p in plots]
    assert list(cols.stamp_ns) == [p["header"]["stamp"]["sec"] * 10**9 + p["header"]["stamp"]["nanosec"] for p in plots]
    assert cols.header_frame_id == "map" and cols.header_stamp_ns == 5 * 10**9 + 6


def test_single_plot_and_empty_array():
    data = cdr.encode_plot(1_700_000_000_123_456_789, "TOLMACHEVO_1", "3C660C", 12345.5, 1.25, "map")
    msg = decoder(cdr.PLOT)(data)
    assert (msg.radar_id, msg.target_id, msg.range, msg.azimuth) == ("TOLMACHEVO_1", "3C660C", 12345.5, 1.25)
    cols = cdr.decode_plot(data)
    assert cols.stamp_ns[0] == 1_700_000_000_123_456_789 and cols.radar_id[0] == "TOLMACHEVO_1"
    empty = cdr.encode_plot_array([], [], [], [], [], header_stamp_ns=42, header_frame_id="odd")
    assert len(decoder(cdr.PLOT_ARRAY)(empty).plots) == 0
    cols = cdr.decode_plot_array(empty)
    assert len(cols) == 0 and cols.header_stamp_ns == 42 and cols.header_frame_id == "odd"


@pytest.mark.parametrize("m", [0, 1, 2, 3])
def test_bias_estimate_round_trip_and_mcap_ros2(m):
    rng = np.random.default_rng(m)
    est = cdr.BiasEstimateMsg(stamp_ns=123_000_000_007, frame_id="map" * (m % 2),
                              radar_ids=[f"R{'x' * k}" for k in range(m)],
                              azimuth_bias=rng.normal(size=m) * 1e-3,
                              covariance=rng.normal(size=(m, m)), observable=rng.random(m) > 0.5,
                              segment_count=7, plot_count=140, accuracy=2.5e-7)
    est.azimuth_bias[:1] = np.nan
    data = cdr.encode_bias_estimate(est)
    msg = decoder(cdr.BIAS_ESTIMATE)(data)
    assert msg.radar_ids == est.radar_ids and list(msg.observable) == list(est.observable)
    np.testing.assert_array_equal(msg.azimuth_bias, est.azimuth_bias)
    np.testing.assert_array_equal(msg.covariance, est.covariance.reshape(-1))
    assert (msg.segment_count, msg.plot_count, msg.accuracy) == (7, 140, 2.5e-7)
    assert msg.parameters == [f"{rid}/azimuth_bias" for rid in est.radar_ids]
    np.testing.assert_array_equal(msg.full_covariance, est.covariance.reshape(-1))
    assert len(msg.time_bias) == m and np.isnan(msg.time_bias).all()
    back = cdr.decode_bias_estimate(data)
    np.testing.assert_array_equal(back.covariance, est.covariance)
    np.testing.assert_array_equal(back.azimuth_bias, est.azimuth_bias)
    assert back.radar_ids == est.radar_ids and back.stamp_ns == est.stamp_ns
    assert cdr.encode_bias_estimate(back) == data


def test_malformed_buffers_raise_cdr_error():
    data = cdr.encode_plot_array(np.arange(5), ["R1"] * 5, ["T"] * 5, np.ones(5), np.ones(5))
    for cut in (3, 10, 30, len(data) - 12):
        with pytest.raises(cdr.CdrError):
            cdr.decode_plot_array(data[:cut])
    with pytest.raises(cdr.CdrError, match="encapsulation"):
        cdr.decode_plot_array(b"\x00\x00\x00\x00" + data[4:])
    bad = bytearray(data)
    bad[8 + 4:8 + 8] = (10**6).to_bytes(4, "little")  # plot count far beyond the buffer
    with pytest.raises(cdr.CdrError):
        cdr.decode_plot_array(bytes(bad))


def test_time_conversions_keep_nanoseconds():
    ns = np.array([1_700_000_000_123_456_789, -1_500_000_000, 0])
    t = cdr.ns_to_seconds(ns)
    np.testing.assert_allclose(t, [1_700_000_000.123456789, -1.5, 0.0], rtol=0, atol=3e-7)
    np.testing.assert_array_equal(np.abs(cdr.seconds_to_ns(t) - ns) < 300, True)
    with pytest.raises(ValueError):
        cdr.seconds_to_ns([np.nan])


def test_schema_text_layout_and_definitions_without_an_install(monkeypatch):
    text = cdr.schema_text(cdr.PLOT_ARRAY)
    sep = "\n" + "=" * 80 + "\n"
    assert text.count(sep) == 3
    assert [line for line in text.splitlines() if line.startswith("MSG:")] == [
        "MSG: radar_bias_msgs/RadarPlot", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    installed = {t: (cdr.msg_text(t), cdr.type_hash(t)) for t in (cdr.PLOT, cdr.PLOT_ARRAY, cdr.BIAS_ESTIMATE,
                                                                   cdr.REFERENCE, cdr.REFERENCE_ARRAY)}
    # No ament prefix: our texts from msg_defs/, the hashes computed by rosbags, not looked up.
    monkeypatch.setattr(msgdefs, "ament_prefixes", lambda: [])
    for type_name, (text, digest) in installed.items():
        name = type_name.rsplit("/", 1)[1]
        assert msgdefs.msg_text(type_name) == (REPO / "msg_defs" / "msg" / f"{name}.msg").read_text(encoding="utf-8")
        assert msgdefs.type_hash(type_name) == digest and digest.startswith("RIHS01_") and len(digest) == 71
    assert msgdefs.msg_text(cdr.HEADER) == "builtin_interfaces/Time stamp\nstring frame_id\n"


def _requires_ros():
    try:
        from conftest import requires_ros
    except ImportError:
        return pytest.mark.skip(reason="no conftest")
    return requires_ros


@_requires_ros()
def test_agrees_with_rclpy_serialize_message():
    """Same length as rclpy's serialize_message, rclpy reads ours, we read theirs (padding
    bytes in rclpy's output are uninitialised, so bytes are not compared)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from radar_bias_msgs.msg import BiasEstimate, RadarPlot, RadarPlotArray

    rng = np.random.default_rng(11)
    for trial in range(40):
        n = int(rng.integers(0, 6))
        c = random_columns(rng, n, uniform=trial % 2 == 0)
        c["stamp_ns"] = rng.integers(0, 2**31, n) * 10**9 + rng.integers(0, 10**9, n)
        msg = rclpy_array(RadarPlotArray, RadarPlot, c, {"radar_id": "radar_id", "target_id": "target_id",
                                                         "range": "range_m", "azimuth": "azimuth"}, "h" * (trial % 4))
        ours = cdr.encode_plot_array(c["stamp_ns"], c["radar_id"], c["target_id"], c["range_m"],
                                     c["azimuth"], frame_id=c["frame_id"], header_stamp_ns=0,
                                     header_frame_id=msg.header.frame_id)
        theirs = serialize_message(msg)
        assert len(ours) == len(theirs) and deserialize_message(ours, RadarPlotArray) == msg
        back = cdr.decode_plot_array(theirs)
        assert list(back.radar_id) == list(c["radar_id"]) and list(back.stamp_ns) == list(c["stamp_ns"])
    params = ["R1/azimuth_bias", "R1/range_bias", "R22/azimuth_bias", "R22/time_bias"]
    est = BiasEstimate(radar_ids=["R1", "R22", "R333"], azimuth_bias=[1e-3, 2e-3, 3e-3],
                       covariance=list(np.arange(9.0)), observable=[True, False, True],
                       segment_count=4, plot_count=80, accuracy=1.5e-6, parameters=params,
                       range_bias=[150.0, -1.0, 2.0], range_gain=[1e-4, 0.0, -2e-4], time_bias=[0.5, 0.25, 0.0],
                       full_covariance=list(np.arange(16.0)))
    ours = cdr.encode_bias_estimate(cdr.BiasEstimateMsg(
        0, "", list(est.radar_ids), np.array(est.azimuth_bias), np.arange(9.0).reshape(3, 3),
        np.array([True, False, True]), 4, 80, 1.5e-6, parameters=params, range_bias=np.array(est.range_bias),
        range_gain=np.array(est.range_gain), time_bias=np.array(est.time_bias),
        full_covariance=np.arange(16.0).reshape(4, 4)))
    assert deserialize_message(ours, BiasEstimate) == est
    back = cdr.decode_bias_estimate(serialize_message(est))
    assert back.radar_ids == ["R1", "R22", "R333"] and back.plot_count == 80 and back.parameters == params
    np.testing.assert_array_equal(back.full_covariance, np.arange(16.0).reshape(4, 4))
    np.testing.assert_array_equal(back.time_bias, est.time_bias)


OLD_BIAS_ESTIMATE = """std_msgs/Header header
string[] radar_ids
float64[] azimuth_bias
float64[] covariance
bool[] observable
uint32 segment_count
uint32 plot_count
float64 accuracy
"""


def test_bias_estimate_of_a_log_before_the_appended_fields_decodes():
    """A BiasEstimate of the 2025 layout (serialised by rosbags from the old definition) decodes as
    the paper's model: parameters = λ of every radar, new arrays NaN, full_covariance = covariance."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(OLD_BIAS_ESTIMATE, "old_msgs/msg/BiasEstimate"))
    cls = store.types["old_msgs/msg/BiasEstimate"]
    header = store.types["std_msgs/msg/Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=5, nanosec=7),
                                                frame_id="map")
    cov = np.array([[4.0, 1.0], [1.0, 9.0]])
    old = cls(header=header, radar_ids=["A", "B"], azimuth_bias=np.array([1e-3, -2e-3]),
              covariance=cov.reshape(-1), observable=np.array([True, True]), segment_count=3,
              plot_count=60, accuracy=13.0)
    back = cdr.decode_bias_estimate(bytes(store.serialize_cdr(old, "old_msgs/msg/BiasEstimate")))
    assert back.radar_ids == ["A", "B"] and back.stamp_ns == 5_000_000_007 and back.accuracy == 13.0
    assert back.parameters == ["A/azimuth_bias", "B/azimuth_bias"]
    np.testing.assert_array_equal(back.full_covariance, cov)
    assert np.isnan(back.range_bias).all() and np.isnan(back.range_gain).all() and np.isnan(back.time_bias).all()
