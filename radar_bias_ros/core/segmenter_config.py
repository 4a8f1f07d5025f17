"""Parameters of the straight-segment detector and the segments it accepts (core.segmenter)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gls import SegmentInformation


@dataclass
class SegmenterConfig:
    """Parameters of the straight-segment detector (defaults suit en-route traffic, σφ ≈ 0.08°).

    epsilon: largest relative range change |r − r_start|/r_start within a segment (paper's ε).
    delta: largest change of the direction e1/e2 (= of azimuth) within a segment [rad] (paper's δ).
    max_gap: a silence this long [s] (no plot of the aircraft from any radar) ends a segment.
    max_duration: longest segment [s].
    min_plots_per_radar, min_radars: a segment counts when min_radars radars each have at least
        min_plots_per_radar plots in it.
    min_duration: a segment counts only when it lasts at least this long [s]; pieces left
        between manoeuvre cuts inside turns are short, straight legs are long.
    significance: false-alarm probability of the χ² test of a segment's straight-line fit.
    manoeuvre_window, window_significance: the χ² increment of the last manoeuvre_window [s] of
        plots is tested at window_significance on every new plot; a failing window ends the
        segment before it (a turn's onset is not taken as straight), and a failing leading
        window is trimmed off (a turn's end).
    outlier_gate: false-alarm probability of the gate on a single plot's χ² increment (2 dof);
        a plot failing it is a gross error when the plots after it fit without it.
    outlier_lookahead: how many following plots must fit for a failing plot to be an outlier.
    reorder_window: plots are held this long [s] behind the newest plot seen, so interleaved
        batches of different radars are put in time order; later arrivals are out of order.
    release_step: held plots are processed in steps of this length [s] (fixed time grid).
    max_aircraft: most aircraft followed at once (memory bound): a new aircraft beyond it evicts
        the one heard longest ago (its run closes, reason "evicted"); when one step brings more
        new aircraft than that, the plots of the excess are rejected ("aircraft_limit").
    reference_bias: (M,) λ_ref [rad] the plots are de-rotated by (None: 0), or the full θ_ref (P,)
        of the bias model (model.BiasModel order); add() may update it.
    """

    epsilon: float = 0.3
    delta: float = 0.3
    max_gap: float = 30.0
    max_duration: float = 300.0
    min_plots_per_radar: int = 5
    min_radars: int = 2
    min_duration: float = 30.0
    significance: float = 0.01
    manoeuvre_window: float = 12.0
    window_significance: float = 1e-3
    outlier_gate: float = 1e-4
    outlier_lookahead: int = 3
    reorder_window: float = 15.0
    release_step: float = 5.0
    max_aircraft: int = 10000
    reference_bias: np.ndarray | None = None

    def __post_init__(self) -> None:
        positive = ("epsilon", "delta", "max_gap", "max_duration", "release_step")
        for name in positive:
            if not (float(getattr(self, name)) > 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"segmenter {name} must be a positive number, got {getattr(self, name)}")
        for name in ("reorder_window", "min_duration"):
            if not (float(getattr(self, name)) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"segmenter {name} must be >= 0, got {getattr(self, name)}")
        if not (float(self.manoeuvre_window) > 0 and np.isfinite(self.manoeuvre_window)):
            raise ValueError(f"segmenter manoeuvre_window must be a positive number, got {self.manoeuvre_window}")
        for name in ("significance", "window_significance", "outlier_gate"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"segmenter {name} must be in (0, 1), got {getattr(self, name)}")
        if not 1 <= self.max_aircraft <= 10_000_000:
            raise ValueError(f"segmenter max_aircraft must be in [1, 1e7], got {self.max_aircraft}")
        if self.min_plots_per_radar < 1 or self.min_radars < 1 or self.outlier_lookahead < 1:
            raise ValueError("segmenter min_plots_per_radar, min_radars, outlier_lookahead must be >= 1")


@dataclass
class ClosedSegment:
    """An accepted straight segment of one aircraft: its bias information and why it closed.

    source: with more kinds than λ, its plots as measured (time, radar, range, azimuth columns),
    so that it can be rebuilt about another reference (Segmenter.rebuild), and reference: the
    θ_ref (P,) it was built about; None for λ only.
    """

    target_id: str
    information: SegmentInformation
    reason: str
    source: dict | None = None
    reference: np.ndarray | None = None
