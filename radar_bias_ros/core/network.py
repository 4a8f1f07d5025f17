"""The radar network: sites and error models, as arrays for the vectorised core."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Radar:
    """One surveillance radar in plane Π.

    x, y: site [m] (x east, y north); sigma_range: σ_r [m]; sigma_azimuth: σ_φ [rad];
    rotation_period: antenna period [s]; plots_per_segment: N_k assumed by the accuracy map;
    max_range: instrumented range [m] (inf = unlimited), used by the simulator.
    """

    radar_id: str
    x: float
    y: float
    sigma_range: float
    sigma_azimuth: float
    rotation_period: float = 10.0
    plots_per_segment: int = 20
    max_range: float = float("inf")


@dataclass(frozen=True)
class Network:
    """An ordered set of radars; index k everywhere in the core is the position here."""

    radars: tuple[Radar, ...]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ids = [r.radar_id for r in self.radars]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate radar ids in {ids}")
        object.__setattr__(self, "_index", {rid: k for k, rid in enumerate(ids)})

    def __len__(self) -> int:
        return len(self.radars)

    @property
    def radar_ids(self) -> list[str]:
        return [r.radar_id for r in self.radars]

    def index(self, radar_id: str) -> int:
        """Index k of a radar; KeyError naming the known ids when it is not configured."""
        try:
            return self._index[radar_id]
        except KeyError:
            raise KeyError(f"unknown radar {radar_id!r} (configured: {', '.join(self.radar_ids)})") from None

    def indices(self, radar_ids) -> np.ndarray:
        """Vector of indices for an iterable of ids; -1 where the id is not configured.

        Looks up each distinct id once (a message usually carries one radar's plots).
        """
        ids = np.asarray(radar_ids)
        if ids.size == 0:
            return np.empty(0, dtype=np.int64)
        if (ids == ids.flat[0]).all():  # the usual message: one radar's plots
            return np.full(ids.shape, self._index.get(str(ids.flat[0]), -1), dtype=np.int64).reshape(-1)
        unique, inverse = np.unique(ids, return_inverse=True)
        table = np.array([self._index.get(str(r), -1) for r in unique], dtype=np.int64)
        return table[inverse.reshape(-1)]

    @property
    def sites(self) -> np.ndarray:
        """(M, 2) site positions [m]."""
        return np.array([[r.x, r.y] for r in self.radars], dtype=float).reshape(-1, 2)

    @property
    def sigma_range(self) -> np.ndarray:
        """(M,) σ_r [m]."""
        return np.array([r.sigma_range for r in self.radars], dtype=float)

    @property
    def sigma_azimuth(self) -> np.ndarray:
        """(M,) σ_φ [rad]."""
        return np.array([r.sigma_azimuth for r in self.radars], dtype=float)

    @property
    def rotation_period(self) -> np.ndarray:
        """(M,) antenna periods [s]."""
        return np.array([r.rotation_period for r in self.radars], dtype=float)

    @property
    def plots_per_segment(self) -> np.ndarray:
        """(M,) N_k of the accuracy map."""
        return np.array([r.plots_per_segment for r in self.radars], dtype=float)
