"""A misspelt key in a parameters file stops the node with one line naming the file, the section,
the key and the nearest valid name (as a misspelt -p does), in a section naming the node and in
`/**`; keys of `/**` that another node of this package has are not typos (the shared
config/novosibirsk.yaml holds every node's). Real node processes; the list of every node's
parameters (nodes.parameter_names) is checked against what each running node declares."""

from __future__ import annotations

import socket
import textwrap
from pathlib import Path

import pytest

from _helpers.cli import run_node
from conftest import ROOT, requires_ros

pytestmark = requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"


def _file(tmp_path: Path, text: str, name: str = "typo.yaml") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return str(path)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# what each node needs beside the shared file to start here (the bridge: an ASTERIX source and
# a port of its own; the server: no cache in the user's home)
EXTRA = {
    "bias_estimator": {},
    "synthetic_radars": {"time_scale": 1.0},
    "accuracy_server": {"cache_dir": '""'},
    "asterix_bridge": {"source_map": '["25/12=EAST_225"]', "address": "127.0.0.1"},
}
STARTED = {"bias_estimator": "estimating", "synthetic_radars": "simulating", "accuracy_server": "grid",
           "asterix_bridge": "bridging"}


def _extra_args(exe: str) -> list[str]:
    args = [a for k, v in EXTRA[exe].items() for a in ("-p", f"{k}:={v}")]
    return args + (["-p", f"port:={_free_udp_port()}"] if exe == "asterix_bridge" else [])


@pytest.mark.parametrize("exe, text, says", [
    ("bias_estimator", """
        bias_estimator:
          ros__parameters:
            windw_duration: 100.0
     """, "section bias_estimator: bias_estimator has no parameter windw_duration (nearest valid name: window_length)"),
    ("bias_estimator", """
        /**/bias_estimator:
          ros__parameters:
            segment: {epsilom: 0.2}
     """, "section /**/bias_estimator: bias_estimator has no parameter segment.epsilom "
          "(nearest valid name: segment.epsilon)"),
    ("bias_estimator", """
        /**:
          ros__parameters:
            publish_perod: 2.0
     """, "section /**: no node of radar_bias_ros has parameter publish_perod (nearest valid name: publish_period)"),
    # a parameter of another node, in a section naming this one: a mistake too
    ("bias_estimator", """
        bias_estimator:
          ros__parameters:
            time_scale: 10.0
     """, "section bias_estimator: bias_estimator has no parameter time_scale (a parameter of synthetic_radars)"),
    # a misspelt radar key, found by the network check: named with its file too
    ("bias_estimator", """
        /**:
          ros__parameters:
            radars: {EAST_225: {sigma_azimth: 0.001}}
     """, "section /**: no node of radar_bias_ros has parameter radars.EAST_225.sigma_azimth "
          "(nearest valid name: radars.EAST_225.sigma_azimuth)"),
    # its last component compared, not the whole name (the long prefix made 'sic' the nearest)
    ("bias_estimator", """
        /**:
          ros__parameters:
            radars: {TOLMACHEVO_1: {rnage_sigma: 70.0}}
     """, "section /**: no node of radar_bias_ros has parameter radars.TOLMACHEVO_1.rnage_sigma "
          "(nearest valid name: radars.TOLMACHEVO_1.sigma_range)"),
    ("synthetic_radars", """
        /**:
          ros__parameters:
            time_scal: 10.0
     """, "section /**: no node of radar_bias_ros has parameter time_scal (nearest valid name: time_scale)"),
    ("accuracy_server", """
        accuracy_server:
          ros__parameters:
            resolutoin: 5000.0
     """, "section accuracy_server: accuracy_server has no parameter resolutoin (nearest valid name: resolution)"),
    ("asterix_bridge", """
        /*:
          ros__parameters:
            cat021_editon: "2"
     """, "section /*: no node of radar_bias_ros has parameter cat021_editon (nearest valid name: cat021_edition)"),
])
def test_a_misspelt_key_in_a_params_file_stops_the_node_with_one_line(tmp_path, exe, text, says):
    path = _file(tmp_path, text)
    code, out = run_node(exe, "--params-file", str(CONFIG), "--params-file", path, *_extra_args(exe), seconds=60)
    assert code == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert lines == [f"error: {path}: {says}"], out  # the only line: before the node logs anything


@pytest.mark.parametrize("exe", sorted(EXTRA))
def test_every_node_starts_on_the_shared_config_and_its_own_valid_section(tmp_path, exe):
    """novosibirsk.yaml's /** holds the four nodes' parameters: none of them is a typo for any
    node; a section naming the node with its own keys (nested ones too) is taken."""
    own = {"bias_estimator": "window_length: 600.0\n    segment: {epsilon: 0.25}\n    merge: {slack: 2.0}",
           "synthetic_radars": "n_targets: 7",
           "accuracy_server": "resolution: 20000.0",
           "asterix_bridge": "dedupe: false"}[exe]
    path = _file(tmp_path, f"{exe}:\n  ros__parameters:\n    {own}\n", "own.yaml")
    code, out = run_node(exe, "--params-file", str(CONFIG), "--params-file", path, *_extra_args(exe),
                         seconds=120, until=STARTED[exe])
    assert code is None and STARTED[exe] in out and "error:" not in out, out
    if exe == "bias_estimator":
        assert "window 600 s" in out
    if exe == "synthetic_radars":
        assert "simulating 7 aircraft" in out


def test_the_list_of_every_nodes_parameters_is_what_the_nodes_declare(tmp_path):
    """nodes.parameter_names.NODE_PARAMETERS == the names each running node lists (without the
    network and ROS's own): a parameter added to a node and not to the list fails here."""
    import rclpy
    from rcl_interfaces.srv import ListParameters
    from rclpy.executors import SingleThreadedExecutor

    from radar_bias_ros.nodes.launch import NodeProcess
    from radar_bias_ros.nodes.parameter_names import NODE_PARAMETERS, ROS_PARAMETERS, is_network_parameter
    from radar_bias_ros.nodes.service import call_service

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("parameter_lister", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        for exe in sorted(NODE_PARAMETERS):
            params = {"cache_dir": "", "source_map": ["25/12=EAST_225"], "address": "127.0.0.1",
                      "port": _free_udp_port()}
            proc = NodeProcess(exe, params_files=[CONFIG], remaps={"__ns": "/listing"},
                               params={k: v for k, v in params.items() if k in NODE_PARAMETERS[exe]})
            try:
                client = node.create_client(ListParameters, f"/listing/{exe}/list_parameters")
                res = call_service(node, client, ListParameters.Request(), timeout=120.0,
                                   spin=lambda t: executor.spin_once(timeout_sec=t))
                names = {n for n in res.result.names if not is_network_parameter(n) and n not in ROS_PARAMETERS}
                assert names == set(NODE_PARAMETERS[exe]), (exe, names ^ set(NODE_PARAMETERS[exe]), proc.output())
                node.destroy_client(client)
            finally:
                proc.stop()
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
