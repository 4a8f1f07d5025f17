"""CAT021 decoding: the real recording (NUCp 0 → rejected, counted), agreement with the
asterix-decoder package on edition 2.x, hand-built edition 0.26 and high-precision time
records from the specification, accuracy → σ, corrupt blocks never raise."""

from __future__ import annotations

import datetime as dt
import math
import struct
from collections import Counter

import numpy as np
import pymap3d
import pytest

from radar_bias_ros.io import cat021 as c21
from radar_bias_ros.io.asterix import SiteGeometry, split_blocks

ORIGIN = (55.0, 82.9, 0.0)
DATE = dt.date(2026, 12, 15)
MIDNIGHT = dt.datetime(2026, 12, 15, tzinfo=dt.timezone.utc).timestamp()
GEOMETRY = SiteGeometry(("R1",), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros((1, 2)), ORIGIN)


def pipeline(edition="2", sources=None, **kw):
    return c21.Cat021ToReferences(GEOMETRY, sources or {None: "ADSB"}, edition, date=DATE, **kw)


def accounted(counts: Counter) -> int:
    """Records that gave a report or a per-record reason (corrupt blocks lose their records)."""
    per_record = [r for r in c21.SKIP_REASONS if r != "cat021_corrupt_block"]
    return counts["references"] + sum(counts[r] for r in per_record)


def test_real_recording_decoded_then_rejected_for_accuracy(shared_data):
    data = (shared_data / "asterix" / "cat21_re.ast").read_bytes()
    asterix = pytest.importorskip("asterix")
    blocks = split_blocks(data)
    assert len(blocks) == 2
    for block in blocks:  # the walker finds the items the reference decoder finds, and the record end
        end, items = c21.walk_record(c21._UAP["2"], block, 3, len(block))
        assert end == len(block)
        (theirs,) = asterix.parse(block, verbose=False)
        assert {f"I{k}" for k in items} == {k for k in theirs if k.startswith("I")}
    pipe = pipeline()
    out = pipe.process_blocks([(b, None) for b in blocks])
    assert len(out) == 0
    assert pipe.counts["cat021_records"] == 2 and pipe.counts["no_accuracy"] == 2
    assert c21.skipped(pipe.counts) == {"no_accuracy": 2}


def test_edition_2_agrees_with_asterix_decoder_and_projects_like_the_sites():
    asterix = pytest.importorskip("asterix")
    rng = np.random.default_rng(4)
    n = 40
    address = rng.integers(0, 1 << 24, n)
    lat, lon = 55.0 + rng.normal(size=n), 82.9 + rng.normal(size=n)
    tod = np.round(rng.uniform(3600, 7200, n) * 128) / 128
    nacp = rng.integers(1, 12, n)
    block = c21.encode_block("2", 3, 4, address, lat, lon, tod, nacp)
    theirs = asterix.parse(block, verbose=False)
    assert [r["I080"]["TAddr"]["val"] for r in theirs] == [f"{a:06X}" for a in address]
    np.testing.assert_allclose([r["I131"]["Lat"]["val"] for r in theirs], lat, atol=2e-7)
    np.testing.assert_allclose([r["I071"]["time_applicability_position"]["val"] for r in theirs], tod)
    assert [r["I090"]["NACp"]["val"] for r in theirs] == nacp.tolist()
    pipe = pipeline()
    out = pipe.process_blocks([(block, None)])
    assert len(out) == n and pipe.counts["references"] == n
    assert list(out.target_id) == [f"{a:06X}" for a in address] and set(out.source_id) == {"ADSB"}
    e, nn, _ = pymap3d.geodetic2enu(lat, lon, np.zeros(n), *ORIGIN)
    np.testing.assert_allclose(out.x, e, atol=0.05)
    np.testing.assert_allclose(out.y, nn, atol=0.05)
    np.testing.assert_allclose(out.time, MIDNIGHT + tod, atol=1e-6)
    epu = np.array([c21.NACP_R95[int(q)] for q in nacp])
    np.testing.assert_allclose(out.sigma, epu / 2.4477, rtol=2e-3, atol=0.02)


def test_edition_026_record_built_from_the_specification():
    lsb = 180.0 / 2**25
    record = (bytes([0xFA, 7, 9, 0x00, 0x00]) + int(36000.5 * 128).to_bytes(3, "big")
              + struct.pack(">ii", round(55.2 / lsb), round(83.1 / lsb)) + bytes.fromhex("3C660C")
              + bytes([0x00, 0x07]))  # FOM: PA (NUCp) 7 → HFOM < 0.05 NM
    block = bytes([21]) + (len(record) + 3).to_bytes(2, "big") + record
    pipe = pipeline("0.26")
    out = pipe.process_blocks([(block, None)])
    assert len(out) == 1 and out.target_id[0] == "3C660C"
    assert out.time[0] == pytest.approx(MIDNIGHT + 36000.5, abs=1e-6)
    e, nn, _ = pymap3d.geodetic2enu(55.2, 83.1, 0.0, *ORIGIN)
    assert (out.x[0], out.y[0]) == (pytest.approx(e, abs=0.5), pytest.approx(nn, abs=0.5))
    assert out.sigma[0] == pytest.approx(0.05 * 1852 / math.sqrt(-2 * math.log(0.05)), rel=1e-3)
    # the same record read as edition 2 is another thing entirely: editions are configured
    other = pipeline("2")
    other.process_blocks([(block, None)])
    assert other.counts["references"] == 0
    # the module's own encoder writes the same bytes
    assert c21.encode_block("0.26", 7, 9, [0x3C660C], [55.2], [83.1], [36000.5], [7]) == block


def _record_073_074(coarse: float, fsi: int, fraction: float, quality: bytes, version: int | None = 2) -> bytes:
    fspec3 = 0x20 | (0x10 if version is not None else 0)
    items = [bytes([1, 2]), b"\x00", bytes.fromhex("ABCDEF"), round(coarse * 128).to_bytes(3, "big"),
             ((fsi << 30) | round(fraction * 2**30)).to_bytes(4, "big"), quality]
    if version is not None:
        items.append(bytes([version << 3]))
    lsb = 180.0 / 2**23
    pos = round(55.0 / lsb).to_bytes(3, "big", signed=True) + round(82.9 / lsb).to_bytes(3, "big", signed=True)
    # FRN 1 010, 2 040, 6 130 | 11 080, 12 073, 13 074 | 17 090, 18 210
    body = bytes([0xC5, 0x1D, fspec3]) + items[0] + items[1] + pos + b"".join(items[2:])
    return bytes([21]) + (len(body) + 3).to_bytes(2, "big") + body


@pytest.mark.parametrize("coarse, fsi, fraction, want", [
    (100.9921875, 0, 0.999, 100.999),   # same whole second
    (101.0, 2, 0.9999, 100.9999),       # 073 rounded into the next second: FSI = −1
    (100.9921875, 1, 0.0001, 101.0001),  # the precise time is in the next second: FSI = +1
])
def test_high_precision_reception_time(coarse, fsi, fraction, want):
    asterix = pytest.importorskip("asterix")
    block = _record_073_074(coarse, fsi, fraction, bytes([0x01, 9 << 1]))
    (theirs,) = asterix.parse(block, verbose=False)
    assert theirs["I074"]["FSI"]["val"] == fsi
    out = pipeline().process_blocks([(block, None)])
    assert out.time[0] - MIDNIGHT == pytest.approx(want, abs=3e-7)  # float POSIX seconds
    assert out.sigma[0] == pytest.approx(math.hypot(30 / 2.4477, 180 / 2**23 * 111320 / math.sqrt(12)), rel=1e-3)


@pytest.mark.parametrize("quality, version, reason, r95", [
    (bytes([0x01, 0]), 2, "no_accuracy", None),             # NACp 0: unknown
    (bytes([0x01, 12 << 1]), 2, "no_accuracy", None),       # reserved
    (bytes([9 << 1]), 2, "no_accuracy", None),              # DO-260B, NIC only: not an accuracy
    (bytes([7 << 1]), 0, None, 0.05 * 1852),                # DO-260: NUCp 7
    (bytes([0 << 1]), 0, "no_accuracy", None),              # NUCp 0
    (bytes([6 << 1]), None, None, 0.1 * 1852),              # no I021/210, one octet: NUCp
    (bytes([0x01, 8 << 1]), None, None, 0.05 * 1852),       # no I021/210, NACp present
])
def test_accuracy_items(quality, version, reason, r95):
    pipe = pipeline()
    out = pipe.process_blocks([(_record_073_074(100.0, 0, 0.0, quality, version), None)])
    if reason:
        assert len(out) == 0 and pipe.counts[reason] == 1
    else:
        assert len(out) == 1 and out.sigma[0] == pytest.approx(math.hypot(r95 / 2.4477, 0.69), rel=2e-3)


def test_flags_sources_and_missing_items():
    good = c21.encode_block("2", 1, 2, [1], [55.0], [83.0], [10.0], [9])
    sim = bytearray(good)
    sim[3 + 3 + 2] = 0x01  # I021/040 with an extension octet…
    sim = bytes(sim[:9]) + b"\x20" + bytes(sim[9:])  # …whose SIM bit is set
    sim = bytes([21]) + len(sim).to_bytes(2, "big") + sim[3:]
    no_quality = c21.encode_block("2", 1, 2, [1], [55.0], [83.0], [10.0], [-1])
    pipe = pipeline(sources={(1, 2): "ADSB"})
    other = c21.encode_block("2", 9, 9, [1], [55.0], [83.0], [10.0], [9])
    out = pipe.process_blocks([(good, None), (sim, None), (no_quality, None), (other, None), (good, None)])
    assert len(out) == 1
    assert (pipe.counts["simulated"], pipe.counts["missing_quality"], pipe.counts["unknown_reference_source"],
            pipe.counts["duplicate"]) == (1, 1, 1, 1)
    assert accounted(pipe.counts) == pipe.counts["cat021_records"] == 5
    with pytest.raises(ValueError, match="edition"):
        pipeline("1.5")
    with pytest.raises(ValueError, match="several"):
        c21.parse_reference_map([], ["A", "B"])
    assert c21.parse_reference_map(["0/1=B"], ["A", "B"]) == {(0, 1): "B"}
    with pytest.raises(ValueError, match="bad entry"):
        c21.parse_reference_map(["0-1=A"], ["A"])


def test_corrupt_blocks_never_raise_and_every_record_is_accounted():
    rng = np.random.default_rng(21)
    n = 5
    good = c21.encode_block("2", 1, 2, rng.integers(0, 1 << 24, n), 55 + rng.normal(size=n),
                            83 + rng.normal(size=n), rng.uniform(0, 86000, n), np.full(n, 9))
    old = c21.encode_block("0.26", 1, 2, rng.integers(0, 1 << 24, n), 55 + rng.normal(size=n),
                           83 + rng.normal(size=n), rng.uniform(0, 86000, n), np.full(n, 7))
    for edition, block in (("2", good), ("0.26", old)):
        pipe = pipeline(edition, dedupe=False)
        for trial in range(3000):
            b = bytearray(block)
            kind = trial % 4
            if kind == 0:
                for _ in range(int(rng.integers(1, 6))):
                    b[int(rng.integers(3, len(b)))] = int(rng.integers(0, 256))
            elif kind == 1:
                b = b[:int(rng.integers(3, len(b)))]
            elif kind == 2:
                b = bytearray(b[:3]) + bytearray(rng.integers(0, 256, int(rng.integers(1, 60))).astype(np.uint8))
            else:
                b[1:3] = int(rng.integers(0, 400)).to_bytes(2, "big")
            pipe.process_blocks([(bytes(b), None)])
        assert accounted(pipe.counts) == pipe.counts["cat021_records"]
        assert pipe.counts["cat021_corrupt_block"] > 100 and pipe.counts["references"] > 1000
