"""`radar-bias accuracy` and `accuracy-map`: output formats, and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from radar_bias_ros.cli import main
from radar_bias_ros.core import closed_form
from radar_bias_ros.io.config import load_network

RADAR = "{x: %s, y: 0.0, sigma_range: %s, sigma_azimuth: 0.0014, rotation_period: 5.0, plots_per_segment: 20}"


def write_config(tmp_path, body: str, name: str = "net.yaml"):
    path = tmp_path / name
    path.write_text("/**:\n  ros__parameters:\n" + body)
    return path


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_accuracy_json_matches_eq8(capsys, novosibirsk_config):
    code, out, err = run_cli(capsys, "accuracy", "--config", novosibirsk_config, "--at", "100000,150000",
                             "--at=-50000,20000", "--at", "0,0", "--json")
    assert code == 0 and err == ""
    doc = json.loads(out)
    net = load_network(novosibirsk_config)
    assert doc["radar_ids"] == net.radar_ids and [p["x"] for p in doc["points"]] == [1e5, -5e4, 0.0]
    pts = np.array([[1e5, 1.5e5], [-5e4, 2e4]])
    acc, per = closed_form.accuracy(net, pts)
    cov, _ = closed_form.closed_form_covariance(net, pts)
    for k, p in enumerate(doc["points"][:2]):
        assert p["accuracy"] == pytest.approx(acc[k], rel=1e-12)
        np.testing.assert_allclose(p["per_radar"], per[k], rtol=1e-12)
        np.testing.assert_allclose(p["covariance"], cov[k], rtol=1e-12)
    on_site = doc["points"][2]  # on TOLMACHEVO_1: not observable
    assert on_site["accuracy"] is None and on_site["covariance"] is None
    assert on_site["per_radar"] == [None] * len(net)


def test_accuracy_table_is_readable(capsys, novosibirsk_config):
    code, out, _ = run_cli(capsys, "accuracy", "--config", novosibirsk_config, "--at", "100000,150000", "--at", "0,0")
    assert code == 0
    lines = out.splitlines()
    assert "√J [mrad]" in lines[1] and "√J [deg]" in lines[1] and "NORTH_380" in lines[1]
    net = load_network(novosibirsk_config)
    j = closed_form.accuracy(net, np.array([[1e5, 1.5e5]]))[0][0]
    cells = lines[2].split()
    assert float(cells[2]) == pytest.approx(np.sqrt(j) * 1e3, abs=1e-4)
    assert float(cells[3]) == pytest.approx(np.degrees(np.sqrt(j)), abs=1e-5)
    assert "not observable" in lines[3]


def test_accuracy_map_writes_png(capsys, novosibirsk_config, tmp_path):
    out_png = tmp_path / "maps" / "novosibirsk.png"
    code, out, _ = run_cli(capsys, "accuracy-map", "--config", novosibirsk_config, "--out", out_png,
                           "--grid=-50000,300000,-50000,420000", "--resolution", "5000")
    assert code == 0 and "wrote" in out
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out_png.stat().st_size > 20_000


def test_accuracy_map_shows_unobservable_line(capsys, tmp_path):
    cfg = write_config(tmp_path, '    network_name: "Pair"\n    radar_ids: ["A", "B"]\n    radars:\n'
                                 f"      A: {RADAR % ('0.0', '70.0')}\n      B: {RADAR % ('100000.0', '70.0')}\n")
    code, _, err = run_cli(capsys, "accuracy-map", "--config", cfg, "--out", tmp_path / "pair.png",
                           "--resolution", "5000")
    assert code == 0 and err == "" and (tmp_path / "pair.png").exists()


BAD = {
    "missing radar": ('    radar_ids: ["A", "B"]\n    radars:\n      A: ' + RADAR % ("0.0", "70.0") + "\n", "radars.B"),
    "negative sigma": ('    radar_ids: ["A", "B"]\n    radars:\n      A: ' + RADAR % ("0.0", "-70.0")
                       + "\n      B: " + RADAR % ("1000.0", "70.0") + "\n", "sigma_range"),
    "nan field": ('    radar_ids: ["A"]\n    radars:\n      A: ' + RADAR % (".nan", "70.0") + "\n", "finite"),
    "malformed yaml": ('    radar_ids: ["A"\n    radars: {\n', "malformed YAML"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", ["accuracy", "accuracy-map"])
def test_bad_config_gives_one_line_error(capsys, tmp_path, case, command):
    body, needle = BAD[case]
    cfg = write_config(tmp_path, body)
    extra = ["--at", "1000,2000"] if command == "accuracy" else ["--out", tmp_path / "x.png"]
    code, out, err = run_cli(capsys, command, "--config", cfg, *extra)
    assert code != 0 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("argv, needle", [
    (["accuracy", "--at", "1,a"], "--at"),
    (["accuracy", "--at", "1,2,3"], "--at"),
    (["accuracy", "--at", "nan,0"], "finite"),
    (["accuracy-map", "--out", "OUT", "--grid", "0,1,2"], "--grid"),
    (["accuracy-map", "--out", "OUT", "--resolution", "-5"], "resolution"),
    (["accuracy-map", "--out", "OUT", "--grid", "0,0,0,1000"], "x_min < x_max"),
])
def test_bad_arguments_give_one_line_error(capsys, tmp_path, novosibirsk_config, argv, needle):
    argv = [str(tmp_path / "o.png") if a == "OUT" else a for a in argv]
    code, _, err = run_cli(capsys, *argv[:1], "--config", novosibirsk_config, *argv[1:])
    assert code != 0 and len(err.strip().splitlines()) == 1 and needle in err


def test_missing_file_through_the_console_script(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "radar_bias_ros.cli", "accuracy", "--config",
                           str(tmp_path / "nope.yaml"), "--at", "0,1"], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and len(proc.stderr.strip().splitlines()) == 1 and "nope.yaml" in proc.stderr
