"""The plots of the segmenter's open runs, in growing column arrays (core.segmenter)."""

from __future__ import annotations

import numpy as np

from . import kernels
from .plots import PlotBatch

FLOATS = ("time", "range", "azimuth")  # rows of _RunStore.floats; ints holds run id and radar


class _RunStore:
    """The plots of all open runs in growing column arrays, each tagged with its run id.

    A run's plots are appended in time order; take() removes closed runs and returns their plots.
    Columns are rows of two arrays (floats: FLOATS; ints: run id, radar), so that one pass
    (kernels.take_runs) moves every column of a plot.
    """

    def __init__(self, capacity: int = 4096) -> None:
        self.size = 0
        self.floats = np.empty((len(FLOATS), capacity))
        self.ints = np.empty((2, capacity), np.int64)

    def append(self, p: PlotBatch, run: np.ndarray) -> None:
        n = len(p)
        if self.size + n > self.floats.shape[1]:
            cap = max(2 * self.floats.shape[1], self.size + n)
            for name in ("floats", "ints"):
                old = getattr(self, name)
                grown = np.empty((old.shape[0], cap), dtype=old.dtype)
                grown[:, :self.size] = old[:, :self.size]
                setattr(self, name, grown)
        a, b = self.size, self.size + n
        self.floats[0, a:b], self.floats[1, a:b], self.floats[2, a:b] = p.time, p.range, p.azimuth
        self.ints[0, a:b], self.ints[1, a:b] = run, p.radar
        self.size = b

    def take(self, runs: list[int]) -> tuple[dict, np.ndarray]:
        """Remove the plots of runs (ids) from the store; returns their columns, run after run in
        the order given (each in time order), and the run bounds (len(runs) + 1,)."""
        if kernels.ENABLED:
            f, i, bounds, self.size = kernels.take_runs(self.floats, self.ints, self.size, runs)
            return {"time": f[0], "radar": i[1], "range": f[1], "azimuth": f[2]}, bounds
        ids = np.asarray(runs, dtype=np.int64)
        live = self.ints[0, :self.size]
        lo = min(int(live.min()), int(ids.min()))
        where = np.full(max(int(live.max()), int(ids.max())) - lo + 1, -1, dtype=np.int64)
        where[ids - lo] = np.arange(ids.size)
        pos = where[live - lo]
        taken = pos >= 0
        sel = np.flatnonzero(taken)
        order = sel[np.argsort(pos[sel], kind="stable")]
        f, i = self.floats[:, :self.size][:, order], self.ints[:, :self.size][:, order]
        bounds = np.concatenate(([0], np.cumsum(np.bincount(pos[sel], minlength=ids.size))))
        rest = ~taken
        n = int(rest.sum())
        self.floats[:, :n] = self.floats[:, :self.size][:, rest]
        self.ints[:, :n] = self.ints[:, :self.size][:, rest]
        self.size = n
        return {"time": f[0], "radar": i[1], "range": f[1], "azimuth": f[2]}, bounds
