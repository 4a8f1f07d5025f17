"""The bag reader's group path (BagReader.plot_groups: chunks decoded in one pass into arrays) gives
what the per-message path (plot_messages) gives: messages, order, values, counts, warnings and
errors; on real rosbag2 recordings, clean and damaged bags; and estimate's grouping of it
(commands.estimate._groups) cuts and interleaves references as one message at a time did."""

from __future__ import annotations

import math
import shutil
import warnings

import numpy as np
import pytest

from radar_bias_ros.commands import estimate
from radar_bias_ros.io import cdr
from radar_bias_ros.io.bag import BagError, BagWriter, open_bag

T0 = 1_700_000_000 * 10**9
FIELDS = cdr.PlotColumns.FIELDS


def _plots(rng, n: int, radar: str):
    stamps = T0 + np.sort(rng.integers(0, 600 * 10**9, n))
    return (stamps * 1e-9, np.full(n, radar), np.array([f"{a:06X}" for a in rng.integers(0, 2**24, n)], dtype=str),
            rng.uniform(1e3, 4e5, n), rng.uniform(0, 2 * np.pi, n))


def _write(path, n_msgs: int = 900, seed: int = 0, chunk_size: int = 1 << 14, compression: str = "zstd",
           shuffle: bool = False, extras: bool = True):
    """Four radar topics, 4–25 plots per message (a few empty), references and a RadarPlot channel
    among them; shuffle: log times out of file order (chunks overlap)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(n_msgs) if shuffle else np.arange(n_msgs)
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        for k in order.tolist():
            log = T0 + k * 10**8
            n = 0 if k % 97 == 5 else int(rng.integers(4, 26))
            w.write_plots(f"/r{k % 4}/radar_plots", log, *_plots(rng, n, ["TOLMACHEVO_1", "EAST_225", "R3", "N4"][k % 4]))
            if extras and k % 50 == 7:
                w.write("/single/radar_plot", log, cdr.encode_plot(T0 + k, "R3", "ABC123", 1e4, 1.0, "f"), cdr.PLOT)
            if extras and k % 30 == 3:
                refs = cdr.ReferenceColumns(np.array([log]), np.array(["ADSB"]), np.array(["3C660C"]), np.array([1.0]),
                                            np.array([2.0]), np.array([30.0]), np.array([""]), header_stamp_ns=log)
                w.write_references("/adsb/plots", log, refs)
    return path


def _per_message(path):
    reader = open_bag(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            got = [(m.topic, m.log_time_ns, m.plots) for m in reader.plot_messages()]
        except BagError as exc:
            return str(exc), reader
    return got, reader


def _grouped(path):
    reader = open_bag(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            groups = list(reader.plot_groups())
        except BagError as exc:
            return str(exc), reader, []
    for g in groups:  # the per-message arrays agree with the columns
        assert g.counts.sum() == len(g.columns) and len(g.topic) == len(g.log_time_ns) == len(g)
        assert g.columns.header_stamp_ns == g.header_stamp_ns[-1]
    return [m for g in groups for m in g.messages()], reader, groups


def _assert_same_read(path):
    want, r_want = _per_message(path)
    got, r_got, groups = _grouped(path)
    if isinstance(want, str):
        assert got == want
        return want, groups, r_got
    assert len(got) == len(want)
    for (ta, la, ca), (tb, lb, cb) in zip(want, got):
        assert (ta, la) == (tb, lb)
        for f in FIELDS:
            a, b = getattr(ca, f), getattr(cb, f)
            assert a.dtype.kind == b.dtype.kind and np.array_equal(a, b), f
        assert (ca.header_stamp_ns, ca.header_frame_id) == (cb.header_stamp_ns, cb.header_frame_id)
    assert r_got.stats == r_want.stats
    assert r_got.warnings == r_want.warnings
    assert r_got._first_error == r_want._first_error
    if groups:  # the concatenated columns are the messages' end to end
        whole = cdr.PlotColumns.concatenate([g.columns for g in groups])
        for f in FIELDS:
            assert np.array_equal(getattr(whole, f), np.concatenate([getattr(c, f) for _, _, c in want]))
    return want, groups, r_got


def test_real_rosbag2_recordings_with_a_plot_file_beside(tmp_path, shared_data):
    """A bag directory of the real recorder's split files (std_msgs/String chunks, no plot
    channel) and one of ours read as one stream; the recordings alone: the same error."""
    real = shared_data / "rosbag2-recorded" / "multiple_files"
    for name in ("talker", "multiple_files"):
        err, _, _ = _assert_same_read(shared_data / "rosbag2-recorded" / name)
        assert "no plot channels" in err
    bag = tmp_path / "mixed"
    bag.mkdir()
    for f in sorted(real.glob("*.mcap")):
        shutil.copy(f, bag / f.name)
    _write(tmp_path / "ours", n_msgs=300)
    shutil.copy(next((tmp_path / "ours").glob("*.mcap")), bag / "multiple_files_3.mcap")
    want, groups, _ = _assert_same_read(bag)
    assert sum(t != "/single/radar_plot" for t, _, _ in want) == 300 and len(groups) > 1


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_clean_bags_equal_and_chunks_overlapping(tmp_path, compression):
    want, groups, _ = _assert_same_read(_write(tmp_path / "a", compression=compression))
    assert sum(t != "/single/radar_plot" for t, _, _ in want) == 900 and sum(len(c) == 0 for _, _, c in want) > 0 and len(groups) > 10
    assert any(t == "/single/radar_plot" for t, _, _ in want)
    want, _, _ = _assert_same_read(_write(tmp_path / "s", shuffle=True, seed=4))
    times = [t for _, t, _ in want]  # chunks overlapping in time: merged's release order, not a sort
    assert len(times) > 900 and times != sorted(times)


def test_truncated_chunks_and_corrupt_messages(tmp_path):
    _write(tmp_path / "b", n_msgs=600, chunk_size=1 << 15)
    full = (tmp_path / "b" / "b_0.mcap").read_bytes()
    for cut in (len(full) * np.arange(1, 10) // 10).tolist() + [1000, 5000, len(full) - 1]:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(full[:cut])
        want, _, reader = _assert_same_read(path)
        if not isinstance(want, str) and cut < len(full) // 2:
            assert "damaged or truncated" in reader.warnings[0] and f"read {len(want)} plot messages" in reader.warnings[0]
    # bytes flipped inside a chunk: its CRC fails, the file ends there with a warning
    data = bytearray(full)
    data[len(full) // 2:len(full) // 2 + 3] = b"\xff\x00\xff"
    (tmp_path / "flipped.mcap").write_bytes(bytes(data))
    want, _, reader = _assert_same_read(tmp_path / "flipped.mcap")
    assert 0 < len(want) < 600 and "damaged or truncated" in reader.warnings[0]


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_corrupt_messages_rejected_alone_and_a_truncated_chunk(tmp_path, compression):
    """Malformed CDR messages among good ones (truncated, bytes flipped, a bad encapsulation, a
    plot count past the end) in many chunks, then the file cut inside a chunk."""
    rng = np.random.default_rng(11)
    with BagWriter(tmp_path / "c", chunk_size=1 << 15, compression=compression) as w:
        for k in range(1500):
            n = int(rng.integers(4, 26))
            data = bytearray(cdr.encode_plot_array(T0 + np.sort(rng.integers(0, 10**12, n)), np.full(n, f"R{k % 3}"),
                                                   np.array([f"{a:06X}" for a in rng.integers(0, 2**24, n)]),
                                                   rng.uniform(1e3, 4e5, n), rng.uniform(0, 6, n), frame_id="f"))
            if k % 23 == 4:
                data = data[: int(rng.integers(1, len(data)))]
            elif k % 23 == 9:
                at = int(rng.integers(4, len(data) - 3))
                data[at:at + 3] = b"\xff\x00\xff"
            elif k % 23 == 15:
                data[0] = 1
            elif k % 23 == 19:
                data[16:20] = (10**6).to_bytes(4, "little")
            w.write(f"/r{k % 3}/radar_plots", T0 + k * 10**8, bytes(data), cdr.PLOT_ARRAY)
    full = next((tmp_path / "c").glob("*.mcap")).read_bytes()
    want, groups, reader = _assert_same_read(tmp_path / "c")
    assert len(want) > 1200 and reader.stats.rejected_messages >= 3 * 1500 // 23
    assert any("could not be decoded (first: RadarPlotArray" in w for w in reader.warnings)
    (tmp_path / "cut.mcap").write_bytes(full[: len(full) * 3 // 5])
    want, _, reader = _assert_same_read(tmp_path / "cut.mcap")
    assert 500 < len(want) < 1200 and "damaged or truncated" in reader.warnings[0]


def test_a_malformed_message_is_rejected_alone(tmp_path):
    rng = np.random.default_rng(3)
    good = [cdr.encode_plot_array(np.arange(5) + 10**18, np.full(5, "R1"), np.full(5, "ABC123"),
                                  rng.uniform(1e3, 1e5, 5), rng.uniform(0, 6, 5)) for _ in range(80)]
    with BagWriter(tmp_path / "m") as w:
        for k, data in enumerate(good):
            w.write("/r/radar_plots", k, data[: len(data) // 2] if k in (7, 40) else data, cdr.PLOT_ARRAY)
    want, _, reader = _assert_same_read(tmp_path / "m")
    assert len(want) == 78 and reader.stats.rejected_messages == 2


def _old_groups(refs, core, messages, emit, size):
    """The one-message-at-a-time grouping estimate had (the oracle of _groups)."""
    pending = next(refs, None) if refs is not None else None
    group: list = []
    for m in messages:
        if group and (len(group) >= size or (pending is not None and pending[1] <= m[1])):
            yield group
            group = []
        pending = estimate._feed_references(refs, pending, m[1], core, emit)
        group.append(m)
    if group:
        yield group
    estimate._feed_references(refs, pending, math.inf, core, emit)


class _Core:
    def __init__(self, events):
        self.events = events

    def add_reference_columns(self, *columns):
        self.events.append(("ref", len(columns[0])))
        return True


@pytest.mark.parametrize("size", [1, 7, 512])
def test_estimate_groups_cut_and_interleave_references_as_one_message_at_a_time(tmp_path, size):
    bag = _write(tmp_path / "b", n_msgs=700)
    runs = []
    for route in ("old", "new"):
        events: list = []
        reader = open_bag(bag)
        refs = reader.reference_messages()
        emit = lambda: events.append(("emit",))  # noqa: E731
        if route == "old":
            messages = [(m.topic, m.log_time_ns, m.plots) for m in reader.plot_messages()]
            for g in _old_groups(refs, _Core(events), iter(messages), emit, size):
                events.append(("group", [(t, lt) for t, lt, _ in g], sum(len(c) for _, _, c in g)))
        else:
            for g in estimate._groups(refs, _Core(events), reader.plot_groups(), emit, size):
                assert g.counts.sum() == len(g.columns)
                events.append(("group", list(zip(g.topic.tolist(), g.log_time_ns.tolist())), len(g.columns)))
        runs.append(events)
    assert runs[0] == runs[1]
    assert sum(e[0] == "ref" for e in runs[0]) > 10 and sum(e[0] == "group" for e in runs[0]) >= 700 // size


def test_non_utf8_strings_give_the_same_error_text_on_both_routes(tmp_path):
    """Messages whose ids are not valid UTF-8 (beside valid non-ASCII ones) in a real bag: the
    group route and the per-message route reject the same messages with the same text, that of
    cdr.decode_plot_array ("string is not UTF-8"), and keep every other plot."""
    from test_cdr_batch import _with_strings

    rng = np.random.default_rng(3)
    path = tmp_path / "utf8"
    with BagWriter(path, chunk_size=1 << 14) as w:
        for k in range(400):
            if k % 37 == 11:
                data = _with_strings(5, k % 5, k % 3, b"\xc3(")  # a lead byte without its continuation
            elif k % 37 == 12:
                data = _with_strings(5, k % 5, k % 3, "é".encode())
            else:
                t, radar, target, rng_m, az = _plots(rng, 8, "R3")
                data = cdr.encode_plot_array(cdr.seconds_to_ns(t), radar, target, rng_m, az)
            w.write("/r/radar_plots", T0 + k * 10**8, data, cdr.PLOT_ARRAY)
    want, _, reader = _assert_same_read(path)
    assert reader.stats.rejected_messages == sum(k % 37 == 11 for k in range(400)) == 11
    assert "string is not UTF-8" in reader._first_error and "ASCII" not in reader._first_error
    bad = sum(k % 37 == 11 for k in range(400))
    assert sum(len(c) for _, _, c in want) == 8 * (400 - 2 * bad) + 5 * bad
