"""A quiet progress line on stderr (plots/s) for long runs only: a terminal and > 2 s."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Counts items; once `delay` s have passed and the stream is a tty, rewrites one line
    '<label>: <count> (<rate>/s)' at most every `interval` s. Silent otherwise."""

    def __init__(self, label: str = "plots", stream: TextIO | None = None,
                 delay: float = 2.0, interval: float = 0.5) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.delay, self.interval = delay, interval
        self.count = 0
        self.start = time.monotonic()
        self._last = self.start
        self._shown = False
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty())

    def update(self, n: int) -> None:
        self.count += n
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.start >= self.delay and now - self._last >= self.interval:
            self._last = now
            rate = self.count / (now - self.start)
            self.stream.write(f"\r{self.label}: {self.count} ({rate:,.0f}/s)   ")
            self.stream.flush()
            self._shown = True

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
