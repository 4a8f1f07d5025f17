"""The package's messages as Python values: a RadarPlotArray and a ReferencePlotArray as
columns, a BiasEstimate as a dataclass, and the one translation of a core solution into a BiasEstimate.

Definitions (interfaces.md): RadarPlot = {Header header, string radar_id, string target_id,
float64 range [m], float64 azimuth [rad]}; RadarPlotArray = {Header header, RadarPlot[] plots};
BiasEstimate = {Header header, string[] radar_ids, float64[] azimuth_bias [rad],
float64[] covariance (row-major M×M) [rad²], bool[] observable, uint32 segment_count,
uint32 plot_count, float64 accuracy [rad²], string[] parameters, float64[] range_bias [m],
float64[] range_gain [1], float64[] time_bias [s], float64[] full_covariance (row-major)}; the
appended fields may be absent (logs written before 2026-12-15): they then decode as the paper's
model. ReferencePlot = {Header header, string source_id, string target_id, float64 x [m],
float64 y [m], float64 sigma [m]}; ReferencePlotArray = {Header header, ReferencePlot[] plots}.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.information import BeyondPaperFields
from .stamps import ns_to_seconds, seconds_to_ns


class _Columns:
    """What the column messages share: a length, float times, concatenation by FIELDS."""

    FIELDS: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @property
    def time(self) -> np.ndarray:
        """(N,) stamps [s] as float (the PlotBatch convention)."""
        return ns_to_seconds(self.stamp_ns)

    @classmethod
    def concatenate(cls, parts: list):
        """One message of the parts' rows in order, with the last part's header."""
        if not parts:
            return cls.empty()
        cols = [np.concatenate([getattr(p, f) for p in parts]) for f in cls.FIELDS]
        return cls(*cols, header_stamp_ns=parts[-1].header_stamp_ns, header_frame_id=parts[-1].header_frame_id)


@dataclass
class PlotColumns(_Columns):
    """The plots of one RadarPlotArray (or one RadarPlot, N = 1) as arrays.

    stamp_ns: (N,) int64 plot header.stamp [ns since the epoch];
    radar_id, target_id, frame_id: (N,) numpy unicode arrays;
    range: (N,) float64 [m]; azimuth: (N,) float64 [rad], clockwise from north;
    header_stamp_ns, header_frame_id: the array's own header.
    """

    stamp_ns: np.ndarray
    radar_id: np.ndarray
    target_id: np.ndarray
    range: np.ndarray
    azimuth: np.ndarray
    frame_id: np.ndarray
    header_stamp_ns: int = 0
    header_frame_id: str = ""

    FIELDS = ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id")

    @staticmethod
    def empty() -> "PlotColumns":
        s = np.empty(0, dtype="<U1")
        return PlotColumns(np.empty(0, np.int64), s, s.copy(), np.empty(0), np.empty(0), s.copy())


@dataclass
class ReferenceColumns(_Columns):
    """The reports of one ReferencePlotArray (or one ReferencePlot, N = 1) as arrays.

    stamp_ns: (N,) int64 time of applicability [ns since the epoch];
    source_id, target_id, frame_id: (N,) numpy unicode arrays;
    x, y: (N,) float64 position in plane Π [m]; sigma: (N,) float64 1-σ per coordinate [m];
    header_stamp_ns, header_frame_id: the array's own header.
    """

    stamp_ns: np.ndarray
    source_id: np.ndarray
    target_id: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    frame_id: np.ndarray
    header_stamp_ns: int = 0
    header_frame_id: str = ""

    FIELDS = ("stamp_ns", "source_id", "target_id", "x", "y", "sigma", "frame_id")

    @staticmethod
    def empty() -> "ReferenceColumns":
        s = np.empty(0, dtype="<U1")
        f = np.empty(0)
        return ReferenceColumns(np.empty(0, np.int64), s, s.copy(), f, f.copy(), f.copy(), s.copy())


@dataclass
class BiasEstimateMsg(BeyondPaperFields):
    """radar_bias_msgs/msg/BiasEstimate as Python values (covariance (M, M) when M² long); a
    message of the paper's model, or of a log written before the fields were appended, gets
    the rest filled (BeyondPaperFields)."""

    stamp_ns: int = 0
    frame_id: str = ""
    radar_ids: list[str] = field(default_factory=list)
    azimuth_bias: np.ndarray = field(default_factory=lambda: np.empty(0))
    covariance: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    observable: np.ndarray = field(default_factory=lambda: np.empty(0, bool))
    segment_count: int = 0
    plot_count: int = 0
    accuracy: float = float("nan")


def solution_message(solution, newest_time: float | None) -> BiasEstimateMsg:
    """BiasEstimate (interfaces.md) of a core BiasSolution, stamped at the newest plot used (0 when none).

    The one translation of an estimate into a message: the live node publishes its CDR, the
    offline tools write it into bags.
    """
    stamp = int(seconds_to_ns(np.array([newest_time]))[0]) if newest_time is not None else 0
    return BiasEstimateMsg(stamp_ns=stamp, radar_ids=list(solution.radar_ids),
                           azimuth_bias=np.asarray(solution.azimuth_bias, float),
                           covariance=np.asarray(solution.covariance, float),
                           observable=np.asarray(solution.observable, bool),
                           segment_count=int(solution.segment_count), plot_count=int(solution.plot_count),
                           accuracy=float(solution.accuracy), parameters=list(solution.parameters),
                           range_bias=np.asarray(solution.range_bias, float),
                           range_gain=np.asarray(solution.range_gain, float),
                           time_bias=np.asarray(solution.time_bias, float),
                           full_covariance=np.asarray(solution.full_covariance, float))
