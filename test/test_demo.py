"""The README's main command, shortened: three nodes live, a table, two pictures."""

import subprocess
import sys
from pathlib import Path

from conftest import ROOT, requires_ros


def demo(config: str, duration: float, out: Path) -> subprocess.CompletedProcess:
    """`radar-bias demo` of config/CONFIG for `duration` simulated seconds at 100× (asserted to succeed)."""
    r = subprocess.run([str(Path(sys.prefix) / "bin" / "radar-bias"), "demo", "--config", str(ROOT / "config" / config),
                        "--duration", str(duration), "--time-scale", "100", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r


@requires_ros
def test_demo_runs_and_writes_pictures(tmp_path):
    out = demo("novosibirsk.yaml", 420, tmp_path)
    assert "TOLMACHEVO_1" in out.stdout and "error/σ" in out.stdout
    for name in ("convergence.png", "accuracy_map.png"):
        assert (tmp_path / name).stat().st_size > 10_000


@requires_ros
def test_demo_one_radar_with_adsb(tmp_path):
    """The ADS-B variant: one radar alone, every bias estimated (τ absolute), no accuracy map."""
    out = demo("one_radar_adsb.yaml", 600, tmp_path)
    last = out.stdout[out.stdout.rfind("simulated t"):]
    rows = {line.split()[1]: line.split() for line in last.splitlines()[2:] if line.startswith("TOLMACHEVO_1")}
    assert set(rows) == {"λ", "b", "g", "τ"}, last
    for name in ("λ", "b", "τ"):
        assert abs(float(rows[name][5])) < 3, last  # error/σ
    assert (tmp_path / "convergence.png").stat().st_size > 10_000
    assert "accuracy map not drawn" in out.stderr
