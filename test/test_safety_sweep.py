"""What a second hostile-input sweep found (issue 14, second pass): each is one line and exit 2
now, at once, where it was a hang, a traceback, a multi-line error or exit 0 on garbage."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from _helpers.cli import BIN, assert_one_line_error, radar_bias, simulated_bag
from conftest import ROOT, requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"
ASTERIX = ROOT / "config" / "asterix_sample.yaml"
one_line = functools.partial(assert_one_line_error, stdout_too=True)  # nothing on stdout either
cli = functools.partial(radar_bias, timeout=30)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return simulated_bag(tmp_path_factory.mktemp("sweep") / "bag", CONFIG, 120, 3)


def _pcap() -> str:
    return pytest.importorskip("asterix").get_sample_file("cat_034_048.pcap")


CLI_CASES = [
    (["accuracy", "--config", "/dev/zero", "--at", "0,0"], "larger than 8 MiB"),           # was a hang
    (["accuracy-map", "--config", CONFIG, "--out", "m.png", "--units", "furlong"], "invalid choice"),  # usage block
    (["estimate"], "required"),
    (["frobnicate"], "invalid choice"),
    (["accuracy", "--config", CONFIG, "--at", "1e308,1e308"], "within"),                  # overflow warnings, exit 0
    (["demo", "--config", CONFIG, "--duration", "-1"], "--duration"),                     # was a hang
    (["demo", "--config", CONFIG, "--duration", "nan"], "--duration"),                    # was exit 0
    (["demo", "--config", CONFIG, "--time-scale", "0"], "--time-scale"),                  # was ZeroDivisionError
    (["demo", "--config", CONFIG, "--time-scale", "-1"], "--time-scale"),
    (["record", "r", "--max-estimates", "-1", "--duration", "1"], "--max-estimates"),
]


@pytest.mark.parametrize("args, says", CLI_CASES)
def test_cli_sweep(tmp_path, args, says):
    one_line(cli(*args, cwd=tmp_path), says)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, says", [
    (["--default-altitude", "nan"], "--default-altitude"), (["--default-altitude", "1e300"], "--default-altitude")])
def test_import_asterix_sweep(tmp_path, args, says):
    one_line(cli("import-asterix", _pcap(), "--config", ASTERIX, "--out", tmp_path / "b", *args), says)
    one_line(cli("import-asterix", "/dev/zero", "--config", ASTERIX, "--out", tmp_path / "b", "--date",
                 "2020-01-01"), "not a regular file")
    assert list(tmp_path.iterdir()) == []


@requires_ros
@pytest.mark.parametrize("args, says", [
    (["--wait-timeout", "nan"], "--wait-timeout"),        # waited forever
    (["--wait-subscribers", "-1"], "--wait-subscribers"),  # replayed a whole log in real time
    (["--rate", "nan"], "--rate"), (["--max-plot-rate", "nan"], "--max-plot-rate"),  # after a 10 s wait
    (["--ack-timeout", "nan"], "--ack-timeout")])
def test_replay_numbers_are_checked_before_any_wait(bag, args, says):
    t = time.monotonic()
    one_line(cli("replay", bag, *args), says)
    assert time.monotonic() - t < 8


# --------------------------------------------------------------------------- nodes


def node(name: str, *ros_args: str, seconds: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / name), "--ros-args", *ros_args], capture_output=True, text=True,
                          timeout=seconds, env={**os.environ, "RCUTILS_LOGGING_BUFFERED_STREAM": "0"})


@requires_ros
@pytest.mark.parametrize("name, args, says", [
    ("synthetic_radars", ["-p", "time_scale:=1e308"], "time_scale"),
    ("synthetic_radars", ["-p", "n_targets:=1000000000"], "n_targets"),   # was killed for memory
    ("synthetic_radars", ["-p", "start_time:=1e300"], "start_time"),
    ("synthetic_radars", ["-p", "duration:=-1"], "duration"),
    ("synthetic_radars", ["-p", "topic:=bad topic"], "topic"),            # InvalidTopicNameException
    ("asterix_bridge", ["-p", "topic:=bad topic"], "topic"),
    ("asterix_bridge", ["-p", "source:=file", "-p", "file_path:=/dev/zero", "-p", "date:=2020-01-01"],
     "not a regular file"),                                               # read /dev/zero without end
    ("accuracy_server", ["-p", "config_file:=/dev/zero"], "larger than 8 MiB"),
])
def test_node_sweep(name, args, says):
    config = ASTERIX if name == "asterix_bridge" else CONFIG
    one_line(node(name, "--params-file", str(config), *args), says)


@requires_ros
def test_sigterm_while_busy_is_a_quiet_stop():
    """A stop while a callback publishes ("publisher's context is invalid") is not a traceback."""
    proc = subprocess.Popen([str(BIN / "synthetic_radars"), "--ros-args", "--params-file", str(CONFIG),
                             "-p", "time_scale:=10000.0", "-p", "max_plot_rate:=1000000.0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert "Traceback" not in err and proc.returncode in (0, -signal.SIGTERM), err[-2000:]
