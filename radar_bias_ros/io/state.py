"""A small JSON state file, written atomically and checked on reading.

Layout: {"format": "radar_bias_ros.state", "version": 1, "sha256": <hex of payload JSON>, "payload": {...}}.
A file of ours that does not parse or whose checksum does not match raises CorruptState: the
caller sets it aside instead of trusting it. Any other path (a directory, a device, the config
file, any file that does not begin as ours do) raises NotAStateFile: the caller refuses to start
and never moves it (it is the user's, not ours).
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from pathlib import Path

FORMAT = "radar_bias_ros.state"
VERSION = 1
# Every file save() writes begins with these bytes (json.dump keeps insertion order): a file
# that does not is not ours, whatever its name.
SIGNATURE = b'{"format": "radar_bias_ros.state"'
MAX_BYTES = 1 << 30  # a state file larger than this is not one we wrote [bytes]


class CorruptState(ValueError):
    """A state file of ours that cannot be trusted (truncated, edited, unreadable)."""


class NotAStateFile(ValueError):
    """The path exists but is not a state file of ours: refuse it, never touch it."""


def _digest(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, allow_nan=True).encode()).hexdigest()


class StateFile:
    """path '' or None disables it (load returns None, save does nothing)."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = Path(path).expanduser() if path else None

    def load(self) -> dict | None:
        if self.path is None or not os.path.lexists(self.path):
            return None
        self.check_ours()
        try:
            doc = json.loads(self.path.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CorruptState(f"unreadable: {str(exc)[:100]}") from None
        except RecursionError:
            raise CorruptState("unreadable: nested too deeply") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise CorruptState("not a radar_bias_ros state file")
        if doc.get("version") != VERSION:
            raise CorruptState(f"state version {str(doc.get('version'))[:20]!r}, expected {VERSION}")
        payload = doc.get("payload")
        try:
            good = isinstance(payload, dict) and doc.get("sha256") == _digest(payload)
        except (RecursionError, ValueError, TypeError):
            good = False
        if not good:
            raise CorruptState("checksum mismatch (truncated or edited)")
        return payload

    def check_ours(self) -> None:
        """NotAStateFile unless the path is a regular file (not a link) that begins as ours do."""
        st = os.lstat(self.path)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a symbolic link" \
                if stat.S_ISLNK(st.st_mode) else "not a regular file"
            raise NotAStateFile(f"state_file {self.path} is {kind}, not a state file; "
                                "give a file path of its own")
        if st.st_size > MAX_BYTES:
            raise NotAStateFile(f"state_file {self.path} is larger than any state file "
                                f"({st.st_size} bytes); not touching it")
        try:
            with open(self.path, "rb") as f:
                head = f.read(len(SIGNATURE))
        except OSError as exc:
            raise NotAStateFile(f"state_file {self.path}: cannot read ({exc.strerror})") from None
        if head != SIGNATURE:
            raise NotAStateFile(f"state_file {self.path} exists but is not a radar_bias_ros state file; "
                                "not touching it (give a file path of its own)")

    def save(self, payload: dict) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if os.path.lexists(self.path):
            try:
                self.check_ours()  # a path that became someone else's meanwhile is not replaced
            except NotAStateFile as exc:
                raise OSError(str(exc)) from None
        doc = {"format": FORMAT, "version": VERSION, "sha256": _digest(payload), "payload": payload}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(doc, f, allow_nan=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def set_aside(self) -> Path | None:
        """Rename a bad state file of ours out of the way (kept for inspection); its new path.
        Refuses (NotAStateFile) anything that is not recognisably ours."""
        if self.path is None or not os.path.lexists(self.path):
            return None
        self.check_ours()
        target = self.path.with_name(f"{self.path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}")
        os.replace(self.path, target)
        return target
