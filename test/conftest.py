"""Test session set-up: every DDS participant of this run stays on loopback, in a domain of its own."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"

# Child node processes inherit these: no discovery traffic leaves the machine, and parallel runs
# (or a developer's live demo) in other domains never cross-talk with the tests.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))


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
