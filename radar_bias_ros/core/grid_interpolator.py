"""Point look-ups of J, J_k from an accuracy grid: bilinear in log J_k, eq. 8 where that is not
good enough (the cells marked exact when the grid was built; see accuracy_grid)."""

from __future__ import annotations

import numpy as np

from . import closed_form
from .accuracy_grid import AccuracyGrid, effective_plots_per_segment, log_accuracy
from .network import Network


class GridInterpolator:
    """Answers J, J_k at arbitrary points from an :class:`AccuracyGrid` (paper eq. 8).

    Inside an interpolated cell: bilinear interpolation of log J_k, J = Σ_k J_k (so J and J_k
    stay consistent and relative errors of J are no larger than those of the J_k). Elsewhere
    (outside the grid, cells marked exact): eq. 8 evaluated at the point. +inf where not
    observable.
    """

    def __init__(self, grid: AccuracyGrid, network: Network, plots_per_segment=None) -> None:
        if tuple(network.radar_ids) != grid.radar_ids:
            raise ValueError(f"grid radars {grid.radar_ids} differ from the network's {network.radar_ids}")
        self.grid = grid
        self.network = network
        self._n_k = effective_plots_per_segment(network, plots_per_segment)
        logc = log_accuracy(grid.per_radar).reshape(-1, len(network))  # nodes flat: j·nx + i
        self._log_flat = np.where(np.isnan(logc), 0.0, logc)     # NaN only at exact cells' nodes
        self._interpolated_cell = ~grid.exact_cell.reshape(-1)

    def exact(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(J (n,), J_k (n, M)) by eq. 8 at points (n, 2) [m]."""
        return closed_form.accuracy(self.network, points, self._n_k)

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cell (i, j) and in-cell coordinates (s, t) ∈ [0, 1] of points (n, 2); i = −1 outside."""
        spec = self.grid.spec
        fx = (points[:, 0] - spec.x_min) / spec.resolution
        fy = (points[:, 1] - spec.y_min) / spec.resolution
        inside = (fx >= 0) & (fx <= spec.nx - 1) & (fy >= 0) & (fy <= spec.ny - 1)
        i = np.clip(np.floor(fx), 0, spec.nx - 2).astype(np.int64)
        j = np.clip(np.floor(fy), 0, spec.ny - 2).astype(np.int64)
        i[~inside] = -1
        return i, j, fx - i, fy - j

    def __call__(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(J (n,), J_k (n, M)) [rad²] at points (n, 2) [m]; points must be finite."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        acc, per = np.empty(len(pts)), np.empty((len(pts), len(self.network)))
        i, j, s, t = self.locate(pts)
        interp = i >= 0
        interp[interp] = self._interpolated_cell[j[interp] * (self.grid.spec.nx - 1) + i[interp]]
        if interp.all():  # the common case: no index copies
            per[:] = self._bilinear(j * self.grid.spec.nx + i, s, t)
            return per.sum(axis=1), per
        sel = np.flatnonzero(interp)
        if sel.size:
            per[sel] = self._bilinear(j[sel] * self.grid.spec.nx + i[sel], s[sel], t[sel])
            acc[sel] = per[sel].sum(axis=1)
        rest = np.flatnonzero(~interp)
        acc[rest], per[rest] = self.exact(pts[rest])
        return acc, per

    def _bilinear(self, node: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(n, M) exp of the bilinear interpolant of log J_k; node: flat index of each cell's lower-left node."""
        c, nx = self._log_flat, self.grid.spec.nx
        s, t = s[:, None], t[:, None]
        c00, c10 = np.take(c, node, axis=0), np.take(c, node + 1, axis=0)
        c01, c11 = np.take(c, node + nx, axis=0), np.take(c, node + nx + 1, axis=0)
        lower = c00 + s * (c10 - c00)
        upper = c01 + s * (c11 - c01)
        return np.exp(lower + t * (upper - lower))
