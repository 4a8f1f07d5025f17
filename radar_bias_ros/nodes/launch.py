"""Node processes: an executable of this package started with --ros-args, output kept in a log.

There is no ros2 launch here: the demo and the process-level tests start nodes with this.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

BIN = Path(sys.executable).parent
UNBUFFERED = {"RCUTILS_LOGGING_BUFFERED_STREAM": "0", "PYTHONUNBUFFERED": "1"}  # logs reach the file at once


def _die_with_parent() -> None:
    """In the child: SIGTERM when the starting process dies, so a killed test run leaves no orphan
    node behind in its DDS domain (Linux prctl PR_SET_PDEATHSIG; elsewhere a no-op)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except OSError:
        pass


class NodeProcess:
    """A node executable run as a child process; stop() ends it (SIGINT, then SIGKILL)."""

    def __init__(self, executable: str, params_files: list[Path] = (), params: dict | None = None,
                 remaps: dict | None = None, env: dict | None = None, node_name: str | None = None,
                 command: list[str] | None = None) -> None:
        """command: what runs the node instead of the installed executable (e.g. under cProfile)."""
        self.log = tempfile.NamedTemporaryFile(prefix=f"{executable}-", suffix=".log", delete=False)
        args = [*(command or [str(BIN / executable)]), "--ros-args"]
        files = [str(f) for f in params_files]
        if params:
            # `-p` is a /** rule and loses to a /**/<node> section of a parameter file; a later
            # file's section of the same name wins, so overrides go in a file of their own.
            files.append(self._overrides_file(node_name or executable, params))
        for f in files:
            args += ["--params-file", f]
        for k, v in (remaps or {}).items():
            args += ["-r", f"{k}:={v}"]
        self.args = args
        self.proc = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT,
                                     env={**os.environ, **UNBUFFERED, **(env or {})}, start_new_session=True,
                                     preexec_fn=_die_with_parent)

    def _overrides_file(self, node: str, params: dict) -> str:
        path = Path(self.log.name).with_suffix(".params.yaml")
        path.write_text(yaml.safe_dump({f"/**/{node}": {"ros__parameters": params}}))
        return str(path)

    def output(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def kill(self) -> None:
        self.stop(signal.SIGKILL)

    def __del__(self) -> None:
        # the log and override files are for a failing run to show; they go with the object
        if getattr(self, "proc", None) is not None and self.proc.poll() is not None:
            for path in (Path(self.log.name), Path(self.log.name).with_suffix(".params.yaml")):
                path.unlink(missing_ok=True)
