"""`radar-bias estimate` with a config that knows none of the log's radars is an error, not a result."""

import subprocess
import sys
from pathlib import Path

from conftest import ROOT

EXE = str(Path(sys.prefix) / "bin" / "radar-bias")
OTHER = """/**:
  ros__parameters:
    radar_ids: ["A", "B"]
    radars:
      A: {x: 0.0, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 5.0, plots_per_segment: 20}
      B: {x: 50000.0, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 20}
"""


def test_no_configured_radar_in_the_log_exits_2(tmp_path):
    bag = tmp_path / "bag"
    sim = subprocess.run([EXE, "simulate", "--config", str(ROOT / "config" / "novosibirsk.yaml"), "--duration", "120",
                          "--targets", "3", "--out", str(bag)], capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    other = tmp_path / "other.yaml"
    other.write_text(OTHER)
    out = subprocess.run([EXE, "estimate", str(bag), "--config", str(other)], capture_output=True, text=True)
    assert out.returncode == 2
    assert "no plot" in out.stderr and "TOLMACHEVO_1" in out.stderr and "Traceback" not in out.stderr
