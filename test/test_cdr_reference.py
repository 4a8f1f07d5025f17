"""ReferencePlotArray / ReferencePlot CDR: agreement with mcap_ros2 (both ways) and rclpy."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers.cdr import random_ids, rclpy_array
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from radar_bias_ros.io import cdr

try:
    from conftest import requires_ros
except ImportError:  # pragma: no cover
    requires_ros = pytest.mark.skip(reason="no conftest")


def columns(rng, n, uniform):
    return dict(stamp_ns=rng.integers(-2**60, 2**60, n), source_id=random_ids(rng, n, uniform, "A", 6),
                target_id=random_ids(rng, n, uniform, "", 8), x=rng.normal(size=n) * 1e5,
                y=rng.normal(size=n) * 1e5, sigma=rng.uniform(1, 100, n), frame_id=random_ids(rng, n, uniform, "", 4))


def encode(c, **kw):
    return cdr.encode_reference_array(c["stamp_ns"], c["source_id"], c["target_id"], c["x"], c["y"],
                                      c["sigma"], frame_id=c["frame_id"], **kw)


@pytest.mark.parametrize("uniform", [True, False])
def test_reference_array_matches_mcap_ros2_decoder(uniform):
    rng = np.random.default_rng(5)
    dec = generate_dynamic(cdr.REFERENCE_ARRAY, cdr.schema_text(cdr.REFERENCE_ARRAY))[cdr.REFERENCE_ARRAY]
    for trial in range(150):
        n = int(rng.integers(0, 9))
        c = columns(rng, n, uniform)
        hdr = "h" * (trial % 5)  # moves the first element's alignment
        data = encode(c, header_stamp_ns=trial, header_frame_id=hdr)
        assert data[:4] == b"\x00\x01\x00\x00" and len(data) % 4 == 0
        msg = dec(data)
        assert msg.header.frame_id == hdr and msg.header.stamp.nanosec == trial and len(msg.plots) == n
        for i, p in enumerate(msg.plots):
            assert (p.source_id, p.target_id, p.header.frame_id) == (c["source_id"][i], c["target_id"][i],
                                                                    c["frame_id"][i])
            assert p.header.stamp.sec * 10**9 + p.header.stamp.nanosec == c["stamp_ns"][i]
            assert (p.x, p.y, p.sigma) == (c["x"][i], c["y"][i], c["sigma"][i])
        cols = cdr.decode_reference_array(data)
        for name in ("stamp_ns", "source_id", "target_id", "x", "y", "sigma", "frame_id"):
            np.testing.assert_array_equal(getattr(cols, name), c[name])
        assert (cols.header_stamp_ns, cols.header_frame_id) == (trial, hdr)
        assert cdr.encode_reference_columns(cols) == data


def test_decoder_reads_mcap_ros2_encoding_and_single_report():
    enc = serialize_dynamic(cdr.REFERENCE_ARRAY, cdr.schema_text(cdr.REFERENCE_ARRAY))[cdr.REFERENCE_ARRAY]
    plots = [{"header": {"stamp": {"sec": 100 + i, "nanosec": 7 * i}, "frame_id": f}, "source_id": s,
              "target_id": t, "x": 1.5 * i, "y": -2.0 * i, "sigma": 30.0 + i}
             for i, (f, s, t) in enumerate(zip(["", "a", "bb", ""], ["ADSB", "ADSB", "MLAT1", "A"],
                                                ["3C660C", "", "ABCDEF", "X"]))]
    cols = cdr.decode_reference_array(enc({"header": {"stamp": {"sec": 5, "nanosec": 6}, "frame_id": "map"},
                                           "plots": plots}))
    assert list(cols.source_id) == ["ADSB", "ADSB", "MLAT1", "A"]
    assert list(cols.target_id) == ["3C660C", "", "ABCDEF", "X"]
    assert list(cols.sigma) == [30.0, 31.0, 32.0, 33.0] and list(cols.y) == [0.0, -2.0, -4.0, -6.0]
    assert list(cols.stamp_ns) == [(100 + i) * 10**9 + 7 * i for i in range(4)]
    assert cols.header_stamp_ns == 5 * 10**9 + 6 and cols.header_frame_id == "map"
    one = serialize_dynamic(cdr.REFERENCE, cdr.schema_text(cdr.REFERENCE))[cdr.REFERENCE]
    data = one(plots[2])
    assert cdr.encode_reference(100 * 10**9 + 2 * 10**9 + 14, "MLAT1", "ABCDEF", 3.0, -4.0, 32.0, "bb") == data
    back = cdr.decode_reference(data)
    assert (back.source_id[0], back.target_id[0], back.x[0], back.sigma[0]) == ("MLAT1", "ABCDEF", 3.0, 32.0)


def test_malformed_reference_buffers_raise():
    good = cdr.encode_reference_array([1, 2], ["ADSB"] * 2, ["A", "B"], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    for bad in (good[:-9], good[:20], b"\x01\x00\x00\x00" + good[4:], good[:12] + b"\xff\xff\xff\x7f" + good[16:]):
        with pytest.raises(cdr.CdrError):
            cdr.decode_reference_array(bad)
    with pytest.raises(ValueError):
        cdr.encode_reference_array([1], ["ADSB"], ["A"], [1.0, 2.0], [3.0], [5.0])


@requires_ros
def test_reference_agrees_with_rclpy_serialize_message():
    from rclpy.serialization import deserialize_message, serialize_message
    from radar_bias_msgs.msg import ReferencePlot, ReferencePlotArray

    rng = np.random.default_rng(13)
    for trial in range(40):
        n = int(rng.integers(0, 6))
        c = columns(rng, n, uniform=trial % 2 == 0)
        c["stamp_ns"] = rng.integers(0, 2**31, n) * 10**9 + rng.integers(0, 10**9, n)
        fields = {f: f for f in ("source_id", "target_id", "x", "y", "sigma")}
        msg = rclpy_array(ReferencePlotArray, ReferencePlot, c, fields, "h" * (trial % 4))
        ours = encode(c, header_stamp_ns=0, header_frame_id=msg.header.frame_id)
        theirs = serialize_message(msg)
        assert len(ours) == len(theirs) and deserialize_message(ours, ReferencePlotArray) == msg
        back = cdr.decode_reference_array(theirs)
        assert list(back.target_id) == list(c["target_id"]) and list(back.stamp_ns) == list(c["stamp_ns"])
        assert list(back.sigma) == list(c["sigma"])
    one = ReferencePlot(source_id="ADSB", target_id="3C660C", x=1.0, y=2.0, sigma=30.0)
    one.header.stamp.sec = 7
    assert deserialize_message(cdr.encode_reference(7 * 10**9, "ADSB", "3C660C", 1.0, 2.0, 30.0), ReferencePlot) == one
