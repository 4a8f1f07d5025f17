"""asterix_bridge with CAT021 and CAT048 interleaved on loopback UDP: every CAT048 plot and
every CAT021 report published or counted by reason; corrupt CAT021 datagrams never crash it."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from conftest import requires_ros
from launch_utils import NodeProcess, wait_for
from test_asterix_bridge import CONFIG, PCAP, Probe, expected_plots, free_port, stop_all

from radar_bias_ros.io import asterix as ax
from radar_bias_ros.io import cat021 as c21

pytestmark = requires_ros
REPORTS_PER_BLOCK = 7


def cat021_datagrams(rng, shared: Path):
    """(good datagrams, their report count, corrupt datagrams, datagrams of rejected reports)."""
    good = []
    for i in range(30):
        n = REPORTS_PER_BLOCK
        good.append(c21.encode_block("2", 0, 1, rng.integers(0, 1 << 24, n), 44.5 + rng.normal(size=n),
                                     16.0 + rng.normal(size=n), 27356.0 + i + rng.uniform(0, 1, n), np.full(n, 9)))
    real = (shared / "asterix" / "cat21_re.ast").read_bytes()  # two NUCp-0 reports: rejected
    block = good[0]
    corrupt = [b"\x15", b"\x15\x00\x03", block[:-5], b"\x15\x00\x08\xff\xff\xff\xff\xff",
               bytes([21, 0, 12]) + bytes(rng.integers(0, 256, 9).astype(np.uint8)),
               block[:3] + b"\x01\x01\x01\x01\x01\x01\x01\x80" + block[11:]]  # FSPEC into spare FRNs
    return good, 30 * REPORTS_PER_BLOCK, corrupt, [real]


def test_udp_cat021_and_cat048_interleaved(shared_data, request):
    import socket

    from radar_bias_msgs.msg import ReferencePlotArray
    from radar_bias_ros.nodes.common import PLOT_QOS

    probe = Probe(f"/{request.node.name}")
    references: list = []
    probe.node.create_subscription(ReferencePlotArray, "adsb/plots", lambda m: references.extend(m.plots), PLOT_QOS)
    _, expect = expected_plots()
    rng = np.random.default_rng(8)
    good, n_good, corrupt, rejected = cat021_datagrams(rng, shared_data)
    port = free_port()
    bridge = NodeProcess("asterix_bridge", [CONFIG], remaps={"__ns": probe.node.get_namespace()}, params={
        "source": "udp", "address": "127.0.0.1", "port": port, "date": "2016-05-05", "diagnostics_period": 0.2,
        "reference_ids": ["ADSB"], "reference_topics": ["adsb/plots"]})
    try:
        wait_for(lambda: probe.value("asterix_bridge: feed", "datagrams") == 0
                 and probe.node.count_publishers(f"{probe.node.get_namespace()}/adsb/plots") >= 1,
                 30.0, probe.spin, "bridge up", [bridge])
        time.sleep(0.5)
        datagrams = [d.payload for d in ax.read_recording(PCAP)]
        stream = []
        for i, d in enumerate(datagrams):
            stream.append(d)
            if i % 3 == 0 and good:
                g = good.pop()
                stream.append(d + g if i % 2 else g)  # some CAT021 blocks share a datagram with CAT048
            if i % 15 == 0 and corrupt:
                stream.append(corrupt.pop())
        stream += good + corrupt + rejected
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for payload in stream:
                tx.sendto(payload, ("127.0.0.1", port))
                time.sleep(0.001)
        wait_for(lambda: len(references) >= n_good and len(probe.plots) >= len(expect)
                 and probe.value("asterix_bridge: feed", "cat021_records", 0) >= n_good + 2,
                 20.0, probe.spin, "references, plots and counts", [bridge])
        time.sleep(0.5)
        probe.spin(0.3)
        status = probe.status["asterix_bridge: feed"]
        assert len(references) == n_good == int(status["references"])
        assert len(probe.plots) == len(expect) == int(status["plots"])
        assert all(r.source_id == "ADSB" and 10.0 < r.sigma < 15.0 for r in references)
        assert int(status["skipped.cat021.no_accuracy"]) == 2
        per_record = sum(int(v) for k, v in status.items()
                         if k.startswith("skipped.cat021.") and k != "skipped.cat021.cat021_corrupt_block")
        assert int(status["cat021_records"]) == int(status["references"]) + per_record
        assert int(status["skipped.cat021.cat021_corrupt_block"]) >= 3
        assert int(status["skipped.malformed_datagram"]) >= 1  # b"\x15": not a whole ASTERIX block
        assert int(status["datagrams"]) == len(stream)
        time.sleep(0.5)
        assert bridge.alive()
    finally:
        stop_all([bridge])
        probe.close()


def test_file_replay_with_cat021(shared_data, tmp_path, request):
    """A raw recording of CAT048 and CAT021 replayed at once: every report of the file published."""
    from radar_bias_msgs.msg import ReferencePlotArray
    from radar_bias_ros.nodes.common import PLOT_QOS
    from test_asterix_bridge import asterix

    rng = np.random.default_rng(1)
    good, n_good, _, rejected = cat021_datagrams(rng, shared_data)
    blocks48 = ax.split_blocks(Path(asterix.get_sample_file("cat048.raw")).read_bytes())
    path = tmp_path / "mixed.ast"
    path.write_bytes(b"".join(blocks48[:5] + good + rejected + blocks48[5:]))
    probe = Probe(f"/{request.node.name}")
    references: list = []
    probe.node.create_subscription(ReferencePlotArray, "adsb/plots", lambda m: references.extend(m.plots), PLOT_QOS)
    bridge = NodeProcess("asterix_bridge", [CONFIG], remaps={"__ns": probe.node.get_namespace()}, params={
        "source": "file", "file_path": str(path), "date": "2016-05-05", "replay_rate": 0.0,
        "diagnostics_period": 0.2, "wait_for_subscribers": 1, "reference_ids": ["ADSB"],
        "reference_topics": ["adsb/plots"]})
    try:
        wait_for(lambda: len(references) >= n_good and probe.value("asterix_bridge: feed", "cat021_records", 0)
                 >= n_good + 2, 30.0, probe.spin, "replayed references", [bridge])
        status = probe.status["asterix_bridge: feed"]
        assert len(references) == n_good == int(status["references"])
        assert int(status["skipped.cat021.no_accuracy"]) == 2 and bridge.alive()
    finally:
        stop_all([bridge])
        probe.close()
