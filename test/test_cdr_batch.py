"""Bulk RadarPlotArray decoding (io.cdr_batch) equals per-message decoding (cdr.decode_plot_array),
message for message, on random, real-shaped and malformed messages."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2._dynamic import serialize_dynamic

from radar_bias_ros.io import cdr
from radar_bias_ros.io.cdr_batch import decode_plot_arrays

FIELDS = ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id")


def _message(rng, n: int, mixed: bool, header: str = "") -> bytes:
    def ids(prefix, maxlen):
        if not mixed:
            return np.full(n, prefix + "x" * int(rng.integers(0, maxlen)))
        return np.array([prefix + "x" * int(rng.integers(0, maxlen)) for _ in range(n)], dtype=str)

    return cdr.encode_plot_array(rng.integers(-2**60, 2**60, n), ids("R", 6), ids("T", 8),
                                 rng.normal(size=n) * 1e5, rng.uniform(0, 2 * np.pi, n), frame_id=ids("", 4),
                                 header_stamp_ns=int(rng.integers(0, 2**40)), header_frame_id=header)


def _per_message(buffers):
    """The reference: cdr.decode_plot_array one message at a time."""
    out = []
    for b in buffers:
        try:
            out.append(cdr.decode_plot_array(b))
        except cdr.CdrError as exc:  # every refusal, non-UTF-8 strings included (no other exception)
            out.append(str(exc))
    return out


def _equal(a, b) -> bool:
    """Equal values; floats compared bit for bit (a corrupted value may be NaN)."""
    if a.dtype.kind == "f":
        return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))
    return np.array_equal(a, b)


def _assert_same(buffers):
    batch = decode_plot_arrays(buffers)
    ref = _per_message(buffers)
    assert batch.errors == [(i, r) for i, r in enumerate(ref) if isinstance(r, str)]
    good = [r for r in ref if not isinstance(r, str)]
    assert batch.counts.tolist() == [len(r) if not isinstance(r, str) else -1 for r in ref]
    whole = cdr.PlotColumns.concatenate(good)
    for f in FIELDS:
        got, want = getattr(batch.columns, f), getattr(whole, f)
        assert got.dtype.kind == want.dtype.kind and _equal(got, want), f
    for i, r in enumerate(ref):
        one = batch.message(i)
        if isinstance(r, str):
            assert one is None
            continue
        assert (one.header_stamp_ns, one.header_frame_id) == (r.header_stamp_ns, r.header_frame_id)
        for f in FIELDS:
            assert _equal(getattr(one, f), getattr(r, f)), (i, f)
    return batch


@pytest.mark.parametrize("mixed", [False, True])
def test_random_messages(mixed):
    rng = np.random.default_rng(5)
    for trial in range(12):
        bufs = [_message(rng, int(rng.integers(0, 30)), mixed, "h" * int(rng.integers(0, 6)))
                for _ in range(int(rng.integers(1, 60)))]
        _assert_same(bufs)


def test_real_shaped_messages():
    """One radar per message, fixed-width Mode S ids, 4–25 plots; a mixed batch of radars."""
    rng = np.random.default_rng(9)
    bufs = []
    for i in range(300):
        n = int(rng.integers(4, 26))
        rid = ["TOLMACHEVO_1", "EAST_225", "NORTH_380"][i % 3]
        tid = np.array([f"{a:06X}" for a in rng.integers(0, 2**24, n)])
        stamps = (1.7e9 + i + np.sort(rng.uniform(0, 1, n))) * 1e9
        bufs.append(cdr.encode_plot_array(stamps.astype(np.int64), np.full(n, rid), tid, rng.uniform(1e3, 4e5, n),
                                          rng.uniform(0, 2 * np.pi, n)))
    batch = _assert_same(bufs)
    assert len(batch.columns) > 3000 and not batch.errors


def test_independent_encoder():
    """Bytes of mcap_ros2's encoder (non-ASCII and empty strings among them) decode alike."""
    enc = serialize_dynamic(cdr.PLOT_ARRAY, cdr.schema_text(cdr.PLOT_ARRAY))[cdr.PLOT_ARRAY]
    rng = np.random.default_rng(2)
    bufs = []
    for k in range(40):
        names = ["", "a", "ü", "R22", "Ωmega", "3C660C"]
        plots = [{"header": {"stamp": {"sec": int(rng.integers(0, 2**31)), "nanosec": int(rng.integers(0, 10**9))},
                             "frame_id": names[(k + i) % 6]},
                  "radar_id": names[(k + 2 * i) % 6], "target_id": names[(k + 3 * i) % 6],
                  "range": float(rng.normal()), "azimuth": float(rng.normal())} for i in range(k % 7)]
        bufs.append(enc({"header": {"stamp": {"sec": k, "nanosec": 3}, "frame_id": names[k % 6]}, "plots": plots}))
    _assert_same(bufs)


def test_malformed_message_rejected_alone():
    rng = np.random.default_rng(4)
    good = [_message(rng, int(rng.integers(1, 20)), k % 2 == 1, "hdr") for k in range(30)]
    bad = list(good)
    bad[1] = good[1][: len(good[1]) // 2]  # truncated inside a plot
    bad[4] = b"\x01\x00\x00\x00" + good[4][4:]  # big-endian header
    bad[6] = b""  # empty buffer
    bad[8] = good[8][:3]  # shorter than the encapsulation header
    b = bytearray(good[10])
    b[20:24] = (10**6).to_bytes(4, "little")  # absurd plot count (after "hdr": 4 + 8 + 4 + 4 bytes)
    bad[10] = bytes(b)
    b = bytearray(good[12])
    b[-17] = ord("Z")  # the last string's NUL byte … or a value byte; either way decided per message
    bad[12] = bytes(b)
    b = bytearray(good[14])
    b[12:16] = (2**31).to_bytes(4, "little")  # header frame_id length far past the end
    bad[14] = bytes(b)
    b = bytearray(good[16])
    b[16:19] = "é".encode() + b"r"  # non-ASCII bytes in the header frame_id
    bad[16] = bytes(b)
    batch = _assert_same(bad)
    assert {i for i, _ in batch.errors} >= {1, 4, 6, 8, 10, 14}
    assert sum(batch.counts[batch.counts > 0]) > sum(len(cdr.decode_plot_array(good[i])) for i in range(20, 30))


def test_every_single_byte_corruption_is_decided_as_alone():
    """Each byte of a small message flipped in turn, inside a batch of good ones."""
    rng = np.random.default_rng(8)
    good = [_message(rng, 3, True, "ab"), _message(rng, 2, False)]
    for pos in range(4, len(good[0])):
        for value in (0, 0x80, 0xFF):
            b = bytearray(good[0])
            b[pos] = value
            _assert_same([good[1], bytes(b), good[1]])


def test_empty_batch_and_empty_messages():
    assert len(decode_plot_arrays([]).columns) == 0
    rng = np.random.default_rng(1)
    _assert_same([_message(rng, 0, False), _message(rng, 0, False, "x")])


def _with_strings(n: int, plot: int, field: int, body: bytes) -> bytes:
    """A message of n plots whose field (0 frame_id, 1 radar_id, 2 target_id) of plot `plot`
    is replaced by `body` (same byte length as the placeholder "QQ")."""
    names = [np.full(n, "fr"), np.full(n, "R1"), np.array([f"T{i:03d}" for i in range(n)])]
    names[field] = names[field].astype("<U4")
    names[field][plot] = "QQ"
    data = cdr.encode_plot_array(np.arange(n) * 10**9, names[1], names[2], np.full(n, 1e5), np.full(n, 1.0),
                                 frame_id=names[0])
    assert data.count(b"QQ\x00") == 1
    return data.replace(b"QQ\x00", body + b"\x00")


@pytest.mark.parametrize("batch_size", [1, 5, 40])  # alone, the small-batch loop, the bulk walk
def test_non_utf8_strings_refused_with_the_per_message_text(batch_size):
    """A string that is not valid UTF-8, in any field of the first, a middle or the last plot, is
    refused with decode_plot_array's own words ("string is not UTF-8"), never "not ASCII"; valid
    non-ASCII UTF-8 there decodes to its text."""
    rng = np.random.default_rng(6)
    for n in (1, 3, 6):
        for plot in sorted({0, n // 2, n - 1}):
            for field in range(3):
                bad, good = _with_strings(n, plot, field, b"\xff\xfe"), _with_strings(n, plot, field, "é".encode())
                with pytest.raises(cdr.CdrError, match="string is not UTF-8"):
                    cdr.decode_plot_array(bad)
                filler = [_message(rng, 4, False) for _ in range(batch_size - 1)]
                batch = _assert_same([*filler[:batch_size // 2], bad, good, *filler[batch_size // 2:]])
                (i, text), = batch.errors
                assert i == batch_size // 2 and "string is not UTF-8" in text and "ASCII" not in text, text
                decoded = batch.message(i + 1)
                column = (decoded.frame_id, decoded.radar_id, decoded.target_id)[field]
                assert column[plot] == "é"
