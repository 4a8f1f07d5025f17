"""The README's main command, shortened: three nodes live, a table, two pictures."""

import subprocess
import sys
from pathlib import Path

from conftest import ROOT, requires_ros


@requires_ros
def test_demo_runs_and_writes_pictures(tmp_path):
    out = subprocess.run([str(Path(sys.prefix) / "bin" / "radar-bias"), "demo", "--config",
                          str(ROOT / "config" / "novosibirsk.yaml"), "--duration", "420", "--time-scale", "100",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "TOLMACHEVO_1" in out.stdout and "error/σ" in out.stdout
    for name in ("convergence.png", "accuracy_map.png"):
        assert (tmp_path / name).stat().st_size > 10_000
