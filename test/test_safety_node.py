"""The live estimator never destroys what the user owns and no input brings it down (issue 14):
real bias_estimator processes given hostile state files and parameters."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from _helpers.cli import run_node, tree
from conftest import ROOT, requires_ros

pytestmark = requires_ros

CONFIG = ROOT / "config" / "novosibirsk.yaml"
BIN = Path(sys.prefix) / "bin"


def start(*ros_args: str, seconds: float = 30.0, until: str | None = None) -> tuple[int | None, str]:
    """Run bias_estimator until it exits, at most `seconds` (a refusal exits at once; a loaded
    machine may take a while to start it), or until its output shows `until`; (exit code, or
    None if still running; output)."""
    return run_node("bias_estimator", "--params-file", str(CONFIG), *ros_args, seconds=seconds, until=until)


# --------------------------------------------------------------------------- item 1


@pytest.mark.parametrize("kind", ["directory", "config", "other_file", "empty_file", "symlink"])
def test_a_state_file_path_that_is_not_ours_is_refused_and_never_moved(tmp_path, kind):
    user = tmp_path / "user"
    user.mkdir()
    (user / "keep.txt").write_text("the user's")
    target = {"directory": user, "config": user / "config.yaml", "other_file": user / "notes.json",
              "empty_file": user / "state.json", "symlink": user / "link.json"}[kind]
    if kind == "config":
        target.write_bytes(CONFIG.read_bytes())
    elif kind == "other_file":
        target.write_text('{"format": "something else"}')
    elif kind == "empty_file":
        target.write_text("")
    elif kind == "symlink":
        target.symlink_to(user / "keep.txt")
    before = tree(tmp_path)
    code, out = start("-p", f"state_file:={target}")
    assert code == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and "state_file" in lines[0] and len(lines[0]) < 300, out
    assert "Traceback" not in out
    assert tree(tmp_path) == before, "nothing under the user's directory moved or changed"


# --------------------------------------------------------------------------- item 5


def _checksummed(path: Path, payload_text: str) -> None:
    """A state file whose checksum matches its (bad) payload, as our writer would lay it out."""
    payload = json.loads(payload_text)
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True, allow_nan=True).encode()).hexdigest()
    path.write_text(json.dumps({"format": "radar_bias_ros.state", "version": 1, "sha256": digest,
                                "payload": payload}))


def _good_payload() -> dict:
    from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    return OnlineEstimator(cfg.network, EstimatorSettings.from_parameters(cfg.parameters)).snapshot()


BAD_CONTENT = {
    "unknown_radar": lambda p: {**p, "radar_ids": ["NOWHERE", *p["radar_ids"][1:]]},
    "newest_time_list": lambda p: {**p, "newest_time": [1, 2]},
    "closed_list": lambda p: {**p, "closed": ["a"]},
    "reference_strings": lambda p: {**p, "reference": ["x"] * len(p["reference"])},
    "window_none": lambda p: {**p, "window": None},
}


@pytest.mark.parametrize("name", [*BAD_CONTENT, "deeply_nested"])
def test_a_checksummed_state_file_with_bad_content_is_set_aside_not_a_crash(tmp_path, name):
    state = tmp_path / "state.json"
    if name == "deeply_nested":
        depth = 200_000
        nested = "[" * depth + "]" * depth
        digest = hashlib.sha256(('{"x": ' + nested + "}").encode()).hexdigest()
        state.write_text('{"format": "radar_bias_ros.state", "version": 1, "sha256": "' + digest
                         + '", "payload": {"x": ' + nested + "}}")
    else:
        _checksummed(state, json.dumps(BAD_CONTENT[name](_good_payload())))
    code, out = start("-p", f"state_file:={state}", seconds=90.0, until="estimating ")  # up: its start-up line
    assert code is None, f"the node must stay up, exited {code}:\n{out[-2000:]}"
    assert "Traceback" not in out and "not trusted" in out, out
    assert list(tmp_path.glob("state.json.corrupt-*")), "the bad state file is kept aside for inspection"


# --------------------------------------------------------------------------- item 4


@pytest.mark.parametrize("name, value", [("min_publish_interval", "1e308"), ("publish_period", "1e308"),
                                         ("publish_period", "1e-9")])
def test_absurd_timer_periods_are_refused_at_start(name, value):
    code, out = start("-p", f"{name}:={value}")
    assert code == 2 and f"parameter {name} must be" in out and "Traceback" not in out, out


def test_absurd_timer_periods_are_refused_at_run_time():
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from launch_utils import NodeProcess
    from radar_bias_ros.nodes.service import call_service

    est = NodeProcess("bias_estimator", [CONFIG])
    rclpy.init()
    node = rclpy.create_node("safety_param_client")
    try:
        client = node.create_client(SetParameters, "/bias_estimator/set_parameters")
        for name, value in (("publish_period", 1e308), ("min_publish_interval", 1e308),
                            ("publish_period", float("nan"))):
            req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
            res = call_service(node, client, req, timeout=30.0)
            assert not res.results[0].successful and name in res.results[0].reason
        time.sleep(1.5)
        assert est.alive(), est.output()
        req = SetParameters.Request(parameters=[Parameter(name="publish_period", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=0.5))])
        assert call_service(node, client, req, timeout=30.0).results[0].successful
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        est.stop()
    assert "Traceback" not in est.output()


# --------------------------------------------------------------------------- item 16

LOSSY_SERVER = r"""
import rclpy
from std_srvs.srv import Trigger
rclpy.init()
node = rclpy.create_node("lossy_server")
count = [0]
def answer(req, res):
    count[0] += 1
    res.success, res.message = True, f"answer {count[0]}"
    return res
srv = node.create_service(Trigger, "lossy", answer)
send = srv.send_response
def first_lost(response, header):  # the first response is lost, as in DDS's first-call race
    if count[0] > 1:
        send(response, header)
srv.send_response = first_lost
print("ready", flush=True)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def test_a_lost_first_response_is_recovered_by_resending(tmp_path):
    """The race of a first call (request before the response reader is matched) loses the first
    response: a plain call_async then waits for ever; call_service sends again and is answered."""
    import rclpy
    from std_srvs.srv import Trigger

    from radar_bias_ros.nodes.service import call_service

    server = subprocess.Popen([sys.executable, "-c", LOSSY_SERVER], stdout=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node("lossy_client")
    try:
        assert server.stdout.readline().strip() == "ready"
        plain = node.create_client(Trigger, "lossy")
        assert plain.wait_for_service(timeout_sec=20.0)
        future = plain.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=4.0)
        assert not future.done(), "the first response was lost: the plain call is left waiting"
        node.destroy_client(plain)
        server.send_signal(2)
        server.wait(10)
        server = subprocess.Popen([sys.executable, "-c", LOSSY_SERVER], stdout=subprocess.PIPE, text=True)
        assert server.stdout.readline().strip() == "ready"
        client = node.create_client(Trigger, "lossy")
        res = call_service(node, client, Trigger.Request(), timeout=30.0, first_wait=1.0)
        assert res.success and res.message == "answer 2"
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        server.send_signal(2)
        server.wait(10)


# --------------------------------------------------------------------------- item 10

@pytest.mark.parametrize("arg", ["window_length:=abc", "jump_confirm:=2.5", "derotate:=maybe",
                                 "radars.EAST_225.x:=abc", "plot_topics:=[]", "radar_ids:=[]", "windw_length:=5"])
def test_a_p_override_the_node_does_not_apply_stops_it(arg):
    code, out = start("-p", arg)
    assert code == 2 and f"-p {arg.split(':=')[0]}" in out and "Traceback" not in out, out


BAD_SETTINGS = [("max_time_jump", "-5.0", "max_time_jump"), ("max_time_jump", ".nan", "max_time_jump"),
                ("jump_confirm", "-1", "jump_confirm"), ("derotate", '"false"', "derotate"),
                ("jump_confirm", ".inf", "jump_confirm"), ("window_length", "[1, 2]", "window_length"),
                ("segment", "{min_duration: 400.0, max_duration: 300.0}", "min_duration")]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    """One 60-s bag of 2 aircraft (only read) for every BAD_SETTINGS case, not one simulate each."""
    sim = tmp_path_factory.mktemp("refuse") / "bag"
    r = subprocess.run([str(BIN / "radar-bias"), "simulate", "--config", str(CONFIG), "--duration", "60",
                        "--targets", "2", "--out", str(sim)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return sim


@pytest.mark.parametrize("key, value, says", BAD_SETTINGS)
def test_the_command_line_and_the_node_refuse_the_same_settings(tmp_path, small_bag, key, value, says):
    text = CONFIG.read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text + f"\n/**/bias_estimator:\n  ros__parameters:\n    {key}: {value}\n")
    code, out = start("--params-file", str(bad))
    assert code == 2 and says in out and "Traceback" not in out, out
    sim = small_bag
    r = subprocess.run([str(BIN / "radar-bias"), "estimate", str(sim), "--config", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr


# --------------------------------------------------------------------------- item 9


def test_a_grid_cache_of_garbage_with_a_recomputed_hash_is_not_served(tmp_path):
    """The cached grid's content is checked against eq. 8 at a few nodes before it is served."""
    import numpy as np
    import rclpy

    from launch_utils import NodeProcess
    from radar_bias_msgs.srv import GetGeometricAccuracy
    from radar_bias_ros.core import closed_form
    from radar_bias_ros.io import grid_cache
    from radar_bias_ros.io.config import load_network
    from radar_bias_ros.nodes.service import call_service

    cache = tmp_path / "cache"
    params = {"cache_dir": str(cache), "resolution": 5000.0}
    first = NodeProcess("accuracy_server", [CONFIG], params=params, remaps={"__ns": "/gc"})
    rclpy.init()
    node = rclpy.create_node("cache_client")
    try:
        client = node.create_client(GetGeometricAccuracy, "/gc/get_geometric_accuracy")
        call_service(node, client, GetGeometricAccuracy.Request(x=[0.0], y=[0.0]), timeout=60.0)
        assert first.stop() == 0
        (path,) = cache.glob("accuracy_grid_*.npz")
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
        key = str(arrays.pop("_key"))
        arrays.pop("_sha256")
        arrays["per_radar"] = np.full_like(arrays["per_radar"], 1e-30)
        arrays["accuracy"] = np.full_like(arrays["accuracy"], 4e-30)
        grid_cache.save(path, arrays, key)  # garbage, but its content hash recomputed
        again = NodeProcess("accuracy_server", [CONFIG], params=params, remaps={"__ns": "/gc"})
        try:
            res = call_service(node, client, GetGeometricAccuracy.Request(x=[100e3], y=[150e3]), timeout=60.0)
            exact = closed_form.accuracy(load_network(CONFIG), np.array([[100e3, 150e3]]))[0][0]
            assert res.success and abs(res.accuracy[0] / exact - 1) < 1e-2, (res.accuracy, exact)
            assert "rebuilt (cache corrupt" in again.output()
        finally:
            again.stop()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        first.stop()


def test_a_grid_cache_zip_bomb_is_refused_unread(tmp_path):
    import tracemalloc
    import zipfile

    import numpy as np

    from radar_bias_ros.core.accuracy_grid import GridSpec, grid_key
    from radar_bias_ros.io import grid_cache
    from radar_bias_ros.io.config import load_network

    net = load_network(CONFIG)
    spec = GridSpec(-50e3, 50e3, -50e3, 50e3, 5000.0)
    key = grid_key(net, spec, None)
    path = grid_cache.cache_path(tmp_path, key)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("per_radar.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (64 << 20,)})
            zeros = b"\0" * (16 << 20)
            for _ in range(32):  # 512 MiB of zeros in a few hundred KB
                f.write(zeros)
    assert path.stat().st_size < 5_000_000
    tracemalloc.start()
    grid, status = grid_cache.load_or_build_grid(net, spec, tmp_path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "rebuilt (cache corrupt: unpacks to" in status and peak < 100e6, (status, peak)
    assert grid.per_radar.shape == (spec.ny, spec.nx, len(net))


# --------------------------------------------------------------------------- item 3 (node)


def test_the_node_caps_the_aircraft_it_follows_and_counts_evictions_on_diagnostics():
    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from launch_utils import NodeProcess, wait_for
    from radar_bias_msgs.msg import RadarPlotArray
    from radar_bias_ros.io import cdr
    from radar_bias_ros.nodes.common import PLOT_QOS

    est = NodeProcess("bias_estimator", [CONFIG], params={"segment.max_aircraft": 50})
    rclpy.init()
    node = rclpy.create_node("aircraft_flood")
    seen: dict = {}

    def on_diag(msg):
        for s in msg.status:
            if s.name == "bias_estimator: segments":
                seen.update({kv.key: kv.value for kv in s.values})
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = node.create_publisher(RadarPlotArray, "radar_plots", PLOT_QOS)
    spin = lambda t: rclpy.spin_once(node, timeout_sec=t)  # noqa: E731
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 30, spin, "the estimator's subscription", [est])
        for k in range(80):  # 20 new aircraft a second for 80 s of plot time
            n = 20
            t = np.full(n, 1.8e9 + k)
            pub.publish(cdr.encode_plot_array(cdr.seconds_to_ns(t), np.full(n, "TOLMACHEVO_1"),
                                              np.array([f"F{k}_{i}" for i in range(n)]), np.full(n, 5e4),
                                              np.full(n, 1.0)))
            spin(0.01)
        wait_for(lambda: int(seen.get("closed.evicted", 0)) > 0 and int(seen.get("open", 99)) <= 50, 30, spin,
                 "evictions on /diagnostics", [est])
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        est.stop()


def test_accuracy_server_refuses_a_p_of_the_wrong_type():
    proc = subprocess.run([str(BIN / "accuracy_server"), "--ros-args", "--params-file", str(CONFIG),
                           "-p", "resolution:=abc", "-p", "cache_dir:=''"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "-p resolution:=abc not applied" in proc.stderr + proc.stdout, proc.stderr
