"""A node refused at start says exactly one line and has done nothing yet (issue 14, second pass):
real node processes given a bad `-p` or a bad parameters file."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, requires_ros

pytestmark = requires_ros

BIN = Path(sys.prefix) / "bin"
NOVOSIBIRSK = ROOT / "config" / "novosibirsk.yaml"
ASTERIX = ROOT / "config" / "asterix_sample.yaml"
CONFIG = {"bias_estimator": NOVOSIBIRSK, "accuracy_server": NOVOSIBIRSK, "synthetic_radars": NOVOSIBIRSK,
          "asterix_bridge": ASTERIX}
# A value of the wrong type for one parameter of each node (rcl would keep the file's value).
WRONG_TYPE = {"bias_estimator": "window_length:=abc", "accuracy_server": "resolution:=abc",
              "synthetic_radars": "n_targets:=abc", "asterix_bridge": "replay_rate:=abc"}


def run_node(node: str, *ros_args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / node), "--ros-args", "--params-file", str(CONFIG[node]), *ros_args],
                          capture_output=True, text=True, timeout=60, cwd=cwd,
                          env={**os.environ, "RCUTILS_LOGGING_BUFFERED_STREAM": "0"})


def assert_one_line_refusal(r: subprocess.CompletedProcess, says: str) -> None:
    out = r.stdout + r.stderr
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert r.returncode == 2, out[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) < 300, out[-2000:]
    assert says in lines[0], lines[0]


@pytest.mark.parametrize("node", sorted(CONFIG))
@pytest.mark.parametrize("kind", ["unknown", "wrong_type"])
def test_a_refused_p_is_the_only_line_printed(node, kind):
    arg = "no_such_parameter:=1" if kind == "unknown" else WRONG_TYPE[node]
    assert_one_line_refusal(run_node(node, "-p", arg, "-p", "cache_dir:=''") if node == "accuracy_server"
                            else run_node(node, "-p", arg), arg.split(":=")[0])


@pytest.mark.parametrize("node", sorted(CONFIG))
def test_a_bad_parameters_file_is_the_only_line_printed(tmp_path, node):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"/**/{node}:\n  ros__parameters:\n    {WRONG_TYPE[node].replace(':=', ': ')}\n")
    assert_one_line_refusal(run_node(node, "--params-file", str(bad)), WRONG_TYPE[node].split(":=")[0])


def test_a_refused_estimator_has_not_touched_its_state_file(tmp_path):
    """A state file of ours that fails its checksum is set aside only by a node that starts:
    a refused start leaves it where it is, byte for byte."""
    state = tmp_path / "state.json"
    state.write_text('{"format": "radar_bias_ros.state", "version": 1, "sha256": "0", "payload": {}}')
    before = state.read_bytes()
    r = run_node("bias_estimator", "-p", f"state_file:={state}", "-p", "window_length:=abc")
    assert_one_line_refusal(r, "-p window_length")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"] and state.read_bytes() == before


def test_a_refused_accuracy_server_has_built_and_cached_nothing(tmp_path):
    cache = tmp_path / "cache"
    r = run_node("accuracy_server", "-p", f"cache_dir:={cache}", "-p", "no_such_parameter:=1")
    assert_one_line_refusal(r, "-p no_such_parameter")
    assert not cache.exists()


@pytest.mark.parametrize("args, says", [
    (["--params-file", "/nonexistent/params.yaml"], "Couldn't parse params file"),
    (["--params-file", "."], "Couldn't parse params file"),
    (["-p", "window_length:="], "Couldn't parse parameter override rule"),
    (["-r", "no_arrow"], "Couldn't parse remap rule"),
    (["--log-level", "loud"], "Couldn't parse log level"),
    (["--params-file"], "No file path provided"),
])
def test_arguments_rcl_cannot_parse_give_one_line(args, says):
    """rcl logs its own "[ERROR] [rcl]: Failed to parse global arguments" before rclpy raises:
    it is held back, and its reason said once, without rcl's source locations."""
    r = run_node("bias_estimator", *args)
    assert_one_line_refusal(r, says)
    assert "/src/" not in r.stderr, r.stderr


def test_a_broken_yaml_parameters_file_gives_one_line(tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("/**:\n  ros__parameters:\n    [radar_ids: \n")
    assert_one_line_refusal(run_node("synthetic_radars", "--params-file", str(broken)), "broken.yaml")
