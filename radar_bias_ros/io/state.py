"""A small JSON state file, written atomically and checked on reading.

Layout: {"format": "radar_bias_ros.state", "version": 1, "sha256": <hex of payload JSON>, "payload": {...}}.
A file that does not parse, has the wrong format, or whose checksum does not match raises
ValueError: the caller sets it aside instead of trusting it.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

FORMAT = "radar_bias_ros.state"
VERSION = 1


def _digest(payload: dict) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, allow_nan=True).encode()).hexdigest()


class StateFile:
    """path '' or None disables it (load returns None, save does nothing)."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = Path(path).expanduser() if path else None

    def load(self) -> dict | None:
        if self.path is None or not self.path.exists():
            return None
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"unreadable: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError("not a radar_bias_ros state file")
        if doc.get("version") != VERSION:
            raise ValueError(f"state version {doc.get('version')!r}, expected {VERSION}")
        payload = doc.get("payload")
        if not isinstance(payload, dict) or doc.get("sha256") != _digest(payload):
            raise ValueError("checksum mismatch (truncated or edited)")
        return payload

    def save(self, payload: dict) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"format": FORMAT, "version": VERSION, "sha256": _digest(payload), "payload": payload}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(doc, f, allow_nan=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def set_aside(self) -> Path | None:
        """Rename a bad file out of the way (kept for inspection); returns its new path."""
        if self.path is None or not self.path.exists():
            return None
        target = self.path.with_name(f"{self.path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}")
        os.replace(self.path, target)
        return target
