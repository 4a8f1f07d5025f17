"""Test session set-up: every DDS participant of this run stays on loopback, in a domain of its own."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"

# Child node processes inherit these: no discovery traffic leaves the machine, and the tests
# never talk to a user's running nodes (nor inject bad plots into them): a domain of their own,
# whatever the shell exported (RADAR_BIAS_TEST_DOMAIN pins one if needed).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _domain_id() -> int:
    """This process's ROS domain: under pytest-xdist, worker gwN gets base + N (the workers' node
    tests never discover each other), the base drawn per run (other runs on the machine use other
    domains); Fast DDS takes ids 0–232 (ports 7400 + 250·id)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index, count = int(worker.removeprefix("gw") or 0), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", 1))
    if os.environ.get("RADAR_BIAS_TEST_DOMAIN"):
        return int(os.environ["RADAR_BIAS_TEST_DOMAIN"]) + index
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    draw = int(run, 16) if run else os.getpid()
    slots = max(1, 112 // count)
    return 120 + ((draw % slots) * count + index) % 113


os.environ["ROS_DOMAIN_ID"] = str(_domain_id())


@pytest.fixture(scope="session")
def shared_data() -> Path:
    path = SHARED / "data"
    if not path.is_dir():
        pytest.skip(f"{path} not present")
    return path


@pytest.fixture(scope="session")
def novosibirsk_config() -> Path:
    return ROOT / "config" / "novosibirsk.yaml"


def ros_available() -> bool:
    try:
        import rclpy  # noqa: F401
        import radar_bias_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


requires_ros = pytest.mark.skipif(not ros_available() and os.environ.get("CI") != "true",
                                  reason="rclpy / radar_bias_msgs not installed (run `make test`)")


# Tests whose exact counts depend on a node keeping pace with a paced publisher: under
# `make test` they run after the parallel part, alone (4 workers on 2 cores starve them; the
# ASTERIX bridge's UDP test feeds a real socket at 1 kHz). A file name takes all its tests,
# FILE::TEST one test (with all its parameters): the bridge's refusals and its file replay
# (reliable, 63 plots, no pace) run in the parallel part, as test_asterix_bridge_cat021.py's do.
SERIAL = ("test_bad_input_node.py", "test_replay_record.py", "test_asterix_bridge.py::test_udp_feed_reaches_the_estimator")


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "serial: run outside the parallel part of `make test` (timing-sensitive)")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if item.path.name in SERIAL or f"{item.path.name}::{item.originalname}" in SERIAL:
            item.add_marker(pytest.mark.serial)
