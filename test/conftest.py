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


# Tests whose exact counts depend on a node (or the recorder: test_record_failure.py) keeping
# pace with a paced publisher: under `make test` they run after the parallel part, alone (4
# workers on 2 cores starve them; the
# ASTERIX bridge's UDP test feeds a real socket at 1 kHz). A file name takes all its tests,
# FILE::TEST one test (with all its parameters): the bridge's refusals and its file replay
# (reliable, 63 plots, no pace) run in the parallel part, as test_asterix_bridge_cat021.py's do.
SERIAL = ("test_bad_input_node.py", "test_replay_record.py", "test_record_failure.py",
          "test_asterix_bridge.py::test_udp_feed_reaches_the_estimator")


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "serial: run outside the parallel part of `make test` (timing-sensitive)")


# Files whose tests are long (node runs, whole-bag estimates, many processes), with their summed
# test time [s] in one measured run of the parallel part (4 workers, machine loaded: relative only).
SLOW_FILES = {"test_live_merge.py": 265, "test_fuzz.py": 257, "test_estimate_jobs.py": 205,
              "test_referenced.py": 150, "test_estimator_node.py": 112, "test_replay_adsb.py": 109,
              "test_referenced_output.py": 108, "test_demo.py": 69}


def _slow_files_first(items: list, workers: int) -> list:
    """The collection reordered so that each xdist worker starts with a share of SLOW_FILES.

    --dist worksteal hands worker k the k-th of `workers` contiguous blocks of the collection and
    later moves tests from the end of the longest queue: a long test collected late started last
    and bounded the wall time (test_live_merge.py ended each measured run). Here the slow files
    (whole, so that module fixtures are built once) are dealt to the blocks heaviest first, each
    block's share at its start; the rest keeps its order. Deterministic: every worker collects the
    same order, as xdist requires."""
    by_file: dict[str, list] = {}
    for item in items:
        if item.path.name in SLOW_FILES:
            by_file.setdefault(item.path.name, []).append(item)
    if not by_file:
        return items
    share = [[] for _ in range(workers)]
    load = [0.0] * workers
    for name in sorted(by_file, key=lambda n: -SLOW_FILES[n]):
        k = load.index(min(load))
        share[k] += by_file[name]
        load[k] += SLOW_FILES[name]
    rest = [item for item in items if item.path.name not in by_file]
    out, left = [], len(items)
    for k in range(workers):  # block sizes as worksteal cuts them: pending // workers left
        size = left // (workers - k)
        fill = max(size - len(share[k]), 0)
        out += share[k] + rest[:fill]
        rest = rest[fill:]
        left -= size
    return out + rest


@pytest.hookimpl(hookwrapper=True)
def pytest_collection_modifyitems(config, items):
    """Serial marks before -m deselects; the order after, on the tests that will run."""
    for item in items:
        if item.path.name in SERIAL or f"{item.path.name}::{item.originalname}" in SERIAL:
            item.add_marker(pytest.mark.serial)
    yield
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", 1))
    if workers > 1:
        items[:] = _slow_files_first(items, workers)


@pytest.fixture(autouse=True)
def _kernel_calls_all_compiled_ahead():
    """Every kernel call of an in-process test is taken by the ahead-of-time module when it is
    built: a call its argument checks refuse goes to numba's JIT (correct, but ≈ 100 MB and a
    compile stall more), so a wrapper passing another dtype or layout is a bug caught here."""
    from radar_bias_ros.core import kernel_aot

    def refused() -> dict:
        seen = dict(kernel_aot.FALLBACKS)
        kernel_aot.FALLBACKS.clear()  # blamed once
        return seen

    # module- and session-scoped fixtures are set up before this one: their calls count here
    assert not (seen := refused()), f"kernel calls refused by the ahead-of-time checks in a fixture: {seen}"
    yield
    assert not (seen := refused()), f"kernel calls refused by the ahead-of-time checks: {seen}"
