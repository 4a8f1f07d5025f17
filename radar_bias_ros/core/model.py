"""Which biases are estimated: the layout of the bias unknowns of every GLS.

Per radar k (interfaces.md): measured azimuth = φ + λ_k, measured range = (1 + g_k)·r + b_k,
stamp = measurement time + τ_k. A BiasModel lists the kinds solved for, for every radar; the
bias unknowns are ordered kind-major, θ = (λ_1..λ_M, b_1..b_M, g_1..g_M, τ_1..τ_M) restricted to
the kinds estimated, so the λ block is always θ[0:M] and `estimate: ["azimuth_bias"]` is the
paper's model with exactly its arrays.

Observability (per segment, motion eliminated): a radar seen alone informs none of its biases
(rotation and scaling about its site map a straight uniform track onto another; its b would be
weakly visible but lone segments are not used); a time bias common to the radars of a segment
is a shift of x0 along v0, so only differences τ_k − τ_l are seen. Across segments b_k and g_k
separate only with a spread of ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("azimuth_bias", "range_bias", "range_gain", "time_bias")
UNITS = {"azimuth_bias": "rad", "range_bias": "m", "range_gain": "1", "time_bias": "s"}
PAPER = ("azimuth_bias",)
DEFAULT_ESTIMATE = KINDS  # all four, chosen by measurement: README "Which biases are estimated"
DEFAULT_TIME_BIAS_PRIOR = 1.0  # σ [s] of the weak zero-mean prior on the radars' mean time bias


def checked_kinds(kinds) -> tuple[str, ...]:
    """The kinds in canonical order; ValueError naming the problem (unknown, repeated, no λ)."""
    if isinstance(kinds, str):
        kinds = [kinds]
    try:
        kinds = [str(k) for k in kinds]
    except TypeError:
        raise ValueError(f"estimate must be a list of kinds out of {list(KINDS)}, got {kinds!r}") from None
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"estimate: unknown kinds {unknown} (known: {', '.join(KINDS)})")
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"estimate lists a kind twice: {kinds}")
    if "azimuth_bias" not in kinds:
        raise ValueError("estimate must include azimuth_bias (the accuracy map and `covariance` are λ's)")
    return tuple(k for k in KINDS if k in kinds)


@dataclass(frozen=True)
class BiasModel:
    """radar_count M and the kinds estimated (canonical order); P = M·len(kinds) bias unknowns."""

    radar_count: int
    kinds: tuple[str, ...] = PAPER

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinds", checked_kinds(self.kinds))

    @property
    def size(self) -> int:
        return self.radar_count * len(self.kinds)

    @property
    def is_paper(self) -> bool:
        return self.kinds == PAPER

    def has(self, kind: str) -> bool:
        return kind in self.kinds

    def block(self, kind: str) -> slice:
        """Indices of kind's M unknowns within θ."""
        j = self.kinds.index(kind)
        return slice(j * self.radar_count, (j + 1) * self.radar_count)

    def radar_of(self) -> np.ndarray:
        """(P,) radar index of every unknown."""
        return np.tile(np.arange(self.radar_count), len(self.kinds))

    def parameters(self, radar_ids) -> list[str]:
        """`<radar_id>/<kind>` of every unknown, in θ order."""
        return [f"{rid}/{kind}" for kind in self.kinds for rid in radar_ids]

    def active(self, plot_count: np.ndarray, min_plots: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Which bias unknowns a fit determines, (k, P) bool, and how many (k,), for fits with
        plot_count (k, M) plots per radar: λ of the radars seen when two or more are; the other
        kinds of the radars with at least min_plots plots (two radars seen), all of their time
        biases but one (the common shift)."""
        counts = np.asarray(plot_count)
        seen = counts > 0.5
        two = (seen.sum(axis=1) >= 2)[:, None]
        lam = seen & two
        rich = (counts >= min_plots - 0.5) & lam
        active = np.concatenate([lam if kind == "azimuth_bias" else rich for kind in self.kinds], axis=1)
        n = active.sum(axis=1)
        if self.has("time_bias"):
            n = n - (rich.sum(axis=1) > 0)
        return active, n

    def expand(self, azimuth_bias: np.ndarray) -> np.ndarray:
        """θ (..., P) holding λ (..., M) in its λ block and zeros elsewhere (the references);
        a θ (..., P) is returned as it is."""
        azimuth_bias = np.asarray(azimuth_bias, dtype=float)
        if self.is_paper or azimuth_bias.shape[-1] == self.size:  # already θ
            return azimuth_bias
        out = np.zeros(azimuth_bias.shape[:-1] + (self.size,))
        out[..., self.block("azimuth_bias")] = azimuth_bias
        return out
