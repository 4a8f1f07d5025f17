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
os.environ["ROS_DOMAIN_ID"] = os.environ.get("RADAR_BIAS_TEST_DOMAIN", str(120 + os.getpid() % 100))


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
