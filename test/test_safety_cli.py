"""The command line never destroys what the user owns, and hostile files give one line, not a
traceback nor gigabytes (issue 14)."""

from __future__ import annotations

import io
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from _helpers.cli import BIN, simulated_bag
from _helpers.cli import assert_one_line_error as one_line_error
from _helpers.cli import radar_bias as cli
from _helpers.cli import tree as snapshot
from conftest import ROOT

EXE = str(BIN / "radar-bias")
CONFIG = ROOT / "config" / "novosibirsk.yaml"


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return simulated_bag(tmp_path_factory.mktemp("sim") / "bag", CONFIG, 300, 4)


# --------------------------------------------------------------------------- item 2


@pytest.mark.parametrize("which", ["bag", "mcap", "config", "parent"])
def test_estimate_never_writes_over_its_input(tmp_path, bag, which):
    work = tmp_path / "work"
    work.mkdir()
    data = work / "bag"
    data.mkdir()
    for f in bag.iterdir():
        (data / f.name).write_bytes(f.read_bytes())
    config = work / "config.yaml"
    config.write_bytes(CONFIG.read_bytes())
    before = snapshot(work)
    out = {"bag": data, "mcap": data, "config": config, "parent": work}[which]
    source = next(data.glob("*.mcap")) if which == "mcap" else data
    r = cli("estimate", source, "--config", config, "--out", out, "--overwrite")
    one_line_error(r, "input")
    assert snapshot(work) == before


@pytest.mark.parametrize("command", ["simulate", "accuracy-map"])
def test_other_outputs_never_overwrite_the_config(tmp_path, command):
    config = tmp_path / "config.yaml"
    config.write_bytes(CONFIG.read_bytes())
    args = ["--duration", "60"] if command == "simulate" else []
    r = cli(command, "--config", config, "--out", config if command == "accuracy-map" else tmp_path, *args,
            "--overwrite" if command == "simulate" else "--units=mrad")
    one_line_error(r, "input")
    assert config.read_bytes() == CONFIG.read_bytes()


# --------------------------------------------------------------------------- item 6


BOGUS = {
    "header_length_01": b"\x89MCAP0\r\n" + b"\x01" * 40,
    "header_length_ff": b"\x89MCAP0\r\n" + b"\x01" + b"\xff" * 8 + b"\x00" * 40,
    "chunk_length_ff": b"\x89MCAP0\r\n" + b"\x06" + b"\xff" * 8 + b"\x00" * 40,
    "message_short": b"\x89MCAP0\r\n" + b"\x05" + struct.pack("<Q", 3) + b"\x00" * 40,
}


@pytest.mark.parametrize("name", sorted(BOGUS))
@pytest.mark.parametrize("command", ["estimate", "replay"])
def test_bogus_record_lengths_give_one_line(tmp_path, name, command):
    f = tmp_path / "bad.mcap"
    f.write_bytes(BOGUS[name])
    args = ["--config", CONFIG] if command == "estimate" else ["--wait-subscribers", "0", "--fast"]
    one_line_error(cli(command, f, *args, timeout=60))


def test_damage_after_good_messages_keeps_them_and_warns(tmp_path):
    """Everything before a bogus record length is used, then one warning; exit 0."""
    from radar_bias_ros.io.bag import BagWriter, open_bag

    with BagWriter(tmp_path / "good", chunk_size=20_000) as w:
        for k in range(300):
            t = 1.8e9 + k + np.arange(4) * 0.01
            w.write_plots("/radar_plots", int(t[-1] * 1e9), t, np.array(["TOLMACHEVO_1", "EAST_225"] * 2),
                          np.full(4, "T1"), np.full(4, 5e4), np.full(4, 1.0))
    mcap = next((tmp_path / "good").glob("*.mcap"))
    data = mcap.read_bytes()
    # cut at the start of a chunk in the middle, then append a chunk claiming 2^64-1 bytes
    offsets, pos = [], 8
    stream = io.BytesIO(data)
    stream.seek(8)
    while True:
        op, n = struct.unpack("<BQ", stream.read(9))
        if op == 6:
            offsets.append(pos)
        if op in (15, 2):
            break
        stream.seek(n, 1)
        pos += 9 + n
    assert len(offsets) >= 2
    cut = offsets[len(offsets) // 2]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:cut] + b"\x06" + b"\xff" * 8 + b"\x00" * 64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = sum(len(m.plots) for m in open_bag(bad).plot_messages())
    full = sum(len(m.plots) for m in open_bag(mcap).plot_messages())
    assert 0 < got < full and len(caught) == 1 and f"at byte {cut}" in str(caught[0].message)
    r = cli("estimate", bad, "--config", CONFIG)
    assert r.returncode == 0 and "warning" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len([ln for ln in r.stderr.splitlines() if ln.strip()]) == 1


# --------------------------------------------------------------------------- item 9 (bag part)


def _bomb_mcap(path: Path, declared: int, unpacked: int) -> None:
    """An mcap whose one zstd chunk declares `declared` bytes and unpacks to `unpacked` zeros."""
    import zstandard
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, Header

    c = zstandard.ZstdCompressor(level=3).compressobj()
    zeros = b"\x00" * (16 << 20)
    payload = b"".join(c.compress(zeros) for _ in range(unpacked // len(zeros))) + c.flush()
    rb = RecordBuilder()
    Header(profile="ros2", library="bomb").write(rb)
    Chunk(compression="zstd", data=payload, message_start_time=0, message_end_time=0,
          uncompressed_crc=0, uncompressed_size=declared).write(rb)
    path.write_bytes(b"\x89MCAP0\r\n" + rb.end())


@pytest.mark.parametrize("declared, unpacked", [(2 << 30, 2 << 30), (1 << 20, 2 << 30)])
def test_a_zstd_bomb_is_refused_without_the_gigabytes(tmp_path, declared, unpacked):
    f = tmp_path / "bomb.mcap"
    _bomb_mcap(f, declared, unpacked)
    assert f.stat().st_size < 100_000
    r = subprocess.run([sys.executable, "-c", RSS_OF, EXE, "estimate", str(f), "--config", str(CONFIG)],
                       capture_output=True, text=True, timeout=120)
    rss = int(r.stdout.split()[-1]) / 1e3
    r.stdout = ""
    one_line_error(r)
    assert rss < 400, f"peak RSS {rss:.0f} MB"


# runs argv[1:], passes its exit code and stderr through, prints its peak RSS [kB]
RSS_OF = """import resource, subprocess, sys
r = subprocess.run(sys.argv[1:], stderr=subprocess.PIPE, text=True)
sys.stderr.write(r.stderr)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
sys.exit(r.returncode)"""


# --------------------------------------------------------------------------- item 3


def test_distinct_target_ids_cannot_grow_memory_without_bound():
    """Every message brings 1000 new aircraft: at most max_aircraft are followed; the ones heard
    longest ago are evicted (counted), and memory stays flat."""
    import tracemalloc

    from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    settings = EstimatorSettings.from_parameters({**cfg.parameters, "segment.max_aircraft": 2000})
    est = OnlineEstimator(cfg.network, settings)
    rid = cfg.network.radar_ids

    def feed(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            est.add_columns(np.full(1000, 1.8e9 + 0.2 * k), np.full(1000, rid[k % len(rid)]),
                            np.char.add(f"T{k}_", np.arange(1000).astype(str)), np.full(1000, 5e4),
                            np.full(1000, 1.0))
            assert est.segmenter.open_count <= 2000
    feed(0, 100)  # past the reorder window and the gap: a steady state
    tracemalloc.start()
    feed(100, 200)
    first = tracemalloc.get_traced_memory()[1]
    tracemalloc.reset_peak()
    feed(200, 400)
    later = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    stats = est.statistics()
    # beyond the cap: the aircraft heard longest ago are evicted; new ones beyond it in one step refused
    assert stats["segments"]["evicted"] >= 2000 and stats["rejected"]["aircraft_limit"] >= 50_000, stats
    assert later < 1.5 * first + 5e6, (first, later)


# --------------------------------------------------------------------------- item 7


def _list_bomb(levels: int) -> str:
    lines = ['a0: &a0 ["x","x","x","x","x","x","x","x","x"]']
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels + 1)]
    return "/**:\n  ros__parameters:\n" + "".join(f"    {ln}\n" for ln in lines) + f"    radar_ids: *a{levels}\n"


def _dict_bomb(levels: int) -> str:
    lines = ["d0: &d0 {k: 1}"] + [f"d{i}: &d{i} {{a: *d{i - 1}, b: *d{i - 1}}}" for i in range(1, levels + 1)]
    body = "".join(f"    {ln}\n" for ln in lines)
    return (CONFIG.read_text() + "\n/**/bias_estimator:\n  ros__parameters:\n" + body
            + f"    segment: *d{levels}\n/**/accuracy_server:\n  ros__parameters:\n" + body + f"    x: *d{levels}\n")


@pytest.mark.parametrize("name", ["list", "dict", "recursive", "deep"])
def test_yaml_bombs_are_refused_at_once_with_a_short_message(tmp_path, name):
    text = {"list": _list_bomb(9), "dict": _dict_bomb(24), "recursive": "/**:\n  ros__parameters:\n    radar_ids: &r [*r]\n",
            "deep": "/**:\n  ros__parameters:\n    radar_ids: " + "[" * 20000 + "]" * 20000 + "\n"}[name]
    f = tmp_path / "bomb.yaml"
    f.write_text(text)
    one_line_error(cli("accuracy", "--config", f, "--at", "1,1", timeout=20))
    one_line_error(cli("estimate", f, "--config", f, timeout=20))


def test_accuracy_server_with_a_yaml_bomb_config_file_exits_2(tmp_path):
    f = tmp_path / "bomb.yaml"
    f.write_text(_list_bomb(9))
    r = subprocess.run([str(Path(sys.prefix) / "bin" / "accuracy_server"), "--ros-args", "-p", f"config_file:={f}"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "too large" in r.stderr + r.stdout and "Traceback" not in r.stderr, r.stderr


# --------------------------------------------------------------------------- items 8, 12, 14, 15


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = CONFIG.read_text()
    assert old in text
    f = tmp_path / "edited.yaml"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old, new, says", [
    ("plots_per_segment: 20", "plots_per_segment: 1" + "0" * 400, "plots_per_segment"),
    ("rotation_period: 5.0", "rotation_period: 1.0e-9", "rotation_period"),
    ("sigma_azimuth: 0.0014", "sigma_azimuth: 100.0", "sigma_azimuth"),
    ("radar_ids: [", 'radar_ids: ["TOLMACHEVO_1X\u00e9", ', "radar id"),
])
def test_absurd_radar_quantities_are_refused(tmp_path, old, new, says):
    one_line_error(cli("accuracy", "--config", _edited(tmp_path, old, new), "--at", "1,1"), says)


def test_a_3000_radar_config_is_refused(tmp_path):
    ids = [f"R{i}" for i in range(3000)]
    f = tmp_path / "many.yaml"
    f.write_text("/**:\n  ros__parameters:\n    radar_ids: [" + ",".join(ids) + "]\n    radars:\n" + "".join(
        f"      {r}: {{x: {i * 100.0}, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 5.0, "
        "plots_per_segment: 20}\n" for i, r in enumerate(ids)))
    one_line_error(cli("accuracy-map", "--config", f, "--out", tmp_path / "m.png", timeout=60), "radars")


@pytest.mark.parametrize("args, says", [
    (["--margin", "1e308"], "--margin"), (["--resolution", "1e300"], "--resolution"),
    (["--dpi", "100000"], "--dpi"), (["--dpi", "2000"], "--dpi")])
def test_accuracy_map_limits(tmp_path, args, says):
    one_line_error(cli("accuracy-map", "--config", CONFIG, "--out", tmp_path / "m.png", *args), says)
    assert not list(tmp_path.iterdir())


def test_accuracy_map_writes_exactly_the_path_given(tmp_path):
    r = cli("accuracy-map", "--config", CONFIG, "--out", tmp_path / "X", "--dpi", "20", "--resolution", "5000")
    assert r.returncode == 0 and (tmp_path / "X").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X"]
    (tmp_path / "D").mkdir()
    one_line_error(cli("accuracy-map", "--config", CONFIG, "--out", tmp_path / "D"), "directory")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D", "X"]


@pytest.mark.parametrize("args, says", [
    (["--start-time", "1e19"], "start time"), (["--start-time", "nan"], "start time"),
    (["--targets", "10000000"], "aircraft"), (["--duration", "1e9"], "--duration"),
    (["--true-bias", "1e6,0,0,0"], "--true-bias"), (["--topic", "bad topic!!"], "--topic")])
def test_simulate_limits(tmp_path, args, says):
    extra = [] if "--duration" in args else ["--duration", "60"]
    one_line_error(cli("simulate", "--config", CONFIG, "--out", tmp_path / "bag", *extra, *args), says)
    assert not (tmp_path / "bag").exists(), "nothing written"


def test_config_limits_for_the_estimator(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(CONFIG.read_text() + "\n/**/bias_estimator:\n  ros__parameters:\n    jump_confirm: .inf\n")
    one_line_error(cli("estimate", tmp_path, "--config", f), "jump_confirm")


@pytest.mark.parametrize("args, says", [
    (["--rate", "1e-300"], "--rate"), (["--topic-prefix", "/bad!!"], "topic name"),
    (["--remap", "/radar_plots:=1abc"], "topic name")])
def test_replay_limits(bag, args, says):
    one_line_error(cli("replay", bag, "--wait-subscribers", "0", *args, timeout=60), says)


def test_a_bag_of_only_undecodable_messages_is_an_error(tmp_path):
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.bag import BagWriter

    with BagWriter(tmp_path / "bad") as w:
        w.add_topic("/radar_plots", cdr.PLOT_ARRAY)
        for k in range(200):
            w.write("/radar_plots", int(1.8e18 + k * 1e9), b"\x00\x01\x00\x00" + bytes([7]) * 3, cdr.PLOT_ARRAY)
    one_line_error(cli("estimate", tmp_path / "bad", "--config", CONFIG), "could not be decoded")


def test_negative_coordinates_after_a_space(tmp_path):
    a = cli("accuracy", "--config", CONFIG, "--at", "-5000,3000", "--at", "100,-2")
    b = cli("accuracy", "--config", CONFIG, "--at=-5000,3000", "--at=100,-2")
    assert a.returncode == 0 and a.stdout == b.stdout and "-5.000" in a.stdout, a.stderr


# --------------------------------------------------------------------------- item 11


def _plots(targets, radars=None):
    from radar_bias_ros.io import cdr

    n = len(targets)
    radars = radars or ["TOLMACHEVO_1"] * n
    return bytearray(cdr.encode_plot_array(np.arange(n, dtype=np.int64) * 10**9, np.array(radars),
                                           np.array(targets), np.full(n, 1e4), np.ones(n)))


@pytest.mark.parametrize("targets", [["AAAA"] * 4, ["AAAA", "BBBB", "CCCCC", "D"]])  # uniform / general path
@pytest.mark.parametrize("plot", [1, 2, 3])
def test_a_string_without_its_nul_is_refused_in_every_plot(targets, plot):
    from radar_bias_ros.io import cdr

    raw = _plots(targets)
    at = [i for i in range(len(raw)) if raw.startswith(b"TOLMACHEVO_1\x00", i)][plot]
    raw[at + 12] = ord("X")  # "TOLMACHEVO_1X": the terminator overwritten
    with pytest.raises(cdr.CdrError, match="NUL"):
        cdr.decode_plot_array(bytes(raw))


@pytest.mark.parametrize("targets", [["AAAA", "BBBB", "CCCC"], ["AAAA", "BBBB", "CCCCC"]])
def test_a_non_ascii_target_in_a_later_plot_is_decoded_like_the_first(targets):
    from radar_bias_ros.io import cdr

    raw = _plots(targets)
    j = raw.find(b"BBBB")
    raw[j:j + 4] = "ÉBB".encode("utf-8")  # four bytes, as before
    cols = cdr.decode_plot_array(bytes(raw))
    assert cols.target_id.tolist() == ["AAAA", "ÉBB", targets[2]]
    raw[j:j + 2] = b"\xff\xfe"  # not UTF-8: the message is refused, as the first plot's would be
    with pytest.raises(cdr.CdrError, match="UTF-8"):
        cdr.decode_plot_array(bytes(raw))


# --------------------------------------------------------------------------- item 12 (plots)


def test_absurd_plot_ranges_are_rejected_and_counted():
    from radar_bias_ros.core.validation import validate_plots
    from radar_bias_ros.io.config import load_network

    net = load_network(CONFIG)
    rng = np.array([5e4, 1e12, 1e300, 2.5e6, 1.9e6])
    plots, rejected = validate_plots(net, np.full(5, 1.8e9), np.full(5, net.radar_ids[0]), np.full(5, "T"),
                                     rng, np.ones(5))
    assert plots.range.tolist() == [5e4, 1.9e6] and rejected == {"bad_range": 3}


# --------------------------------------------------------------------------- item 13


def test_one_bad_pcap_timestamp_is_skipped_and_counted(tmp_path):
    asterix = pytest.importorskip("asterix")
    data = bytearray(Path(asterix.get_sample_file("cat_034_048.pcap")).read_bytes())
    offsets, off = [], 24
    while off + 16 <= len(data):
        offsets.append(off)
        off += 16 + struct.unpack_from("<I", data, off + 8)[0]
    struct.pack_into("<I", data, offsets[len(offsets) // 2], 0xFFFFFFFF)  # one packet of 100: year 2106
    pcap = tmp_path / "bad.pcap"
    pcap.write_bytes(bytes(data))
    r = cli("import-asterix", pcap, "--config", ROOT / "config" / "asterix_sample.yaml", "--out", tmp_path / "bag")
    assert r.returncode == 0 and "bad_timestamp 1" in r.stdout, r.stderr
