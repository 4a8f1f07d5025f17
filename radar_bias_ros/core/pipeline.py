"""The offline estimation pipeline: Segmenter + InformationWindow fed exactly as the live node is.

Batches go to the Segmenter in the given order; every accepted segment's information enters the
window, and the window drops segments whose end is older than window_length behind the newest
plot seen. The live estimator does the same per received RadarPlotArray, so both agree exactly.

For λ ≳ 1° the small-angle model (eq. 1, r λ e2) biases λ̂; `iterations` > 1 repeats the pass
with the plots de-rotated by the previous λ̂ (the GLS is then linear in the small δλ).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace
from typing import Iterable, Iterator

import numpy as np

from .information import BiasSolution, InformationWindow
from .network import Network
from .plots import PlotBatch
from .segmenter import Segmenter, SegmenterConfig

UNLIMITED = 1e300  # an "infinite" window for InformationWindow (which wants a finite length) [s]


def _window_length(length: float) -> float:
    length = float(length)
    if not length > 0:
        raise ValueError(f"window length must be positive, got {length}")
    return UNLIMITED if math.isinf(length) else length


def estimate_sequence(network: Network, batches: Iterable[PlotBatch], config: SegmenterConfig | None = None,
                      window_length: float = math.inf, reference_bias=None,
                      stats: Counter | None = None) -> Iterator[tuple[float, BiasSolution]]:
    """One pass: yield (time [s] of the newest plot, BiasSolution) whenever segments close.

    reference_bias (M,) [rad]: plots de-rotated by it (None: config.reference_bias).
    stats, if given, receives the Segmenter's counters at the end.
    """
    config = config or SegmenterConfig()
    if reference_bias is not None:
        config = replace(config, reference_bias=np.asarray(reference_bias, dtype=float))
    seg = Segmenter(network, config)
    window = InformationWindow(network.radar_ids, _window_length(window_length))
    newest = -math.inf
    for batch in batches:
        closed = seg.add(batch)
        if len(batch):
            newest = max(newest, float(np.max(batch.time)))
        if closed:
            yield newest, _update(window, closed, newest)
    closed = seg.flush()
    if closed:
        yield newest, _update(window, closed, newest)
    if stats is not None:
        stats.update(seg.stats)


def _update(window: InformationWindow, closed, now: float) -> BiasSolution:
    for c in closed:
        window.add(c.information)
    window.expire(now)
    return window.solve()


def estimate(network: Network, batches: Iterable[PlotBatch], config: SegmenterConfig | None = None,
             window_length: float = math.inf, iterations: int = 1,
             reference_bias=None) -> tuple[BiasSolution, Counter]:
    """The bias estimate at the end of the batches and the Segmenter's counters (last pass).

    iterations > 1: each further pass de-rotates the plots by the previous pass's λ̂ (radars not
    observable keep their previous reference). batches is read once per pass (a list is kept).
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    batches = batches if iterations == 1 else list(batches)
    ref = None if reference_bias is None else np.asarray(reference_bias, dtype=float)
    if ref is None and config is not None and config.reference_bias is not None:
        ref = np.asarray(config.reference_bias, dtype=float)
    for _ in range(iterations):
        stats: Counter = Counter()
        solution = None
        for _, solution in estimate_sequence(network, batches, config, window_length, ref, stats):
            pass
        if solution is None:
            solution = InformationWindow(network.radar_ids, _window_length(window_length)).solve()
        base = np.zeros(len(network)) if ref is None else ref
        ref = np.where(solution.observable, solution.azimuth_bias, base)
    return solution, stats
