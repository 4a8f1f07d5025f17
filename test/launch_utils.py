"""Launch-style test helpers: real node processes (radar_bias_ros.nodes.launch) and bounded waits."""

from __future__ import annotations

import time
from typing import Callable

from radar_bias_ros.nodes.launch import NodeProcess  # noqa: F401  (re-exported for the tests)


def wait_for(condition: Callable[[], bool], timeout: float, spin: Callable[[float], None],
             what: str = "condition", procs: list[NodeProcess] = ()) -> None:
    """Spin until condition() holds; on time-out fail with the children's logs."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        spin(0.05)
        if condition():
            return
        for p in procs:
            if not p.alive():
                raise AssertionError(f"{p.args[0]} exited ({p.proc.returncode}) while waiting for {what}:\n"
                                     + p.output()[-3000:])
    logs = "\n".join(f"--- {p.args[0]}\n{p.output()[-3000:]}" for p in procs)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}\n{logs}")
