"""accuracy_server as a process: a client node in this process talks to it over DDS (loopback).

Answers are compared with eq. 8 (core.closed_form) within 2 × tolerance (see test_accuracy_grid.py
for why 2×); bad requests get success=false with the reason; the maps arrive latched; with
follow_parameters the grid follows σ changes and an added radar, and refuses bad values.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from conftest import requires_ros
from launch_utils import NodeProcess, wait_for

from radar_bias_ros.core import closed_form
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.io.config import load_network

pytestmark = requires_ros
TOLERANCE = 1e-3
FOLLOW = "/follow"  # namespace of the follow_parameters servers (the module's server is at /)


@pytest.fixture(scope="module")
def ros():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    node = rclpy.create_node("accuracy_test_client")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def start_server(config, cache_dir, namespace="/", **params) -> NodeProcess:
    return NodeProcess("accuracy_server", params_files=[config], remaps={"__ns": namespace},
                       params={"cache_dir": str(cache_dir), "tolerance": TOLERANCE, **params})


@pytest.fixture(scope="module")
def server(novosibirsk_config, tmp_path_factory):
    proc = start_server(novosibirsk_config, tmp_path_factory.mktemp("cache"), max_points_per_request=20_000)
    yield proc
    assert proc.stop() == 0, proc.output()[-2000:]  # Ctrl-C: quiet, clean exit
    proc.kill()


def call(ros, client, x, y, procs=(), timeout=10.0):
    from radar_bias_msgs.srv import GetGeometricAccuracy

    node, executor = ros
    req = GetGeometricAccuracy.Request()
    req.x = [float(v) for v in x]
    req.y = [float(v) for v in y]
    return _call(executor, client, req, timeout, procs)


def _call(executor, client, req, timeout, procs):
    """call_service (resends across DDS's first-call race), failing with the servers' logs."""
    from radar_bias_ros.nodes.service import call_service

    try:
        return call_service(None, client, req, timeout, spin=lambda t: executor.spin_once(timeout_sec=t))
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n" + "\n".join(p.output()[-3000:] for p in procs)) from None


def make_client(ros, proc, name="/get_geometric_accuracy", timeout=30.0):
    from radar_bias_msgs.srv import GetGeometricAccuracy

    node, executor = ros
    client = node.create_client(GetGeometricAccuracy, name)
    wait_for(client.service_is_ready, timeout, lambda t: executor.spin_once(timeout_sec=t),
             "get_geometric_accuracy", [proc])
    return client


def test_answers_match_closed_form(ros, server, novosibirsk_config):
    net = load_network(novosibirsk_config)
    client = make_client(ros, server)
    rng = np.random.default_rng(11)
    pts = np.column_stack((rng.uniform(-150e3, 400e3, 2000), rng.uniform(-150e3, 550e3, 2000)))  # some outside
    pts = np.vstack((pts, [[0.0, 0.0], [25e3, 380e3]]))  # on two sites: not observable
    res = call(ros, client, pts[:, 0], pts[:, 1], [server])
    assert res.success, res.message
    assert list(res.radar_ids) == net.radar_ids
    acc = np.asarray(res.accuracy)
    per = np.asarray(res.per_radar).reshape(len(pts), len(net))
    acc_exact, per_exact = closed_form.accuracy(net, pts)
    assert np.isinf(acc[-2:]).all() and np.isinf(acc_exact[-2:]).all()
    assert np.max(np.abs(acc[:-2] / acc_exact[:-2] - 1)) <= 2 * TOLERANCE
    assert np.max(np.abs(per[:-2] / per_exact[:-2] - 1)) <= 2 * TOLERANCE
    assert "built" in server.output()  # first start: grid computed and cached


@pytest.mark.parametrize("x, y, why", [
    ([1.0, 2.0], [1.0], "differ in length"),
    ([1.0, math.nan], [1.0, 2.0], "not finite"),
    ([1.0], [math.inf], "not finite"),
    (np.zeros(20_001), np.zeros(20_001), "too many points"),
])
def test_bad_requests_are_refused_with_reason(ros, server, x, y, why):
    client = make_client(ros, server)
    res = call(ros, client, x, y, [server])
    assert not res.success and why in res.message
    assert len(res.accuracy) == 0 and len(res.per_radar) == 0
    ok = call(ros, client, [50e3], [50e3], [server])  # the server keeps serving
    assert ok.success and len(ok.accuracy) == 1 and math.isfinite(ok.accuracy[0])


def test_empty_request_is_fine(ros, server):
    res = call(ros, make_client(ros, server), [], [], [server])
    assert res.success and len(res.accuracy) == 0


def test_latched_maps_and_diagnostics(ros, server, novosibirsk_config):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    node, executor = ros
    bad = call(ros, make_client(ros, server), [1.0, 2.0, 3.0], [1.0], [server])  # counted in the diagnostics
    assert not bad.success
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got: dict = {}
    subs = [node.create_subscription(OccupancyGrid, "/accuracy_map", lambda m: got.setdefault("occ", m), latched),
            node.create_subscription(Image, "/accuracy_map/raw", lambda m: got.setdefault("raw", m), latched),
            node.create_subscription(DiagnosticArray, "/diagnostics",
                                     lambda m: got.__setitem__("diag", m) if any(
                                         s.name.startswith("accuracy_server") for s in m.status) else None, 10)]
    spin = lambda t: executor.spin_once(timeout_sec=t)  # noqa: E731
    diag = lambda: {kv.key: kv.value for s in got["diag"].status for kv in s.values}  # noqa: E731
    wait_for(lambda: {"occ", "raw", "diag"} <= set(got) and "(3 vs 1)" in diag()["last_rejection"], 15, spin,
             "latched maps and diagnostics after the bad request", [server])
    occ, raw = got["occ"], got["raw"]
    assert occ.header.frame_id == "map" and raw.header.frame_id == "map" and raw.encoding == "32FC1"
    res = occ.info.resolution
    x = occ.info.origin.position.x + res / 2 + res * np.arange(occ.info.width)
    y = occ.info.origin.position.y + res / 2 + res * np.arange(occ.info.height)
    j_exact, _ = closed_form.accuracy_grid(load_network(novosibirsk_config), x, y)
    j_raw = np.frombuffer(bytes(raw.data), dtype="<f4").reshape(raw.height, raw.width)[::-1]  # north up
    np.testing.assert_allclose(j_raw, j_exact.astype(np.float32), rtol=1e-6)
    levels = np.asarray(occ.data, dtype=np.int8).reshape(occ.info.height, occ.info.width)
    assert ((levels == -1) == ~np.isfinite(j_exact)).all() and (levels == -1).sum() >= 1  # a site on a node
    assert levels.max() == 100 and levels[levels >= 0].min() == 0
    values = diag()
    assert values["grid_ready"] == "True" and int(values["requests_rejected"]) >= 1
    assert "differ in length" in values["last_rejection"]
    for s in subs:
        node.destroy_subscription(s)


def _set(ros, proc, params: dict, timeout=10.0, node_name=FOLLOW + "/accuracy_server"):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    node, executor = ros
    client = node.create_client(SetParameters, node_name + "/set_parameters")
    spin = lambda t: executor.spin_once(timeout_sec=t)  # noqa: E731
    wait_for(client.service_is_ready, timeout, spin, "set_parameters", [proc])
    result = _call(executor, client, SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in params.items()]), timeout, [proc])
    node.destroy_client(client)
    return result.results


def test_follow_parameters_recomputes_in_background(ros, server, novosibirsk_config, tmp_path):
    cache = tmp_path / "cache"
    service = FOLLOW + "/get_geometric_accuracy"
    first = start_server(novosibirsk_config, cache, FOLLOW)  # fills this test's cache
    try:
        make_client(ros, first, service)
    finally:
        assert first.stop() == 0
    proc = start_server(novosibirsk_config, cache, FOLLOW, follow_parameters=True)
    try:
        client = make_client(ros, proc, service)
        wait_for(lambda: "cache hit" in proc.output(), 10, lambda t: time.sleep(t), "cache hit log", [proc])
        net = load_network(novosibirsk_config)
        pts = np.array([[100e3, 150e3], [-50e3, 300e3]])

        bad = _set(ros, proc, {"radars.EAST_225.sigma_range": -5.0})
        assert not bad[0].successful and "sigma_range" in bad[0].reason
        assert not _set(ros, proc, {"no_such_parameter": 1.0})[0].successful

        assert all(r.successful for r in _set(ros, proc, {"radars.EAST_225.sigma_range": 300.0}))
        changed = replace(net, "EAST_225", sigma_range=300.0)
        expect = closed_form.accuracy(changed, pts)[0]
        wait_for(lambda: np.allclose(call(ros, client, *pts.T, [proc]).accuracy, expect, rtol=2 * TOLERANCE),
                 20, lambda t: time.sleep(t), "grid recomputed with the new σ_r", [proc])

        new = {"x": 300e3, "y": 300e3, "sigma_range": 70.0, "sigma_azimuth": 0.0014,
               "rotation_period": 10.0, "plots_per_segment": 20}
        assert all(r.successful for r in _set(ros, proc, {f"radars.NEW.{k}": v for k, v in new.items()}))
        assert all(r.successful for r in _set(ros, proc, {"radar_ids": net.radar_ids + ["NEW"]}))
        grown = Network(changed.radars + (Radar("NEW", **new),))
        expect = closed_form.accuracy(grown, pts)[0]
        wait_for(lambda: len(call(ros, client, *pts.T, [proc]).radar_ids) == 5, 20,
                 lambda t: time.sleep(t), "grid with the added radar", [proc])
        res = call(ros, client, *pts.T, [proc])
        np.testing.assert_allclose(res.accuracy, expect, rtol=2 * TOLERANCE)
        assert len(res.per_radar) == 2 * 5
    finally:
        assert proc.stop(signal.SIGINT) == 0, proc.output()[-2000:]
        proc.kill()


def test_network_from_config_file_parameter(ros, novosibirsk_config, tmp_path):
    """-p config_file:=F instead of --params-file; -p still overrides a value of the file."""
    proc = NodeProcess("accuracy_server", remaps={"__ns": "/cf"},
                       params={"config_file": str(novosibirsk_config), "cache_dir": str(tmp_path),
                               "radars.EAST_225.sigma_range": 140.0, "resolution": 5000.0})
    try:
        res = call(ros, make_client(ros, proc, "/cf/get_geometric_accuracy"), [100e3], [150e3], [proc])
        net = replace(load_network(novosibirsk_config), "EAST_225", sigma_range=140.0)
        assert res.success and list(res.radar_ids) == net.radar_ids
        assert res.accuracy[0] == pytest.approx(closed_form.accuracy(net, np.array([[100e3, 150e3]]))[0][0],
                                                rel=2 * TOLERANCE)
    finally:
        assert proc.stop() == 0, proc.output()[-2000:]
        proc.kill()


def test_bad_network_exits_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    radar_ids: [A]\n    radars:\n"
                   "      A: {x: 0.0, y: 0.0, sigma_range: -1.0, sigma_azimuth: 0.001,"
                   " rotation_period: 5.0, plots_per_segment: 20}\n")
    proc = NodeProcess("accuracy_server", params_files=[bad], params={"cache_dir": ""})
    try:
        proc.proc.wait(20)
        out = proc.output()
        assert proc.proc.returncode == 2 and "sigma_range" in out and "Traceback" not in out, out
    finally:
        proc.kill()


def replace(net: Network, radar_id: str, **changes) -> Network:
    from dataclasses import replace as dc_replace

    return Network(tuple(dc_replace(r, **changes) if r.radar_id == radar_id else r for r in net.radars))
