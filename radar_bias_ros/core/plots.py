"""Plots as a structure of arrays: the one currency between messages, logs and the core."""

from __future__ import annotations

import math
from collections import Counter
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


class TimeJumpGuard:
    """Plots stamped more than max_time_jump [s] ahead of the newest (lead [s]) are rejected,
    counted as time_jump, until more than jump_confirm of them in a row show that the feed's clock
    really moved on (a restart, a later log): then they are taken. One per consumer (OnlineEstimator,
    merge.EventTimeMerge); run: the plots rejected in a row."""

    def __init__(self) -> None:
        self.run = 0

    def __call__(self, plots: PlotBatch, lead: float, max_time_jump: float, jump_confirm: int,
                 rejected: Counter) -> PlotBatch:
        if lead == -math.inf or not len(plots):
            return plots
        ahead = plots.time > lead + max_time_jump
        if not ahead.any():
            self.run = 0
            return plots
        self.run += int(ahead.sum())
        if self.run > jump_confirm:
            self.run = 0
            return plots
        rejected["time_jump"] += int(ahead.sum())
        return plots[~ahead]
