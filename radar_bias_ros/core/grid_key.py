"""The cache key of an accuracy grid: a sha256 of every input the grid depends on, its code included."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .accuracy_grid import DEFAULT_TOLERANCE, GridSpec, effective_plots_per_segment
from .network import Network

GRID_FORMAT_VERSION = 1
# The code a stored grid was computed by: editing any of these changes every key.
FINGERPRINTED = tuple(Path(__file__).with_name(name) for name in ("closed_form.py", "accuracy_grid.py"))


def _code_fingerprint() -> str:
    """sha256 of the source of the closed form and of the grid build."""
    h = hashlib.sha256()
    for path in FINGERPRINTED:
        try:
            h.update(path.read_bytes())
        except OSError:  # e.g. running from a zip: fall back to the format version only
            h.update(str(path).encode())
    return h.hexdigest()


def grid_key(network: Network, spec: GridSpec, plots_per_segment=None,
             tolerance: float = DEFAULT_TOLERANCE) -> str:
    """sha256 (hex) of every input the grid depends on: the cache key.

    Inputs: radar ids and sites, σ_r, σ_φ, N_k, the grid spec, the tolerance, the format version
    and the code fingerprint. Floats enter as float.hex so equal inputs hash equally, bit for bit.
    """
    hexs = lambda a: [float(v).hex() for v in np.asarray(a, dtype=float).reshape(-1)]  # noqa: E731
    inputs = {
        "version": GRID_FORMAT_VERSION,
        "code": _code_fingerprint(),
        "radar_ids": network.radar_ids,
        "sites": hexs(network.sites),
        "sigma_range": hexs(network.sigma_range),
        "sigma_azimuth": hexs(network.sigma_azimuth),
        "plots_per_segment": hexs(effective_plots_per_segment(network, plots_per_segment)),
        "spec": {k: float(v).hex() for k, v in spec.as_dict().items()},
        "tolerance": float(tolerance).hex(),
    }
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()
