"""The radar-bias command and the nodes run as a user runs them: real processes, their output."""

from __future__ import annotations

import os
import subprocess
import sys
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


def run_node(exe: str, *ros_args: str, seconds: float) -> tuple[int | None, str]:
    """Run a node executable for `seconds` (then Ctrl-C); (exit code, or None if it was still
    running; its output, stderr included, unbuffered)."""
    proc = subprocess.Popen([str(BIN / exe), "--ros-args", *ros_args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "RCUTILS_LOGGING_BUFFERED_STREAM": "0"})
    try:
        out, _ = proc.communicate(timeout=seconds)
        return proc.returncode, out
    except subprocess.TimeoutExpired:
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=20)
        return None, out


def tree(path: Path) -> dict:
    """Every entry under path with its bytes (files) or None (directories): compared before and
    after, nothing moved or changed."""
    return {str(p.relative_to(path)): (p.read_bytes() if p.is_file() else None) for p in sorted(path.rglob("*"))}
