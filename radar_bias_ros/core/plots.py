"""Plots as a structure of arrays: the one currency between messages, logs and the core."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PlotBatch:
    """N radar plots.

    time: (N,) measurement time [s] (stamp as float seconds);
    radar: (N,) int64 radar index k into the Network;
    target: (N,) str target_id (numpy unicode or object array);
    range: (N,) measured range in plane Π [m];
    azimuth: (N,) measured azimuth [rad], clockwise from north.
    """

    time: np.ndarray
    radar: np.ndarray
    target: np.ndarray
    range: np.ndarray
    azimuth: np.ndarray

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def __getitem__(self, sel) -> "PlotBatch":
        return PlotBatch(self.time[sel], self.radar[sel], self.target[sel], self.range[sel], self.azimuth[sel])

    @staticmethod
    def empty() -> "PlotBatch":
        return PlotBatch(np.empty(0), np.empty(0, np.int64), np.empty(0, dtype=object), np.empty(0), np.empty(0))

    @staticmethod
    def concatenate(batches: "list[PlotBatch]") -> "PlotBatch":
        if not batches:
            return PlotBatch.empty()
        return PlotBatch(*(np.concatenate([getattr(b, f) for b in batches])
                           for f in ("time", "radar", "target", "range", "azimuth")))
