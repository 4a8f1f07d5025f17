"""The radar-bias command and the nodes run as a user runs them: real processes, their output."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

BIN = Path(sys.prefix) / "bin"


def radar_bias(*args, timeout: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`radar-bias ARGS…` as a process (text output captured)."""
    return subprocess.run([str(BIN / "radar-bias"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def simulated_bag(out: Path, config: Path, duration: float, targets: int) -> Path:
    """`radar-bias simulate` of `targets` aircraft for `duration` s into out (asserted to succeed)."""
    r = radar_bias("simulate", "--config", config, "--duration", duration, "--targets", targets, "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def assert_one_line_error(r: subprocess.CompletedProcess, says: str = "", *, stdout_too: bool = False) -> None:
    """Exit 2 and one line of error (< 300 characters, no traceback) containing `says`;
    stdout_too: stdout counts as well (nothing else may be printed there)."""
    out = r.stdout + r.stderr if stdout_too else r.stderr
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and len(lines[0]) < 300 and "Traceback" not in out, out[-2000:]
    assert says in lines[0], lines[0]


def run_node(exe: str, *ros_args: str, seconds: float, until: str | None = None) -> tuple[int | None, str]:
    """Run a node executable until it exits, at most `seconds`, or with `until` until its output
    shows that text (then Ctrl-C); (exit code, or None if it was still running; its output,
    stderr included, unbuffered). Waits end on the event: a loaded machine starts nodes slowly."""
    proc = subprocess.Popen([str(BIN / exe), "--ros-args", *ros_args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "RCUTILS_LOGGING_BUFFERED_STREAM": "0"})
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    deadline = time.monotonic() + seconds
    while proc.poll() is None and time.monotonic() < deadline and not (until and until in "".join(lines)):
        time.sleep(0.05)
    code = proc.poll()
    if code is None:
        proc.send_signal(2)
        proc.wait(timeout=30)
    reader.join(timeout=10)
    return code, "".join(lines)


def tree(path: Path) -> dict:
    """Every entry under path with its bytes (files) or None (directories): compared before and
    after, nothing moved or changed."""
    return {str(p.relative_to(path)): (p.read_bytes() if p.is_file() else None) for p in sorted(path.rglob("*"))}
