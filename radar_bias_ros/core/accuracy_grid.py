"""The geometric accuracy map J(x*), J_k(x*) on a grid, and fast look-ups from it (paper eq. 8).

The closed form itself lives in :mod:`radar_bias_ros.core.closed_form`; this module samples it
on a regular grid; grid_interpolator answers point queries from it by bilinear interpolation of
log J_k, grid_key makes its cache key, occupancy turns J into OccupancyGrid levels.

Why log J_k: near a site J_k grows like 1/r_k² and over the zone it spans decades, so it is far
from linear; log J_k is much closer to linear, and interpolating it keeps J_k > 0.

Where interpolation is not good enough the look-up evaluates eq. 8 exactly instead. Which cells
those are is measured, not guessed: the grid is built by evaluating eq. 8 on a 2× finer lattice,
so beside every node we know the exact value at each cell centre and each edge midpoint. A cell
whose bilinear prediction misses any of those checks by more than ``tolerance`` (relative, in
J_k), or that touches a non-finite value (not observable, a radar site), is marked *exact*.
The largest miss over the interpolated cells is kept as ``error_bound``. For a function that is
locally quadratic within a cell, the bilinear error is a·s(1−s) + b·t(1−t) (cell coordinates
s, t ∈ [0, 1]); its maximum over the cell is at most the sum of the edge-midpoint misses, so the
true error of an interpolated answer is ≲ 2·error_bound ≤ 2·tolerance.

Grid layout: nodes x_i = x_min + i·resolution (i < nx), y_j = y_min + j·resolution (j < ny);
arrays are indexed [j, i] (rows = y, north up as j grows), J_k arrays [j, i, k].
Units: positions [m], J and J_k [rad²].
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from . import closed_form
from .closed_form import effective_plots_per_segment
from .network import Network

#: Bump when the meaning of a stored grid changes (the source of this module and of the closed
#: form are also part of the cache key, so editing either invalidates old caches by itself).
MAX_NODES = 4_000_000          # nodes of one grid (the build evaluates ≈ 4× that many points)
DEFAULT_TOLERANCE = 1e-3       # relative error in J_k accepted from interpolation
DEFAULT_MARGIN = 100e3         # [m] around the sites for the default bounds
DEFAULT_RESOLUTION = 2000.0    # [m]


@dataclass(frozen=True)
class GridSpec:
    """A regular grid over plane Π: bounds [m] and node spacing ``resolution`` [m].

    The nodes cover [x_min, x_max] × [y_min, y_max]: the last node is the first one at or
    beyond x_max (y_max), so the grid never ends short of the requested box.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    resolution: float

    def __post_init__(self) -> None:
        vals = (self.x_min, self.x_max, self.y_min, self.y_max, self.resolution)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"grid bounds and resolution must be finite, got {vals}")
        if self.resolution <= 0:
            raise ValueError(f"grid resolution must be > 0 m, got {self.resolution}")
        if not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise ValueError(f"grid bounds need x_min < x_max and y_min < y_max, got {vals[:4]}")
        if self.nx * self.ny > MAX_NODES:
            raise ValueError(f"grid of {self.nx}×{self.ny} nodes exceeds {MAX_NODES}: "
                             f"coarsen the resolution ({self.resolution} m) or shrink the bounds")

    def _count(self, lo: float, hi: float) -> int:
        return int(math.ceil((hi - lo) / self.resolution - 1e-9)) + 1

    @property
    def nx(self) -> int:
        return self._count(self.x_min, self.x_max)

    @property
    def ny(self) -> int:
        return self._count(self.y_min, self.y_max)

    @property
    def x(self) -> np.ndarray:
        """(nx,) node abscissae [m]."""
        return self.x_min + self.resolution * np.arange(self.nx)

    @property
    def y(self) -> np.ndarray:
        """(ny,) node ordinates [m]."""
        return self.y_min + self.resolution * np.arange(self.ny)

    def as_dict(self) -> dict:
        return {"x_min": self.x_min, "x_max": self.x_max, "y_min": self.y_min,
                "y_max": self.y_max, "resolution": self.resolution}


def default_spec(network: Network, margin: float = DEFAULT_MARGIN,
                 resolution: float = DEFAULT_RESOLUTION) -> GridSpec:
    """Bounding box of the radar sites ± margin [m], rounded outwards to whole resolutions."""
    if len(network) == 0:
        raise ValueError("the network has no radars")
    sites = network.sites
    lo = np.floor((sites.min(axis=0) - margin) / resolution) * resolution
    hi = np.ceil((sites.max(axis=0) + margin) / resolution) * resolution
    hi = np.maximum(hi, lo + resolution)
    return GridSpec(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), float(resolution))


@dataclass(frozen=True)
class AccuracyGrid:
    """J_k sampled on a grid, with the cells where interpolation is trusted.

    per_radar: (ny, nx, M) J_k at the nodes [rad²], +inf where not observable;
    accuracy: (ny, nx) J = Σ_k J_k [rad²]; exact_cell: (ny−1, nx−1) bool, True where a look-up
    evaluates eq. 8 instead of interpolating; error_bound: largest relative miss of the log-J_k
    bilinear interpolant measured over the interpolated cells; tolerance: the threshold used.
    """

    spec: GridSpec
    radar_ids: tuple[str, ...]
    per_radar: np.ndarray
    accuracy: np.ndarray
    exact_cell: np.ndarray
    error_bound: float
    tolerance: float

    @property
    def exact_fraction(self) -> float:
        """Share of cells answered by exact evaluation."""
        return float(self.exact_cell.mean()) if self.exact_cell.size else 1.0

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for storage (see :func:`from_arrays`)."""
        meta = {"spec": self.spec.as_dict(), "radar_ids": list(self.radar_ids),
                "error_bound": self.error_bound, "tolerance": self.tolerance}
        return {"per_radar": self.per_radar, "accuracy": self.accuracy,
                "exact_cell": self.exact_cell, "meta": np.array(json.dumps(meta))}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "AccuracyGrid":
        """Inverse of :meth:`to_arrays`; ValueError if the arrays do not fit together."""
        meta = json.loads(str(arrays["meta"]))
        spec = GridSpec(**meta["spec"])
        per_radar = np.asarray(arrays["per_radar"], dtype=float)
        accuracy = np.asarray(arrays["accuracy"], dtype=float)
        exact = np.asarray(arrays["exact_cell"], dtype=bool)
        m = len(meta["radar_ids"])
        if (per_radar.shape != (spec.ny, spec.nx, m) or accuracy.shape != (spec.ny, spec.nx)
                or exact.shape != (spec.ny - 1, spec.nx - 1)):
            raise ValueError("stored grid arrays do not match their spec")
        return cls(spec, tuple(meta["radar_ids"]), per_radar, accuracy, exact,
                   float(meta["error_bound"]), float(meta["tolerance"]))


def log_accuracy(values: np.ndarray) -> np.ndarray:
    """log J_k with every non-finite or non-positive value as NaN (never interpolated)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log(values)
    out[~np.isfinite(out)] = np.nan
    return out


def _cell_misses(log_fine: np.ndarray) -> np.ndarray:
    """(ny−1, nx−1) largest relative miss of bilinear log-J_k at each cell's 5 check points.

    log_fine: (2ny−1, 2nx−1, M) log J_k on the 2× lattice; even indices are the grid nodes.
    NaN anywhere in a cell's 3×3 block gives NaN (the cell must be evaluated exactly).
    """
    c = log_fine[::2, ::2]
    miss = lambda pred, true: np.abs(np.expm1(pred - true))  # noqa: E731  relative error in J_k
    h_edge = miss((c[:, :-1] + c[:, 1:]) / 2, log_fine[::2, 1::2])     # (ny, nx−1, M)
    v_edge = miss((c[:-1] + c[1:]) / 2, log_fine[1::2, ::2])           # (ny−1, nx, M)
    centre = miss((c[:-1, :-1] + c[:-1, 1:] + c[1:, :-1] + c[1:, 1:]) / 4, log_fine[1::2, 1::2])
    stacked = np.stack((centre, h_edge[:-1], h_edge[1:], v_edge[:, :-1], v_edge[:, 1:]))
    return stacked.max(axis=(0, -1))  # NaN propagates through max


def build_grid(network: Network, spec: GridSpec, plots_per_segment=None,
               tolerance: float = DEFAULT_TOLERANCE) -> AccuracyGrid:
    """Sample J_k of eq. 8 on ``spec`` and classify its cells (interpolate or evaluate exactly).

    Evaluates eq. 8 on the 2× finer lattice (≈ 4·nx·ny points): the even nodes are the grid,
    the others are the check points of each cell (module docstring).
    """
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    n_k = effective_plots_per_segment(network, plots_per_segment)
    half = spec.resolution / 2
    xf = spec.x_min + half * np.arange(2 * spec.nx - 1)
    yf = spec.y_min + half * np.arange(2 * spec.ny - 1)
    fine = closed_form.accuracy_grid(network, xf, yf, n_k)[1]  # (2ny−1, 2nx−1, M)
    per_radar = np.ascontiguousarray(fine[::2, ::2])
    misses = _cell_misses(log_accuracy(fine))
    exact = ~(misses <= tolerance)  # NaN → exact
    interpolated = misses[~exact]
    bound = float(interpolated.max()) if interpolated.size else 0.0
    with np.errstate(invalid="ignore"):
        accuracy = per_radar.sum(axis=-1)
    return AccuracyGrid(spec, tuple(network.radar_ids), per_radar, accuracy, exact, bound,
                        float(tolerance))


def __getattr__(name: str):
    """grid_key moved to grid_key.py (it imports this module); io.grid_cache imports it from here."""
    if name == "grid_key":
        from .grid_key import grid_key
        return grid_key
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
