"""χ² quantiles of the tests: tabulated for the segmenter's fits, and the 2-dof gate of one
plot or report (segmenter outliers, reference reports)."""

from __future__ import annotations

import numpy as np

# scipy.special (with the scipy.linalg it loads: ≈ 0.45 CPU-s) is imported at the first threshold,
# not with the module: a command or node that refuses its input exits without paying for it.


class _Chi2Threshold:
    """χ²_dof quantile at 1 − α for integer dof (scalar or array), tabulated."""

    def __init__(self, alpha: float) -> None:
        self.alpha, self.table = alpha, np.zeros(1)

    def __call__(self, dof: np.ndarray) -> np.ndarray:
        dof = np.maximum(dof, 0)
        top = int(dof.max()) if dof.size else 0
        if top >= len(self.table):
            from scipy.special import chdtri

            self.table = chdtri(np.maximum(np.arange(max(2 * top, 256)), 1), self.alpha)
        return self.table[dof]


def gate_threshold(alpha: float) -> float:
    """χ²₂ quantile at 1 − α: the d² (or χ² increment) of one plot or report above which it is a
    gross-error candidate."""
    from scipy.special import chdtri

    return float(chdtri(2, alpha))
