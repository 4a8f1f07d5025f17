"""The offline estimation loop (OfflineLoop), used by `radar-bias estimate`, the tests and the
benches, and a thin pipeline over estimator.OnlineEstimator for plot batches.

OfflineLoop feeds inputs to an estimator in order and says when segments closed (an estimate is
due), then ends the stream (flush, or idle as a node going on running). `radar-bias estimate`
(commands/estimate.py) runs it over a log's messages into core.merge.MergedEstimator, the live
node's input path; estimate_sequence over PlotBatches into an OnlineEstimator:
batches go to an OnlineEstimator in the given order, exactly as the live node feeds it per
received RadarPlotArray (segmenter -> GLS information -> sliding window, the window dropping
segments whose end is older than window_length behind the newest plot), so both agree exactly.
Unlike the node, the pipeline does not de-rotate new segments by the running λ̂ (derotate=False):
plots are linearised about a fixed reference (reference_bias, else config.reference_bias, else 0).
Plots stamped far ahead of the newest are held back as time jumps, as in the node
(EstimatorSettings.max_time_jump, jump_confirm).

For λ ≳ 1° the small-angle model (eq. 1, r λ e2) biases λ̂; `iterations` > 1 repeats the pass
with the plots de-rotated by the previous λ̂ (the GLS is then linear in the small δλ).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import replace
from typing import Callable, Iterable, Iterator

import numpy as np

from .estimator import EstimatorSettings, OnlineEstimator, trusted_vector
from .information import BiasSolution, InformationWindow
from .model import DEFAULT_ESTIMATE, DEFAULT_TIME_BIAS_PRIOR, BiasModel
from .network import Network
from .plots import PlotBatch
from .segmenter import SegmenterConfig

UNLIMITED = 1e300  # an "infinite" window for InformationWindow (which wants a finite length) [s]
END = None  # what OfflineLoop yields when the end of the stream closed segments


class OfflineLoop:
    """The one offline loop: every input to add() in order, then end() (flush or idle; None: the
    stream stays open). Iterating run(inputs) yields each input after which segments closed (add
    returned any), and END if end() closed any: the caller then solves or writes an estimate.
    seconds: wall time spent in add() and end() [s]."""

    def __init__(self, add: Callable[[object], list], end: Callable[[], list] | None = None) -> None:
        self.add, self.end, self.seconds = add, end, 0.0

    def run(self, inputs: Iterable) -> Iterator:
        clock = time.perf_counter
        for item in inputs:
            t0 = clock()
            closed = self.add(item)
            self.seconds += clock() - t0
            if closed:
                yield item
        if self.end is not None:
            t0 = clock()
            closed = self.end()
            self.seconds += clock() - t0
            if closed:
                yield END


def _window_length(length: float) -> float:
    length = float(length)
    if not length > 0:
        raise ValueError(f"window length must be positive, got {length}")
    return UNLIMITED if math.isinf(length) else length


def _settings(config: SegmenterConfig | None, window_length: float, reference_bias, estimate=DEFAULT_ESTIMATE,
              time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> EstimatorSettings:
    """OnlineEstimator settings of one pass: fixed reference, no running de-rotation."""
    config = config or SegmenterConfig()
    if reference_bias is not None:
        config = replace(config, reference_bias=np.asarray(reference_bias, dtype=float))
    return EstimatorSettings(window_length=_window_length(window_length), segmenter=config, derotate=False,
                             estimate=estimate, time_bias_prior=time_bias_prior)


def estimate_sequence(network: Network, batches: Iterable[PlotBatch], config: SegmenterConfig | None = None,
                      window_length: float = math.inf, reference_bias=None,
                      stats: Counter | None = None, estimate=DEFAULT_ESTIMATE,
                      time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> Iterator[tuple[float, BiasSolution]]:
    """One pass: yield (time [s] of the newest plot, BiasSolution) whenever segments close.

    reference_bias (M,) [rad]: plots de-rotated by it (None: config.reference_bias); or, with more
    kinds than λ, the full θ_ref (P,) (model.BiasModel order), which the χ² tests then hold fixed.
    stats, if given, receives the Segmenter's counters at the end. estimate, time_bias_prior:
    the biases solved for and the gauge of the common time bias (EstimatorSettings).
    """
    est = OnlineEstimator(network, _settings(config, window_length, reference_bias, estimate, time_bias_prior))
    ref = est.segmenter.reference
    if ref is not None and not est.model.is_paper and reference_bias is not None \
            and np.size(reference_bias) == est.model.size:
        est.segmenter.settled = True  # a full θ reference (a previous pass): the tests fix the biases there
    for item in OfflineLoop(est.add, est.flush).run(batches):
        if item is END:
            yield (-math.inf if est.newest_time is None else est.newest_time), est.solve()
        else:
            yield est.newest_time, est.solve()
    if stats is not None:
        stats.update(est.segmenter.stats)


def estimate(network: Network, batches: Iterable[PlotBatch], config: SegmenterConfig | None = None,
             window_length: float = math.inf, iterations: int = 1,
             reference_bias=None, estimate=DEFAULT_ESTIMATE,
             time_bias_prior: float = DEFAULT_TIME_BIAS_PRIOR) -> tuple[BiasSolution, Counter]:
    """The bias estimate at the end of the batches and the Segmenter's counters (last pass).

    iterations > 1: each further pass de-rotates the plots by the previous pass's λ̂ (radars not
    observable keep their previous reference), and with more kinds than λ corrects them by the
    previous pass's trusted θ̂ (estimator.trusted_vector). batches is read once per pass (a list is kept).
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    batches = batches if iterations == 1 else list(batches)
    model = BiasModel(len(network), estimate)
    ref = None if reference_bias is None else np.asarray(reference_bias, dtype=float)
    if ref is None and config is not None and config.reference_bias is not None:
        ref = np.asarray(config.reference_bias, dtype=float)
    for _ in range(iterations):
        stats: Counter = Counter()
        solution = None
        for _, solution in estimate_sequence(network, batches, config, window_length, ref, stats, estimate,
                                             time_bias_prior):
            pass
        if solution is None:
            solution = InformationWindow(network.radar_ids, _window_length(window_length), kinds=estimate,
                                         time_bias_prior=time_bias_prior).solve()
        if model.is_paper:
            base = np.zeros(len(network)) if ref is None else ref
            ref = np.where(solution.observable, solution.azimuth_bias, base)
        else:
            base = np.zeros(model.size) if ref is None else model.expand(ref)
            theta = trusted_vector(solution, model, network)
            ref = np.where(np.isfinite(theta), theta, base)
    return solution, stats
