"""Starting the nodes as a user would: -p overrides, integer values, typos, bad files."""

from __future__ import annotations

from pathlib import Path

import pytest

from _helpers.cli import run_node
from conftest import ROOT, requires_ros

pytestmark = requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"


def start(exe: str, *ros_args: str, seconds: float = 30.0, until: str | None = None) -> tuple[int | None, str]:
    """Run a node until it exits (at most `seconds`) or, with `until`, until it logs that text;
    (exit code or None if still running, output)."""
    return run_node(exe, *ros_args, seconds=seconds, until=until)


def params(tmp_path: Path, text: str) -> str:
    path = tmp_path / "extra.yaml"
    path.write_text("/**:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in text.splitlines()))
    return str(path)


def test_p_after_the_params_file_overrides_the_config(tmp_path):
    code, out = start("bias_estimator", "--params-file", str(CONFIG), "-p", "window_length:=600.0",
                      until="window 600 s")
    assert code is None and "window 600 s" in out, out


NETWORK_ONLY = """radar_ids: ["A", "B"]
radars:
  A: {x: 0.0, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 5.0, plots_per_segment: 20}
  B: {x: 50000.0, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 20}"""


def test_integers_are_accepted_for_real_parameters(tmp_path):
    # (rcl keeps the first file's value when a later file changes its type: hence a file of its own)
    code, out = start("synthetic_radars", "--params-file", params(tmp_path, NETWORK_ONLY + "\n"
                      "n_targets: 12.0\ntime_scale: 5\ntrue_azimuth_bias: [0.001, 0.0]"), until="×5")
    assert code is None and "simulating 12 aircraft" in out and "×5" in out, out


@pytest.mark.parametrize("exe, args, says", [
    ("bias_estimator", ["-p", "window_length:=-1.0"], "window_length must be greater than 0"),
    ("bias_estimator", ["-p", "segment.epsilonn:=0.2"], "unknown parameter(s) segment.epsilonn"),
    ("bias_estimator", ["-p", "radars.EAST_225.sigma_azimth:=0.001"], "radars.EAST_225.sigma_azimth"),
    ("synthetic_radars", ["-p", "time_scale:=-1.0"], "time_scale must be greater than 0"),
    ("synthetic_radars", ["-p", "n_targets:=many"], "n_targets must be a number"),
    ("synthetic_radars", ["-p", "n_targets:=.inf"], "n_targets must be finite"),
])
def test_bad_parameters_give_one_line_and_exit_2(tmp_path, exe, args, says):
    code, out = start(exe, "--params-file", params(tmp_path, NETWORK_ONLY), *args)
    assert code == 2, out
    assert says in out and "Traceback" not in out, out


def test_a_missing_params_file_gives_one_line():
    code, out = start("bias_estimator", "--params-file", "/nonexistent/params.yaml")
    assert code == 2 and "cannot start" in out and "Traceback" not in out, out
