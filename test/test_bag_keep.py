"""A bag whose writing failed part-way is kept: io.mcap_repair.end_torn ends a file cut anywhere
after its last whole record, and BagWriter.keep() closes a writer broken by a real write error
(a file size limit, RLIMIT_FSIZE, in a child process: EFBIG as on a full disk) as a valid bag
holding exactly the messages that reached the file, counted right in metadata.yaml."""

from __future__ import annotations

import json
from collections import Counter
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from radar_bias_ros.io.bag import BagWriter, open_bag
from radar_bias_ros.io.mcap_repair import _cut_points, end_torn

T0 = 1_700_000_000 * 10**9
TOPICS = ("/a/radar_plots", "/b/radar_plots")


def _message(k: int) -> bytes:
    """Plot message k: 20 plots, random (poorly compressible) values, seeded by k."""
    from radar_bias_ros.io import cdr

    rng = np.random.default_rng(k)
    return cdr.encode_plot_array(T0 + k * 10**8 + np.arange(20), np.full(20, "R1"),
                                 np.array([f"{a:06X}" for a in rng.integers(0, 2**24, 20)]),
                                 rng.uniform(1e3, 4e5, 20), rng.uniform(0, 6, 20))


def _mcap_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) in file order, by the mcap library's reader (not ours)."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _expected(n: int) -> list[tuple[str, int, bytes]]:
    return [(TOPICS[k % 2], T0 + k * 10**8, _message(k)) for k in range(n)]


def _assert_valid_prefix(bag: Path, received: int) -> int:
    """The bag reads cleanly (mcap's reader and ours) and holds messages 0..n-1 of those sent,
    n > 0; metadata.yaml counts exactly them; returns n."""
    mcap = bag / f"{bag.name}_0.mcap"
    got = _mcap_messages(mcap)
    n = len(got)
    assert 0 < n <= received and got == _expected(n)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == n
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {t: sum(1 for g in got if g[0] == t) for t in TOPICS}
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == (n - 1) * 10**8
    reader = open_bag(bag)
    assert len(reader.read_columns()) == 20 * n and not reader.warnings
    return n


def test_end_torn_keeps_every_whole_record_wherever_the_file_was_cut(tmp_path):
    with BagWriter(tmp_path / "full", chunk_size=1 << 13) as w:
        for topic, t, data in _expected(300):
            w.write(topic, t, data, "radar_bias_msgs/msg/RadarPlotArray")
    full = (tmp_path / "full" / "full_0.mcap").read_bytes()
    whole = _mcap_messages(tmp_path / "full" / "full_0.mcap")
    rng = np.random.default_rng(1)
    cuts = sorted({*rng.integers(0, len(full), 60).tolist(), 0, 7, 8, 30, len(full) - 1, len(full)})
    kept_before = 0
    for cut in cuts:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(full[:cut])
        kept = end_torn(path)
        if kept.size == 0:  # not even magic and header: nothing to keep, the file left as it was
            assert cut < 100 and kept.messages == 0 and path.read_bytes() == full[:cut]
            continue
        assert kept.size == path.stat().st_size
        got = _mcap_messages(path)
        assert got == whole[:len(got)] and len(got) == kept.messages >= kept_before
        with open(path, "rb") as f:
            ids = [c.id for _, c, _ in make_reader(f).iter_messages(log_time_order=False)]
        assert kept.counts == dict(Counter(ids))
        kept_before = len(got)
    assert kept_before == 300  # the whole file, its summary cut: every message kept


CHILD = r"""
import json, resource, sys
from pathlib import Path
sys.path.insert(0, {test_dir!r})
from test_bag_keep import TOPICS, _expected
from radar_bias_ros.io.bag import BagWriter

out = []
for limit in {limits!r}:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    w = BagWriter(Path({base!r}) / f"bag{{limit}}", chunk_size=1 << 13)
    error = ""
    try:
        for topic, t, data in _expected(400):
            w.write(topic, t, data, "radar_bias_msgs/msg/RadarPlotArray")
    except OSError as exc:
        error = str(exc)
    kept = w.keep()
    out.append({{"limit": limit, "error": error, "received": w.received, "kept": kept}})
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
print(json.dumps(out))
"""


def test_keep_after_a_real_write_error_at_many_file_size_limits(tmp_path):
    """Limits anywhere from inside the first chunk to most of the file: the write that crosses
    the limit raises EFBIG (File too large), keep() leaves a valid bag of the messages before."""
    with BagWriter(tmp_path / "ref", chunk_size=1 << 13) as w:  # the same bytes the child writes
        for topic, t, data in _expected(400):
            w.write(topic, t, data, "radar_bias_msgs/msg/RadarPlotArray")
    ends = _cut_points(tmp_path / "ref" / "ref_0.mcap")
    # a record ending exactly at the limit, or 20 bytes before it: the 50-byte end of the file
    # does not fit after it, so the record before is where the file ends
    tight = [ends[len(ends) // 3], ends[len(ends) // 2] + 20]
    limits = [600, 3000, 9000, 20_000, 33_000, 50_000, 77_777, 120_000, *tight]
    script = CHILD.format(test_dir=str(Path(__file__).parent), limits=limits, base=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    kept_some = 0
    for r in results:
        bag = tmp_path / f"bag{r['limit']}"
        assert "File too large" in r["error"] and r["received"] < 400, r
        assert not list(tmp_path.glob(f".bag{r['limit']}.partial-*"))  # no temporary left behind
        if r["kept"] == 0:  # the limit fell before the first chunk was whole: nothing kept, no bag
            assert not bag.exists() and r["limit"] < 10_000, r
            continue
        assert _assert_valid_prefix(bag, r["received"]) == r["kept"]
        assert (bag / f"{bag.name}_0.mcap").stat().st_size <= r["limit"]
        kept_some += 1
    assert kept_some >= 8
    for r, limit in zip(results[-2:], tight):  # the record ending at (or 20 bytes before) the limit is given up
        size = (tmp_path / f"bag{limit}" / f"bag{limit}_0.mcap").stat().st_size
        assert size <= limit and size - 50 in ends and size - 50 < limit - 50, (size, limit)
    print("limit → kept of received:", [(r["limit"], r["kept"], r["received"]) for r in results])


def test_keep_of_a_healthy_writer_keeps_everything_and_of_an_empty_one_nothing(tmp_path):
    old = tmp_path / "old"
    with BagWriter(old) as w:
        w.write(*_expected(1)[0], "radar_bias_msgs/msg/RadarPlotArray")
    before = {p.name: p.read_bytes() for p in old.iterdir()}
    w = BagWriter(old, overwrite=True)
    w.add_topic(TOPICS[0], "radar_bias_msgs/msg/RadarPlotArray")
    assert w.keep() == 0  # nothing recorded: the old bag stays exactly as it was
    assert {p.name: p.read_bytes() for p in old.iterdir()} == before and len(list(tmp_path.iterdir())) == 1
    w = BagWriter(old, overwrite=True)
    for topic, t, data in _expected(57):
        w.write(topic, t, data, "radar_bias_msgs/msg/RadarPlotArray")
    assert w.keep() == 57  # the failure was elsewhere: every message, a complete file (summary)
    assert _assert_valid_prefix(old, 57) == 57
    with pytest.raises(ValueError, match="closed"):
        w.keep()


def test_keep_empty_never_replaces_an_old_bag_by_an_empty_one(tmp_path):
    """keep(keep_empty=True) with no message over an existing bag (overwrite): the old bag holds
    messages and the new one none, so the old one stays as it was (it used to be replaced by an
    empty bag: a clean stop of `record --overwrite` that received nothing lost the old recording)."""
    old = tmp_path / "old"
    with BagWriter(old) as w:
        w.write(TOPICS[0], T0, _message(0), "radar_bias_msgs/msg/RadarPlotArray")
    before = {p.name: p.read_bytes() for p in old.iterdir()}
    w = BagWriter(old, overwrite=True)
    w.add_topic(TOPICS[0], "radar_bias_msgs/msg/RadarPlotArray")
    assert w.keep(keep_empty=True) == 0
    assert {p.name: p.read_bytes() for p in old.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]
    new = tmp_path / "new"  # with nothing there, a clean empty recording still makes an empty bag
    w = BagWriter(new)
    w.add_topic(TOPICS[0], "radar_bias_msgs/msg/RadarPlotArray")
    assert w.keep(keep_empty=True) == 0
    assert sorted(p.name for p in new.iterdir()) == ["metadata.yaml", "new_0.mcap"]
