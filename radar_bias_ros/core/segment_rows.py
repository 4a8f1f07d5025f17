"""The rows of a segment's plots beyond the paper's model (core.segmenter): plots corrected by θ_ref,
local velocities of the χ² tests' τ column, and accepted segments' information about θ_ref."""

from __future__ import annotations

import numpy as np

from .geometry import polar_to_plane
from .gls import SegmentInformation, eliminate_batch, linearised_normal_equations
from .model import BiasModel
from .network import Network

LOCAL_SPAN = 3.0  # antenna turns either side of a plot in its local velocity (τ column of the χ² tests)


def build_information(network: Network, model: BiasModel, sources: list[dict], reference: np.ndarray
                      ) -> list[SegmentInformation]:
    """SegmentInformation of straight segments given by their plots as measured (sources: dicts of
    time, radar, range, azimuth columns) about the references θ_ref (S, P): plots corrected by
    them (_corrected), each segment about its first plot's time, the g and τ columns about
    leave-one-radar-out tracks (gls.linearised_normal_equations), motion eliminated in one batch."""
    m = len(network)
    lengths = np.array([len(src["time"]) for src in sources])
    seg = np.repeat(np.arange(len(sources)), lengths)
    cols = {k: np.concatenate([src[k] for src in sources]) for k in ("time", "radar", "range", "azimuth")}
    ref = np.asarray(reference, dtype=float)[seg]
    c = _corrected(model, cols, ref)
    first = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    t0 = np.repeat(np.minimum.reduceat(c["time"], first), lengths)
    info, vec, wsq = linearised_normal_equations(network, model, c["time"], c["radar"], c["range"], c["azimuth"],
                                                 t0, ref[:, :m], seg, summed=len(sources))
    counts = np.stack([np.bincount(src["radar"], minlength=m) for src in sources])
    t_min = np.array([float(src["time"].min()) for src in sources])
    t_max = np.array([float(src["time"].max()) for src in sources])
    return eliminate_batch(info, vec, wsq, counts, t_min, t_max, np.asarray(reference, dtype=float), model)


def _local_velocity(network: Network, cols: dict, bounds: np.ndarray, ref: np.ndarray | None) -> np.ndarray:
    """(N, 2) [m/s] velocity of each plot from a straight-line fit of its own radar's plots of the
    same run within ±LOCAL_SPAN antenna turns (the τ column of the χ² tests: independent of the
    other radars' biases, and it follows turns). Plots are placed de-rotated by the reference."""
    n = len(cols["time"])
    run = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    radar = cols["radar"]
    az = cols["azimuth"] - (0.0 if ref is None else np.take_along_axis(ref, radar[:, None], axis=1)[:, 0])
    pos = polar_to_plane(network.sites[radar], cols["range"], az)
    order = np.lexsort((cols["time"], radar, run))
    group = (run * len(network) + radar)[order]
    t = cols["time"][order]
    t = t - t[np.r_[0, np.flatnonzero(np.diff(group)) + 1][np.cumsum(np.r_[True, np.diff(group) != 0]) - 1]]
    half = LOCAL_SPAN * network.rotation_period[radar[order]]
    key = group * (2.0 * (t.max() + half.max()) + 1.0) + t  # group-major, time-minor
    lo = np.searchsorted(key, key - half, side="left")
    hi = np.searchsorted(key, key + half, side="right")
    x = pos[order]
    cum = np.zeros((n + 1, 7))
    np.cumsum(np.column_stack([np.ones(n), t, t * t, x, t[:, None] * x]), axis=0, out=cum[1:])
    s = cum[hi] - cum[lo]
    s0, st, stt = s[:, 0], s[:, 1], s[:, 2]
    den = s0 * stt - st * st
    ok = den > 1e-9 * np.maximum(s0 * stt, 1e-300)
    v = np.where(ok[:, None], (s0[:, None] * s[:, 5:7] - st[:, None] * s[:, 3:5]) / np.where(ok, den, 1.0)[:, None], 0.0)
    out = np.empty((n, 2))
    out[order] = v
    return out


def _corrected(model: BiasModel, cols: dict, ref: np.ndarray | None) -> dict:
    """Plot columns corrected by the range and time biases of θ_ref (N, P): range ρ − b − g·ρ,
    time t − τ (the azimuth is de-rotated where the rows are built). Unchanged for λ only."""
    if ref is None or model.is_paper or not any(model.has(k) for k in ("range_bias", "range_gain", "time_bias")):
        return cols
    out, radar = dict(cols), cols["radar"]
    rows = np.arange(len(radar))
    pick = lambda kind: ref[rows, model.block(kind).start + radar]  # noqa: E731 (θ_ref of each plot's radar)
    if model.has("range_bias"):
        out["range"] = out["range"] - pick("range_bias")
    if model.has("range_gain"):
        out["range"] = out["range"] - pick("range_gain") * cols["range"]
    out["range"] = np.where(out["range"] > 0, out["range"], cols["range"])  # a plot at the site: left as measured
    if model.has("time_bias"):
        out["time"] = cols["time"] - pick("time_bias")
    return out
