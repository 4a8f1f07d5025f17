"""radar-bias import-asterix with CAT021: reference channels in the bag, read back by the bag
reader; the real NUCp-0 recording gives a one-line error naming the reason."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

asterix = pytest.importorskip("asterix")

from radar_bias_ros.cli import main  # noqa: E402
from radar_bias_ros.io import asterix as ax  # noqa: E402
from radar_bias_ros.io import cat021 as c21  # noqa: E402
from radar_bias_ros.io.bag import open_bag  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "asterix_sample.yaml"


def test_raw_file_with_cat048_and_cat021(tmp_path, capsys, shared_data):
    rng = np.random.default_rng(2)
    raw48 = Path(asterix.get_sample_file("cat048.raw")).read_bytes()
    n = 25
    tod = 27000.0 + np.arange(n)
    lat, lon = 44.5 + rng.normal(size=n) * 0.3, 16.0 + rng.normal(size=n) * 0.3
    blocks = [c21.encode_block("2", 0, 1, [0x3C660C + i], [lat[i]], [lon[i]], [tod[i]], [9 if i % 5 else 0])
              for i in range(n)]
    real21 = (shared_data / "asterix" / "cat21_re.ast").read_bytes()
    path = tmp_path / "mixed.ast"
    blocks48 = ax.split_blocks(raw48)
    half = len(blocks48) // 2
    path.write_bytes(b"".join(blocks48[:half] + blocks + [real21] + blocks48[half:]))  # interleaved
    out = tmp_path / "bag"
    assert main(["import-asterix", str(path), "--config", str(CONFIG), "--out", str(out), "--date", "2016-05-05",
                 "--reference-id", "ADSB", "--reference-topic", "/adsb/plots", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["references"] == n - 5 and report["cat021_records"] == n + 2
    assert report["skipped_cat021"] == {"no_accuracy": 5 + 2} and report["plots"] > 0
    reader = open_bag(out)
    refs = reader.read_references()
    assert len(refs) == n - 5 and set(refs.source_id) == {"ADSB"}
    keep = np.arange(n) % 5 != 0
    assert sorted(refs.target_id) == sorted(f"{0x3C660C + i:06X}" for i in np.flatnonzero(keep))
    assert np.all(np.abs(refs.sigma - 12.26) < 0.05)
    assert len(open_bag(out).read_columns()) == report["plots"]
    topics = {c.topic: c.type_name for c in reader.channels()}
    assert topics["/adsb/plots"] == "radar_bias_msgs/msg/ReferencePlotArray"


def test_real_nucp0_recording_is_counted_and_refused(tmp_path, capsys, shared_data):
    real21 = shared_data / "asterix" / "cat21_re.ast"
    out = tmp_path / "b"
    assert main(["import-asterix", str(real21), "--config", str(CONFIG), "--out", str(out), "--date", "2026-12-15",
                 "--reference-id", "ADSB"]) == 2
    err = capsys.readouterr().err
    assert "2 CAT021 records" in err and "'no_accuracy': 2" in err and err.count("\n") == 1
    assert not out.exists()
