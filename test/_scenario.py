"""Straight-leg scenarios shared by the core tests (fixed geometry, vectorised noise)."""

from __future__ import annotations

import numpy as np

from radar_bias_ros.core.geometry import directions, plane_to_polar
from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.plots import PlotBatch

SIGMA_R, SIGMA_PHI = 70.0, 0.0014


def network(sites_km, periods=None, sigma_r=SIGMA_R, sigma_phi=SIGMA_PHI) -> Network:
    periods = periods or [10.0] * len(sites_km)
    return Network(tuple(Radar(f"R{k + 1}", 1e3 * x, 1e3 * y, sigma_r, sigma_phi, p)
                         for k, ((x, y), p) in enumerate(zip(sites_km, periods))))


def leg_times(net: Network, t_start: float, duration: float, radars=None):
    """(time, radar): one plot per antenna turn of each radar (own phase) over the leg."""
    radars = range(len(net)) if radars is None else radars
    ts, ks = [], []
    for k in radars:
        period = net.radars[k].rotation_period
        t = np.arange(t_start + (0.37 * (k + 1) * period) % period, t_start + duration, period)
        ts.append(t)
        ks.append(np.full(t.size, k))
    t, k = np.concatenate(ts), np.concatenate(ks)
    order = np.argsort(t, kind="stable")
    return t[order], k[order]


def polar_plots(net, time, radar, x0, v, bias, t_ref=0.0, rng=None, runs=None):
    """Exact polar measurements of x(t) = x0 + v (t − t_ref): range + σr w, azimuth + λ + σφ w.

    Noise-free when rng is None; with runs, arrays are (runs, N).
    """
    x = np.asarray(x0) + np.asarray(v) * (time - t_ref)[:, None]
    r, az = plane_to_polar(net.sites[radar], x)
    az = az + np.asarray(bias)[radar]
    if rng is not None:
        shape = (runs, time.size) if runs else time.shape
        r = r + net.sigma_range[radar] * rng.standard_normal(shape)
        az = az + net.sigma_azimuth[radar] * rng.standard_normal(shape)
    return r, np.mod(az, 2 * np.pi)


def linear_plots(net, time, radar, x0, v, bias, rng, runs, t_ref=0.0):
    """Plots of the small-angle model z = x + σr e1 w1 + σφ r e2 w2 + r λ e2, as (range, azimuth)."""
    site = net.sites[radar]
    x = np.asarray(x0) + np.asarray(v) * (time - t_ref)[:, None]
    r, e1, e2 = directions(site, x)
    w1, w2 = rng.standard_normal((2, runs, time.size))
    z = (x + (net.sigma_range[radar] * w1)[..., None] * e1
         + (r * (net.sigma_azimuth[radar] * w2 + np.asarray(bias)[radar]))[..., None] * e2)
    return plane_to_polar(site, z)


def batch(time, radar, r, az) -> PlotBatch:
    return PlotBatch(np.asarray(time, float), np.asarray(radar, np.int64),
                     np.full(len(time), "T1", dtype=object), np.asarray(r, float), np.asarray(az, float))
