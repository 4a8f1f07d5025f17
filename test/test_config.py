"""Configuration loader: parsing, node sections, geodetic sites, flat parameters, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from radar_bias_ros.io.config import (ConfigError, load_config, load_network, network_from_parameters,
                                      network_parameters, project)

REPO = Path(__file__).resolve().parents[1]

PLANAR = """\
/**:
  ros__parameters:
    radar_ids: ["R1", "R2", "R3"]
    window: 600.0
    radars:
      R1:
        x: 0.0
        y: 0.0
        sigma_range: 70.0
        sigma_azimuth: 0.0014
        rotation_period: 10.0
        plots_per_segment: 20
      R2: {x: 1000.0, y: -2000.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 20}
      R3: {x: 225000.0, y: 33000.0, sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 10.0, plots_per_segment: 20, max_range: 400000.0}
/**/bias_estimator:
  ros__parameters:
    window: 300.0
    plot_topics: ["a", "b"]
"""

GEODETIC = """\
/**:
  ros__parameters:
    radar_ids: ["R1", "R2"]
    origin: {latitude: 55.0, longitude: 82.9}
    radars:
      R1: {latitude: 55.01, longitude: 82.95, altitude: 150.0, sac: 25, sic: 12,
           sigma_range: 70.0, sigma_azimuth: 0.0014, rotation_period: 4.0, plots_per_segment: 20}
      R2: {x: 1000.0, y: 2000.0, sigma_range: 60.0, sigma_azimuth: 0.001, rotation_period: 10.0, plots_per_segment: 15}
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "net.yaml"
    p.write_text(text)
    return p


def test_planar_network_in_radar_ids_order(tmp_path):
    cfg = load_config(write(tmp_path, PLANAR))
    net = cfg.network
    assert net.radar_ids == ["R1", "R2", "R3"]
    np.testing.assert_array_equal(net.sites, [[0, 0], [1000, -2000], [225000, 33000]])
    assert net.radars[2].max_range == 400000.0 and math.isinf(net.radars[0].max_range)
    assert cfg.origin is None and cfg.sources == {} and cfg.parameters["window"] == 600.0


def test_node_section_overrides_wildcard(tmp_path):
    path = write(tmp_path, PLANAR)
    for name in ("bias_estimator", "/bias_estimator", "/ns/bias_estimator"):
        params = load_config(path, node_name=name).parameters
        assert params["window"] == 300.0 and params["plot_topics"] == ["a", "b"]
        assert params["radars"]["R1"]["sigma_range"] == 70.0
    assert "plot_topics" not in load_config(path, node_name="accuracy_server").parameters


def test_geodetic_site_projected_with_pymap3d(tmp_path):
    import pymap3d

    cfg = load_config(write(tmp_path, GEODETIC))
    e, n, _ = pymap3d.geodetic2enu(55.01, 82.95, 0.0, 55.0, 82.9, 0.0)
    r1 = cfg.network.radars[0]
    assert (r1.x, r1.y) == pytest.approx((e, n), abs=1e-9)
    assert 3000 < r1.x < 3300 and 1000 < r1.y < 1200  # 0.05° east, 0.01° north at 55°N
    assert cfg.origin == (55.0, 82.9) and cfg.sources == {(25, 12): "R1"} and cfg.altitudes == {"R1": 150.0}
    assert project(55.0, 82.9, (55.0, 82.9)) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_flat_parameters_round_trip(tmp_path):
    cfg = load_config(write(tmp_path, GEODETIC))
    flat = network_parameters(cfg)
    assert flat["radar_ids"] == ["R1", "R2"] and flat["radars.R1.sac"] == 25
    assert isinstance(flat["radars.R2.plots_per_segment"], int)
    net = network_from_parameters(flat)
    assert net == cfg.network


def test_novosibirsk_config_loads():
    cfg = load_config(REPO / "config" / "novosibirsk.yaml")
    net = cfg.network
    assert len(net) == 4
    np.testing.assert_array_equal(net.sites / 1000, [[0, 0], [1, -2], [225, 33], [25, 380]])
    np.testing.assert_array_equal(net.sigma_range, 70.0)
    np.testing.assert_array_equal(net.sigma_azimuth, 0.0014)
    np.testing.assert_array_equal(net.plots_per_segment, 20)
    assert load_network(REPO / "config" / "novosibirsk.yaml") == net


BAD = [
    ("/**:\n  ros__parameters:\n    radar_ids: [R1\n", "malformed YAML"),
    ("/**:\n  ros__parameters:\n    radars: {}\n", "radar_ids: missing"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1, R2]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R2: listed in radar_ids but not defined"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n      R9: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R9: defined but not listed"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1, R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "radar_ids: duplicate id R1"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n      R1: {x: 0, y: 0, sigma_range: 1, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "duplicate key 'R1'"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: -70, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R1.sigma_range: must be positive"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 70, sigma_azimuth: .nan, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R1.sigma_azimuth: must be finite"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 70, sigma_azimuth: 0.001, rotation_period: 0, plots_per_segment: 1}\n",
     "radars.R1.rotation_period: must be positive"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 70, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 0}\n",
     "radars.R1.plots_per_segment: must be >= 1"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 70, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 2.5}\n",
     "radars.R1.plots_per_segment: expected an integer"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {latitude: 55, longitude: 83, sigma_range: 70, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "geodetic site needs a top-level origin"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {x: 0, y: 0, sigma_range: 70, sigma_azimut: 1, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R1.sigma_azimut: unknown key"),
    ("/**:\n  ros__parameters:\n    radar_ids: [R1]\n    radars:\n      R1: {y: 0, sigma_range: 70, sigma_azimuth: 0.001, rotation_period: 1, plots_per_segment: 1}\n",
     "radars.R1: missing site"),
    ("- just\n- a list\n", "expected a ROS 2 parameters file"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_bad_files_give_one_line_naming_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert message in text and str(path) in text and "\n" not in text


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.yaml")
    assert issubclass(ConfigError, ValueError)


def test_flat_parameters_are_validated_too():
    with pytest.raises(ConfigError, match="radars.R1.sigma_range: must be positive"):
        network_from_parameters({"radar_ids": ["R1"], "radars.R1.x": 0.0, "radars.R1.y": 0.0,
                                 "radars.R1.sigma_range": 0.0, "radars.R1.sigma_azimuth": 1e-3,
                                 "radars.R1.rotation_period": 4.0, "radars.R1.plots_per_segment": 20})


def test_parameter_sections_as_rcl_applies_them(tmp_path):
    """The sections of a parameters file that apply to a node, names flattened with dots as rcl
    does; shared sections (a wildcard last name) told from those naming one node."""
    from radar_bias_ros.io.config import is_shared_section, parameter_sections

    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    a: 1\n    segment: {epsilon: 0.2, deep: {x: [1, 2]}}\n"
                    "    empty: {}\n"
                    "bias_estimator:\n  ros__parameters: {b: 2}\n"
                    "/ns/*:\n  ros__parameters: {c: 3}\n"
                    "/**/bias_estimator:\n  ros__parameters: {d: 4}\n"
                    "other_node:\n  ros__parameters: {e: 5}\n")
    assert parameter_sections(path, "/bias_estimator") == [
        ("/**", {"a": 1, "segment.epsilon": 0.2, "segment.deep.x": [1, 2]}), ("bias_estimator", {"b": 2}),
        ("/**/bias_estimator", {"d": 4})]
    assert [k for k, _ in parameter_sections(path, "/ns/bias_estimator")] == ["/**", "/ns/*", "/**/bias_estimator"]
    assert [is_shared_section(k) for k in ("/**", "/*", "/ns/*", "bias_estimator", "/**/bias_estimator")] == [
        True, True, True, False, False]
