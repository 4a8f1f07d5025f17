"""The plots of the segmenter's open runs, in growing column arrays (core.segmenter)."""

from __future__ import annotations

import numpy as np

from .plots import PlotBatch


class _RunStore:
    """The plots of all open runs in growing column arrays, each tagged with its run id.

    A run's plots are appended in time order; take() removes closed runs and returns their plots.
    """

    def __init__(self, capacity: int = 4096) -> None:
        self.size = 0
        self.cols = {"time": np.empty(capacity), "radar": np.empty(capacity, np.int64),
                     "range": np.empty(capacity), "azimuth": np.empty(capacity),
                     "run": np.empty(capacity, np.int64)}

    def append(self, p: PlotBatch, run: np.ndarray) -> None:
        n = len(p)
        if self.size + n > len(self.cols["run"]):
            cap = max(2 * len(self.cols["run"]), self.size + n)
            for name, col in self.cols.items():
                grown = np.empty(cap, dtype=col.dtype)
                grown[:self.size] = col[:self.size]
                self.cols[name] = grown
        a, b = self.size, self.size + n
        c = self.cols
        c["time"][a:b], c["radar"][a:b], c["range"][a:b], c["azimuth"][a:b] = p.time, p.radar, p.range, p.azimuth
        c["run"][a:b] = run
        self.size = b

    def take(self, runs: list[int]) -> tuple[dict, np.ndarray]:
        """Remove the plots of runs (ids) from the store; returns their columns, run after run in
        the order given (each in time order), and the run bounds (len(runs) + 1,)."""
        ids = np.asarray(runs, dtype=np.int64)
        live = self.cols["run"][:self.size]
        lo = min(int(live.min()), int(ids.min()))
        where = np.full(max(int(live.max()), int(ids.max())) - lo + 1, -1, dtype=np.int64)
        where[ids - lo] = np.arange(ids.size)
        pos = where[live - lo]
        taken = pos >= 0
        sel = np.flatnonzero(taken)
        order = sel[np.argsort(pos[sel], kind="stable")]
        out = {name: col[:self.size][order] for name, col in self.cols.items() if name != "run"}
        bounds = np.concatenate(([0], np.cumsum(np.bincount(pos[sel], minlength=ids.size))))
        rest = ~taken
        n = int(rest.sum())
        for col in self.cols.values():
            col[:n] = col[:self.size][rest]
        self.size = n
        return out, bounds
