"""The bag reader's bulk paths: a chunk of Message records split in one pass (io.mcap_scan._message_records)
and plot messages decoded in batches give what the mcap library's reader and per-message decoding give."""

from __future__ import annotations

import struct

import numpy as np

from radar_bias_ros.io import bag as bagmod
from radar_bias_ros.io import cdr, mcap_scan
from radar_bias_ros.io.bag import BagWriter, open_bag


def _write(path, n_msgs: int = 300, seed: int = 0):
    rng = np.random.default_rng(seed)
    with BagWriter(path, chunk_size=1 << 14) as w:  # small chunks: many of them
        for k in range(n_msgs):
            n = int(rng.integers(0, 26))
            stamps = (1_700_000_000 + k) * 10**9 + np.sort(rng.integers(0, 10**9, n))
            w.write_plots(f"/r{k % 3}/radar_plots", int(stamps.max()) if n else k, stamps * 1e-9,
                          np.full(n, f"R{k % 3}"), np.array([f"{a:06X}" for a in rng.integers(0, 2**24, n)], dtype=str),
                          rng.uniform(1e3, 4e5, n), rng.uniform(0, 2 * np.pi, n))
    return path


def _read(path):
    r = open_bag(path)
    return [(m.topic, m.log_time_ns, m.plots) for m in r.plot_messages()], r.stats


def test_bulk_record_split_equals_the_mcap_library(tmp_path, monkeypatch):
    path = _write(tmp_path / "b")
    fast, fast_stats = _read(path)
    monkeypatch.setattr(mcap_scan, "_message_records", lambda records: None)  # the library for every chunk
    slow, slow_stats = _read(path)
    assert len(fast) == len(slow) == 300 and fast_stats == slow_stats
    for (ta, la, ca), (tb, lb, cb) in zip(fast, slow):
        assert (ta, la) == (tb, lb)
        for f in ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id"):
            assert np.array_equal(getattr(ca, f), getattr(cb, f))


def test_message_records_refuses_anything_but_messages():
    msg = struct.pack("<BQHIQQ", 5, 22 + 3, 1, 0, 7, 7) + b"abc"
    assert bagmod._message_records(msg + msg) == [(7, 1, b"abc"), (7, 1, b"abc")]
    channel = struct.pack("<BQ", 4, 4) + b"\x00" * 4
    assert bagmod._message_records(msg + channel) is None  # a channel inside the chunk
    assert bagmod._message_records(msg[:-1]) is None  # cut short
    assert bagmod._message_records(msg + b"\x05") is None  # a partial record head
    assert bagmod._message_records(struct.pack("<BQ", 5, 2**63) + b"\x00" * 30) is None  # absurd length
    assert bagmod._message_records(b"") == []


def test_a_malformed_message_is_rejected_alone(tmp_path):
    rng = np.random.default_rng(3)
    good = [cdr.encode_plot_array(np.arange(5) + 10**18, np.full(5, "R1"), np.full(5, "ABC123"),
                                  rng.uniform(1e3, 1e5, 5), rng.uniform(0, 6, 5)) for _ in range(20)]
    with BagWriter(tmp_path / "m") as w:
        for k, data in enumerate(good):
            w.write("/r/radar_plots", k, data[: len(data) // 2] if k == 7 else data, cdr.PLOT_ARRAY)
    msgs, stats = _read(tmp_path / "m")
    assert len(msgs) == 19 and stats.rejected_messages == 1 and stats.plots == 95
    assert [m[1] for m in msgs] == [k for k in range(20) if k != 7]
