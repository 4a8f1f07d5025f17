"""asterix_bridge as a process: the decoder's real recording over loopback UDP to the bridge, and on to
the estimator; corrupt datagrams counted on /diagnostics; file replay; a stopped feed leaves it waiting."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import requires_ros
from launch_utils import NodeProcess, wait_for

asterix = pytest.importorskip("asterix")

from radar_bias_ros.io import asterix as ax  # noqa: E402
from radar_bias_ros.io.config import load_config  # noqa: E402

pytestmark = requires_ros
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "asterix_sample.yaml"
PCAP = asterix.get_sample_file("cat_034_048.pcap")
CORRUPT = [b"", b"\x30", b"\x30\x00\x02", b"\x40\x20\xa0\x22\x00\x10", b"\x30\xff\xff" + bytes(20)]


class Probe:
    """A node in this process that collects plots and diagnostics."""

    def __init__(self, namespace: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from radar_bias_msgs.msg import RadarPlotArray
        from radar_bias_ros.nodes.common import PLOT_QOS

        rclpy.init()
        self.node = rclpy.create_node("asterix_probe", namespace=namespace)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.plots: list = []
        self.status: dict[str, dict] = {}
        self.node.create_subscription(RadarPlotArray, "radar_plots", lambda m: self.plots.extend(m.plots), PLOT_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_diagnostics(self, msg) -> None:
        for s in msg.status:
            self.status[s.name] = {"level": s.level, "message": s.message, **{kv.key: kv.value for kv in s.values}}

    def spin(self, t: float) -> None:
        self.executor.spin_once(timeout_sec=t)

    def value(self, status: str, key: str, default: int = -1) -> int:
        return int(self.status.get(status, {}).get(key, default))

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def probe(request):
    p = Probe(f"/{request.node.name.replace('[', '_').replace(']', '')}")
    yield p
    p.close()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def expected_plots():
    cfg = load_config(CONFIG)
    pipe = ax.AsterixToPlots(cfg.network, ax.geometry_from_config(cfg), cfg.sources)
    return cfg, pipe.process_all(ax.read_recording(PCAP))


def stop_all(procs: list[NodeProcess]) -> None:
    for p in procs:
        assert p.stop() == 0, p.output()[-2000:]


def test_udp_feed_reaches_the_estimator(probe):
    cfg, expect = expected_plots()
    port = free_port()
    ns = {"__ns": probe.node.get_namespace()}
    bridge = NodeProcess("asterix_bridge", [CONFIG], remaps=ns, params={
        "source": "udp", "address": "127.0.0.1", "port": port, "date": "2016-05-05", "diagnostics_period": 0.2})
    estimator = NodeProcess("bias_estimator", [CONFIG], remaps=ns)
    procs = [bridge, estimator]
    try:
        wait_for(lambda: probe.node.count_subscribers(f"{probe.node.get_namespace()}/radar_plots") >= 2
                 and probe.value("asterix_bridge: feed", "datagrams") == 0, 30.0, probe.spin,
                 "bridge and estimator up", procs)
        time.sleep(0.5)  # let the bridge's publisher match both subscriptions
        datagrams = list(ax.read_recording(PCAP))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i, d in enumerate(datagrams):
                tx.sendto(d.payload, ("127.0.0.1", port))
                if i % 20 == 0:
                    tx.sendto(CORRUPT[(i // 20) % len(CORRUPT)], ("127.0.0.1", port))
                time.sleep(0.001)
        sent_corrupt = len(range(0, len(datagrams), 20))
        # every plot accounted for: accepted, rejected, or held by the event-time merge (the
        # newest seconds of plot time wait for the radars still reporting; a live node never flushes)
        def accounted() -> int:
            seen = probe.status.get("bias_estimator: plots", {})
            return (int(seen.get("accepted", 0)) + sum(int(v) for k, v in seen.items() if k.startswith("rejected."))
                    + int(probe.status.get("bias_estimator: input", {}).get("held_plots", 0)))

        wait_for(lambda: len(probe.plots) >= len(expect) and accounted() >= len(expect),
                 60.0, probe.spin, "plots at the probe and the estimator", procs)
        assert len(probe.plots) == len(expect) == 63
        assert accounted() == 63
        got = sorted((p.radar_id, p.target_id, p.header.stamp.sec + p.header.stamp.nanosec * 1e-9, p.range, p.azimuth)
                     for p in probe.plots)
        ids = np.asarray(cfg.network.radar_ids)[expect.radar]
        want = sorted(zip(ids, expect.target, expect.time, expect.range, expect.azimuth))
        for g, w in zip(got, want):
            assert g[:2] == w[:2] and g[2] == pytest.approx(w[2], abs=1e-6)
            assert g[3] == pytest.approx(w[3], abs=1e-6) and g[4] == pytest.approx(w[4], abs=1e-12)
        # corrupt datagrams are counted, and a stopped feed leaves the bridge waiting
        # the plots are all in before the bridge has read the burst's last datagrams (duplicates):
        # under load it is still draining them, so the counts are awaited, then checked exactly
        wait_for(lambda: probe.value("asterix_bridge: feed", "skipped.malformed_datagram", 0) >= sent_corrupt - 1
                 and probe.value("asterix_bridge: feed", "datagrams", 0) >= len(datagrams) + sent_corrupt,
                 10.0, probe.spin, "every datagram counted", procs)
        status = probe.status["asterix_bridge: feed"]
        n_empty = sum(1 for i in range(0, len(datagrams), 20) if CORRUPT[(i // 20) % len(CORRUPT)] == b"")
        assert int(status["skipped.malformed_datagram"]) == sent_corrupt  # the empty datagram counts too
        assert int(status["datagrams"]) == len(datagrams) + sent_corrupt and n_empty >= 1
        assert int(status["plots"]) == 63 and int(status["skipped.duplicate"]) == 64
        assert int(status["plots.R12"]) == 19
        time.sleep(1.0)
        assert bridge.alive() and estimator.alive()
    finally:
        stop_all(procs)


def test_file_replay_then_waits(probe):
    _, expect = expected_plots()
    bridge = NodeProcess("asterix_bridge", [CONFIG], remaps={"__ns": probe.node.get_namespace()}, params={
        "source": "file", "file_path": PCAP, "replay_rate": 0.0, "diagnostics_period": 0.2,
        "wait_for_subscribers": 1})
    try:
        wait_for(lambda: len(probe.plots) >= len(expect), 30.0, probe.spin, "replayed plots", [bridge])
        wait_for(lambda: probe.value("asterix_bridge: feed", "plots") == len(expect), 10.0, probe.spin,
                 "diagnostics", [bridge])
        assert len(probe.plots) == 63
        assert sorted(p.target_id for p in probe.plots) == sorted(expect.target.tolist())
        time.sleep(1.0)
        assert bridge.alive()
    finally:
        stop_all([bridge])


@pytest.mark.parametrize("params, text", [
    ({"source": "serial"}, "source must be"),
    ({"source": "file", "file_path": "/nonexistent.pcap"}, "nonexistent"),
    ({"source": "file", "file_path": asterix.get_sample_file("cat048.raw")}, "set date"),
])
def test_bad_parameters_fail_with_one_line(params, text):
    proc = NodeProcess("asterix_bridge", [CONFIG], params=params)
    try:
        proc.proc.wait(30)
    finally:
        proc.kill()
    assert proc.proc.returncode == 2, proc.output()[-2000:]
    assert text in proc.output() and "Traceback" not in proc.output()
