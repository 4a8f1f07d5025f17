"""The package as a ROS user meets it: manifest, ament index, executables, interface contract."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, SHARED, requires_ros

EXECUTABLES = ["bias_estimator", "accuracy_server", "synthetic_radars", "asterix_bridge", "radar-bias"]


def test_manifests_are_valid_format_3():
    from catkin_pkg.package import parse_package

    for folder, name, build_type in ((ROOT, "radar_bias_ros", "ament_python"),
                                     (ROOT / "msg_defs", "radar_bias_msgs", "ament_cmake")):
        pkg = parse_package(folder / "package.xml")
        pkg.validate()
        assert pkg.name == name and pkg.package_format == 3
        assert pkg.get_build_type() == build_type


@requires_ros
def test_ament_index_and_share_files():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("radar_bias_ros"))
    assert (share / "package.xml").is_file()
    assert (share / "config" / "novosibirsk.yaml").is_file()
    assert (Path(get_package_share_directory("radar_bias_msgs")) / "msg" / "BiasEstimate.msg").is_file()


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_executables_for_bin_and_ros2_run(exe):
    prefix = Path(sys.prefix)
    assert (prefix / "bin" / exe).exists()
    assert (prefix / "lib" / "radar_bias_ros" / exe).exists(), "ros2 run looks under lib/<package>"


def _fields(text: str) -> list[str]:
    return [" ".join(line.split("#", 1)[0].split()) for line in text.splitlines() if line.split("#", 1)[0].strip()]


def test_interfaces_match_the_contract_field_by_field():
    md = SHARED / "interfaces.md"
    if not md.exists():
        pytest.skip("../shared/interfaces.md not present")
    contract = re.findall(r"`((?:msg|srv)/\w+\.(?:msg|srv))`\s*```\n(.*?)```", md.read_text(), re.S)
    assert len(contract) == 6
    for name, body in contract:
        assert _fields((ROOT / "msg_defs" / name).read_text()) == _fields(body), name


@requires_ros
def test_generated_messages_have_the_contract_fields():
    from radar_bias_msgs.msg import BiasEstimate, RadarPlot, ReferencePlot, ReferencePlotArray
    from radar_bias_msgs.srv import GetGeometricAccuracy

    assert list(RadarPlot.get_fields_and_field_types()) == ["header", "radar_id", "target_id", "range", "azimuth"]
    assert list(BiasEstimate.get_fields_and_field_types())[-6:] == [
        "accuracy", "parameters", "range_bias", "range_gain", "time_bias", "full_covariance"]
    assert list(ReferencePlot.get_fields_and_field_types()) == ["header", "source_id", "target_id", "x", "y", "sigma"]
    assert list(ReferencePlotArray.get_fields_and_field_types()) == ["header", "plots"]
    assert "per_radar" in GetGeometricAccuracy.Response.get_fields_and_field_types()


def test_command_line_lists_every_command():
    out = subprocess.run([str(Path(sys.prefix) / "bin" / "radar-bias"), "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for cmd in ("simulate", "estimate", "accuracy", "accuracy-map", "replay", "record", "import-asterix", "demo"):
        assert cmd in out.stdout
