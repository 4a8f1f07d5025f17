"""ASTERIX CAT048 → plots (ROS-free): the decoder's real sample recording, conversion, time, bad input."""

from __future__ import annotations

import datetime as dt
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

asterix = pytest.importorskip("asterix")
from pymap3d import vincenty  # noqa: E402

from radar_bias_ros.core import slant  # noqa: E402
from radar_bias_ros.io import asterix as ax  # noqa: E402
from radar_bias_ros.io.config import config_from_parameters, load_config, project  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "asterix_sample.yaml"
PCAP = Path(asterix.get_sample_file("cat_034_048.pcap"))
CAPTURE_DAY = dt.datetime(2016, 5, 5, tzinfo=dt.timezone.utc).timestamp()


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def datagrams():
    return list(ax.read_recording(PCAP))


def pipeline(cfg, **kw) -> ax.AsterixToPlots:
    return ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources, **kw)


def decoder_records(datagrams) -> list[tuple[dict, float]]:
    """Every CAT048 record of the recording as the decoder gives it, with its capture time."""
    out = []
    for d in datagrams:
        out += [(r, d.capture_time) for r in asterix.parse(d.payload, verbose=False) if r["category"] == 48]
    return out


def independent_plane(cfg, rid: str, rho: float, theta_deg: float, fl: float) -> tuple[float, float]:
    """Plane range/azimuth by another route: acos on a mean-radius 4/3 earth, Vincenty direct, config.project."""
    spec = cfg.parameters["radars"][rid]
    r_e = 6371008.8 * 4.0 / 3.0
    a, b = r_e + spec["altitude"], r_e + fl * 30.48
    ground = r_e * math.acos((a * a + b * b - rho * rho) / (2 * a * b))
    lat, lon = vincenty.vreckon(spec["latitude"], spec["longitude"], ground, theta_deg)
    x, y = project(float(lat), float(lon), cfg.origin)
    sx, sy = cfg.network.sites[cfg.network.index(rid)]
    return math.hypot(x - sx, y - sy), math.atan2(x - sx, y - sy) % (2 * math.pi)


# ------------------------------------------------------------------ the sample recording

def test_recording_shape(datagrams):
    assert len(datagrams) == 100
    assert all(d.port and d.destination.startswith("232.") for d in datagrams)
    assert ax.pcap_first_time(PCAP) == pytest.approx(1462433756.50891)


def test_every_cat048_record_becomes_one_plot(cfg, datagrams):
    records = decoder_records(datagrams)
    assert len(records) == 128
    assert len({(r["I010"]["SAC"]["val"], r["I010"]["SIC"]["val"]) for r, _ in records}) == 7
    with_position = [(r, t) for r, t in records if "I040" in r]
    assert len(with_position) == 126  # the other two are track-end messages without I048/040
    pipe = pipeline(cfg, dedupe=False)
    batch = pipe.process_all(datagrams)
    assert len(batch) == 126
    assert pipe.counts["cat048_records"] == 128 and pipe.counts["missing_I040"] == 2
    assert pipe.counts["plots"] == 126 and pipe.counts["cat034_blocks"] == 34
    rid = [cfg.sources[(r["I010"]["SAC"]["val"], r["I010"]["SIC"]["val"])] for r, _ in with_position]
    np.testing.assert_array_equal(np.asarray(cfg.network.radar_ids)[batch.radar], rid)
    identity = [r["I220"]["ACAddr"]["val"] if "I220" in r else f"TN:{i}:{r['I161']['Tn']['val']}"
                for (r, _), i in zip(with_position, rid)]
    np.testing.assert_array_equal(batch.target, identity)
    assert sum(t.startswith("TN:") for t in identity) == 2  # two plots without a Mode S address
    tod = np.array([r["I140"]["ToD"]["val"] for r, _ in with_position])
    np.testing.assert_allclose(batch.time, CAPTURE_DAY + tod, rtol=0, atol=1e-6)
    capture = np.array([t for _, t in with_position])
    assert np.all(np.abs(batch.time - capture) < 30.0)  # ToD agrees with the capture clock
    expected = np.array([independent_plane(cfg, i, r["I040"]["RHO"]["val"] * 1852.0, r["I040"]["THETA"]["val"],
                                           r["I090"]["FL"]["val"]) for (r, _), i in zip(with_position, rid)])
    np.testing.assert_allclose(batch.range, expected[:, 0], rtol=0, atol=5.0)
    d_az = (batch.azimuth - expected[:, 1] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d_az).max() < 2e-5
    assert np.all((batch.azimuth >= 0) & (batch.azimuth < 2 * np.pi))


def test_redundant_feeds_are_deduplicated(cfg, datagrams):
    pipe = pipeline(cfg)
    batch = pipe.process_all(datagrams)
    assert len(batch) == 63 and pipe.counts["duplicate"] == 64
    assert len(set(zip(batch.radar.tolist(), batch.target.tolist(), batch.time.tolist()))) == 63


def test_single_lan_needs_no_dedupe(cfg, datagrams):
    lan_a = [d for d in datagrams if d.destination.startswith("232.1.")]
    pipe = pipeline(cfg, dedupe=False)
    assert len(pipe.process_all(lan_a)) == 63


def test_raw_file_with_date_matches_pcap(cfg, datagrams, tmp_path):
    raw = tmp_path / "sample.ast"
    raw.write_bytes(b"".join(d.payload for d in datagrams))
    with pytest.raises(ValueError, match="date"):
        pipeline(cfg).process_all(ax.read_recording(raw))
    from_raw = pipeline(cfg, date=dt.date(2016, 5, 5)).process_all(ax.read_recording(raw))
    from_pcap = pipeline(cfg).process_all(datagrams)
    np.testing.assert_array_equal(from_raw.time, from_pcap.time)
    np.testing.assert_array_equal(from_raw.range, from_pcap.range)


def test_decoder_single_record_sample(cfg):
    raw = Path(asterix.get_sample_file("cat048.raw"))
    pipe = pipeline(cfg, date=dt.date(2016, 5, 5))
    batch = pipe.process_all(ax.read_recording(raw))
    assert len(batch) == 1 and batch.target[0] == "3C660C"  # SAC 25 / SIC 201, FL 330, 197.68 NM
    assert batch.time[0] == CAPTURE_DAY + 27354.6015625
    r, az = independent_plane(cfg, "R201", 197.68359375 * 1852.0, 340.13671875, 330.0)
    assert batch.range[0] == pytest.approx(r, abs=5.0) and batch.azimuth[0] == pytest.approx(az, abs=2e-5)


# ------------------------------------------------------------------ geometry

def test_meridian_convergence_turns_azimuth(cfg):
    """A radar east of the origin: grid azimuth = true azimuth − Δλ·sin φ (convergence)."""
    geo = ax.geometry_from_config(cfg)
    k = geo.radar_ids.index("R204")
    theta = np.radians(np.arange(0.0, 360.0, 30.0))
    n = theta.size
    _, az, valid = ax.slant_to_plane(geo, np.full(n, k), np.full(n, 150e3), theta, np.full(n, 10e3))
    assert valid.all()
    lat, dlon = math.radians(geo.latitude[k]), math.radians(geo.longitude[k] - cfg.origin[1])
    turn = (az - theta + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(turn, -dlon * math.sin(lat), atol=0.05 * abs(dlon * math.sin(lat)))


def test_geometry_matches_config_projection(cfg):
    geo = ax.geometry_from_config(cfg)
    np.testing.assert_allclose(geo.project(geo.latitude, geo.longitude), cfg.network.sites, atol=1e-6)


def test_planar_sites_are_located_geodetically(cfg):
    params = {"radar_ids": ["A"], "origin": {"latitude": 44.5, "longitude": 16.0},
              "radars": {"A": {"x": 150e3, "y": -80e3, "altitude": 500.0, "sac": 1, "sic": 2, "sigma_range": 50.0,
                               "sigma_azimuth": 0.001, "rotation_period": 5.0, "plots_per_segment": 10}}}
    geo = ax.geometry_from_config(config_from_parameters(params))
    np.testing.assert_allclose(geo.project(geo.latitude, geo.longitude), [[150e3, -80e3]], atol=1e-3)
    assert geo.altitude[0] == 500.0


def test_ground_range_round_trip():
    rng = np.random.default_rng(6)
    n = 1000
    h_a, h_t = rng.uniform(0, 2000, n), rng.uniform(-300, 13000, n)
    d = rng.uniform(0, 450e3, n)
    r_e = slant.EFFECTIVE_EARTH_FACTOR * 6371e3
    a, b = r_e + h_a, r_e + h_t
    rho = np.sqrt(a * a + b * b - 2 * a * b * np.cos(d / r_e))
    back, valid = slant.ground_range(rho, h_a, h_t, r_e)
    assert valid.all()
    np.testing.assert_allclose(back, d, atol=1e-3)
    flat, _ = slant.ground_range(np.array([5000.0]), 0.0, 3000.0, r_e)  # near: Pythagoras
    assert flat[0] == pytest.approx(4000.0, abs=1.0)


def test_impossible_geometry_is_masked_not_nan():
    d, valid = slant.ground_range(np.array([500.0, 3000.0, np.nan]), 0.0, 3000.0, 8.5e6)
    assert valid.tolist() == [False, True, False] and np.isfinite(d).all() and d[0] == 0.0
    c, el = slant.chord_and_elevation(np.array([0.0]), 0.0, 3000.0, 6.371e6)
    assert c[0] == pytest.approx(3000.0) and el[0] == pytest.approx(math.pi / 2)


def test_plane_polar_inverse():
    site = np.array([[1000.0, -2000.0]] * 4)
    pts = site + np.array([[0, 5], [5, 0], [0, -5], [-5, -1e-12]])
    r, az = slant.plane_polar(site, pts)
    np.testing.assert_allclose(r, 5.0)
    np.testing.assert_allclose(az[:3], [0.0, math.pi / 2, math.pi])
    assert 0 <= az[3] < 2 * math.pi


# ------------------------------------------------------------------ time

def test_midnight_rollover_from_capture_time():
    clock = ax.TimeOfDayClock()
    midnight = CAPTURE_DAY + ax.DAY
    assert clock.resolve(np.array([86399.9]), midnight + 0.05)[0] == pytest.approx(midnight - 0.1)
    assert clock.resolve(np.array([0.1]), midnight - 0.05)[0] == pytest.approx(midnight + 0.1)
    assert clock.resolve(np.array([27356.0]), CAPTURE_DAY + 27356.5)[0] == CAPTURE_DAY + 27356.0


def test_midnight_rollover_with_given_date():
    clock = ax.TimeOfDayClock(dt.date(2016, 5, 5))
    t = np.concatenate([clock.resolve(np.array([86399.0, 86399.8]), None), clock.resolve(np.array([0.3]), None),
                        clock.resolve(np.array([86399.9]), None)])  # a late record from before midnight
    np.testing.assert_allclose(t - CAPTURE_DAY, [86399.0, 86399.8, 86400.3, 86399.9])


def test_source_map_entries():
    assert ax.parse_source_map(["25/12=R12", " ", "1/2=R11"], ["R11", "R12"]) == {(25, 12): "R12", (1, 2): "R11"}
    for bad in (["25-12:R12"], ["25/12=R99"], ["25/300=R12"]):
        with pytest.raises(ValueError, match="source_map"):
            ax.parse_source_map(bad, ["R11", "R12"])


def test_bad_date_text():
    with pytest.raises(ValueError, match="YYYY-MM-DD"):
        ax.parse_date("5/5/2016")
    assert ax.parse_date("") is None


# ------------------------------------------------------------------ bad input

def test_unknown_source_and_missing_items_are_counted(cfg, datagrams):
    params = dict(cfg.parameters)
    params["radar_ids"] = [r for r in params["radar_ids"] if r != "R12"]
    params["radars"] = {k: v for k, v in params["radars"].items() if k != "R12"}
    pipe = pipeline(config_from_parameters(params), dedupe=False)
    batch = pipe.process_all(datagrams)
    assert pipe.counts["unknown_source"] == 38 and len(batch) == 126 - 38

    records = [r for r, _ in decoder_records(datagrams[:10]) if "I040" in r]
    assert len(records) >= 4
    no_fl, garbled, no_id, no_time = (dict(r) for r in records[:4])
    del no_fl["I090"]
    garbled["I090"] = {**garbled["I090"], "G": {"val": 1}}
    for key in ("I220", "I161"):
        no_id.pop(key, None)
    del no_time["I140"]
    pipe = pipeline(cfg, dedupe=False)
    assert len(pipe.process_records([no_fl, garbled, no_id, no_time, {"I010": "junk", "I140": 1, "I040": 2, "I220": 3}],
                                    CAPTURE_DAY + 27356)) == 0
    assert pipe.counts["missing_I090"] == 2 and pipe.counts["missing_identity"] == 1
    assert pipe.counts["missing_I140"] == 1 and pipe.counts["malformed_record"] == 1
    too_close = dict(records[0])
    too_close["I040"] = {"RHO": {"val": 0.5}, "THETA": {"val": 10.0}}  # 926 m slant to an aircraft at FL 300+
    pipe.process_records([too_close], CAPTURE_DAY + 27356)
    assert pipe.counts["bad_geometry"] == 1 and pipe.counts["plots"] == 0
    fallback = pipeline(cfg, dedupe=False, default_altitude=9000.0)
    assert len(fallback.process_records([no_fl, garbled], CAPTURE_DAY + 27356)) == 2


def test_track_number_identity_is_per_radar(cfg, datagrams):
    record = dict(next(r for r, _ in decoder_records(datagrams) if "I040" in r))
    del record["I220"]
    batch = pipeline(cfg).process_records([record], CAPTURE_DAY + 27356)
    rid = cfg.network.radar_ids[batch.radar[0]]
    assert batch.target[0] == f"TN:{rid}:{record['I161']['Tn']['val']}"


@pytest.mark.parametrize("payload, reason", [
    (b"", "malformed_datagram"),
    (b"\x30", "malformed_datagram"),
    (b"\x30\x00\x02", "malformed_datagram"),           # LEN below the 3-byte header
    (b"\x40\x20\xa0\x22\x00\x10", "malformed_datagram"),  # LEN far past the end: crashes the decoder itself
    (b"\x3e\x00\x05\x01\x02", "other_category"),
])
def test_corrupt_datagrams_are_counted(cfg, payload, reason):
    pipe = pipeline(cfg)
    assert len(pipe.process(ax.Datagram(payload, CAPTURE_DAY))) == 0
    assert pipe.counts[reason] == 1


def test_truncated_datagrams_never_crash(cfg, datagrams):
    pipe = pipeline(cfg, dedupe=False)
    for d in datagrams:
        for cut in range(0, len(d.payload), 7):
            pipe.process(ax.Datagram(d.payload[:cut], d.capture_time))
    assert pipe.counts["malformed_datagram"] > 0 and pipe.counts["plots"] > 0
    reasons = sum(pipe.counts[k] for k in ax.SKIP_REASONS if k not in ("malformed_datagram", "other_category"))
    assert pipe.counts["plots"] + reasons >= pipe.counts["cat048_records"]  # every record: a plot or a reason


FUZZ = r"""
import random, sys
from radar_bias_ros.io import asterix as ax
from radar_bias_ros.io.config import load_config
cfg = load_config(sys.argv[1])
pipe = ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources, dedupe=False)
good = [d.payload for d in ax.read_recording(sys.argv[2])]
rng = random.Random(48)
for i in range(4000):
    q = bytearray(rng.choice(good))
    for _ in range(rng.randint(1, 8)):
        q[rng.randrange(len(q))] = rng.randrange(256)
    if rng.random() < 0.3:
        q = q[:rng.randrange(len(q))]
    if rng.random() < 0.1:
        q = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 80)))
    pipe.process(ax.Datagram(bytes(q), 1462433756.0))
print(pipe.counts["datagrams"], pipe.counts["malformed_datagram"], pipe.counts["plots"])
"""


def test_fuzzed_datagrams_never_crash(tmp_path):
    """Random corruption of real datagrams, in a child process so a crash of the C++ decoder shows."""
    script = tmp_path / "fuzz.py"
    script.write_text(FUZZ)
    out = subprocess.run([sys.executable, str(script), str(CONFIG), str(PCAP)], capture_output=True, text=True,
                         timeout=120, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr[-2000:]
    total, malformed, plots = map(int, out.stdout.split())
    assert total == 4000 and malformed > 0 and plots > 0


def test_not_udp_frames_are_counted(tmp_path, datagrams):
    data = PCAP.read_bytes()
    incl = int.from_bytes(data[24 + 8:24 + 12], "little")
    head, first = data[:24], data[24:24 + 16 + incl]
    frame = bytearray(first[16:])
    frame[14 + 9] = 6  # TCP
    bad = first[:16] + bytes(frame)
    path = tmp_path / "tcp.pcap"
    path.write_bytes(head + bad + data[24:])
    counts = Counter()
    assert len(list(ax.read_recording(path, counts))) == len(datagrams)
    assert counts["not_udp"] == 1


# ------------------------------------------------------------------ radar-bias import-asterix

def test_import_asterix_writes_a_bag(cfg, datagrams, tmp_path, capsys):
    from radar_bias_ros.cli import main
    from radar_bias_ros.io.bag import open_bag

    out = tmp_path / "bag"
    assert main(["import-asterix", str(PCAP), "--config", str(CONFIG), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["plots"] == 63 and report["skipped"] == {"duplicate": 64, "missing_I040": 1}
    read = open_bag(out).read_plot_batch(cfg.network)
    direct = pipeline(cfg).process_all(datagrams)
    order = np.lexsort((read.target, read.time, read.radar))
    expect = np.lexsort((direct.target, direct.time, direct.radar))
    np.testing.assert_array_equal(read.target[order], direct.target[expect])
    np.testing.assert_allclose(read.time[order], direct.time[expect], atol=1e-9, rtol=0)
    np.testing.assert_allclose(read.range[order], direct.range[expect], rtol=0, atol=1e-9)
    np.testing.assert_allclose(read.azimuth[order], direct.azimuth[expect], rtol=0, atol=1e-12)


def test_import_asterix_user_errors(tmp_path, capsys):
    from radar_bias_ros.cli import main

    raw = tmp_path / "x.ast"
    raw.write_bytes(Path(asterix.get_sample_file("cat048.raw")).read_bytes())
    args = ["--config", str(CONFIG), "--out", str(tmp_path / "b")]
    assert main(["import-asterix", str(raw), *args]) == 2
    assert "--date" in capsys.readouterr().err
    garbage = tmp_path / "g.ast"
    garbage.write_bytes(b"\x30\xff\xff junk")
    assert main(["import-asterix", str(garbage), "--date", "2016-05-05", *args]) == 2
    err = capsys.readouterr().err
    assert "no plot" in err and err.count("\n") == 1 and not (tmp_path / "b").exists()
    assert main(["import-asterix", str(raw), "--date", "2016-05-05", *args]) == 0
