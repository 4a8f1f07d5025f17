"""`radar-bias accuracy-map`: the geometric accuracy map over the zone as a picture (paper's fig. 2).

    radar-bias accuracy-map --config config/novosibirsk.yaml --out accuracy_map.png
        [--grid XMIN,XMAX,YMIN,YMAX] [--resolution M] [--units mrad|deg] [--title T]

√J(x*) = √tr P_λλ by eq. 8 (core.closed_form, evaluated exactly on every node), log colour
scale, contour lines at round values, radar sites marked and labelled, km axes; where λ is
not observable the map is hatched grey. The network is named by a `network_name` parameter
in the file, else by the file name.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

HELP = "picture of the geometric accuracy √J over a grid (closed form, paper eq. 8; fig. 2)"

UNITS = {"mrad": (1e3, "mrad"), "deg": (180.0 / math.pi, "°")}
ROUND = np.array([1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])  # contour mantissas


def parse_grid(text: str) -> tuple[float, float, float, float]:
    """'XMIN,XMAX,YMIN,YMAX' [m] → floats; ValueError (one line) when malformed."""
    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"--grid {text!r}: expected XMIN,XMAX,YMIN,YMAX in metres, e.g. --grid=-100000,300000,-100000,450000")
    return vals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path, help="network parameter file (interfaces.md)")
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--grid", metavar="XMIN,XMAX,YMIN,YMAX",
                   help="bounds in plane Π [m] (default: the sites ± --margin); a negative first value needs --grid=…")
    p.add_argument("--margin", type=float, default=100e3, help="margin around the sites for the default bounds [m]")
    p.add_argument("--resolution", type=float, default=None,
                   help="node spacing [m] (default: about 800 nodes across the larger side)")
    p.add_argument("--units", choices=sorted(UNITS), default="mrad", help="unit of √J on the colour bar")
    p.add_argument("--title", default=None, help="title (default names the network)")
    p.add_argument("--dpi", type=int, default=150)


# Limits of the picture (README "Bad input"): beyond them the figure takes gigabytes.
MAX_MARGIN = 5e6          # [m]
MAX_RESOLUTION = 1e6      # [m]
DPI_RANGE = (10, 600)
MAX_NODE_RADARS = 16e6    # grid nodes × radars: the per-radar arrays of one grid


def check_arguments(args: argparse.Namespace) -> None:
    """ValueError (one line) on a margin, resolution, dpi or output path out of range."""
    if not (math.isfinite(args.margin) and 0 <= args.margin <= MAX_MARGIN):
        raise ValueError(f"--margin must be in [0, {MAX_MARGIN:g}] m, got {args.margin:g}")
    if args.resolution is not None and not (math.isfinite(args.resolution) and 0 < args.resolution <= MAX_RESOLUTION):
        raise ValueError(f"--resolution must be in (0, {MAX_RESOLUTION:g}] m, got {args.resolution:g}")
    if not DPI_RANGE[0] <= args.dpi <= DPI_RANGE[1]:
        raise ValueError(f"--dpi must be in [{DPI_RANGE[0]}, {DPI_RANGE[1]}], got {args.dpi}")
    if Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a directory; give the PNG file's path")


def network_name(cfg, title_source: Path | str | None) -> str:
    name = cfg.parameters.get("network_name") if isinstance(cfg.parameters, dict) else None
    if name:
        return str(name)
    stem = Path(title_source or cfg.path or "network").stem
    return stem.replace("_", " ").replace("-", " ").title()


def grid_spec(network, bounds=None, margin: float = 100e3, resolution: float | None = None):
    """The picture's GridSpec: bounds [m] or the sites ± margin; ~500 nodes across by default."""
    from ..core.accuracy_grid import GridSpec, default_spec

    if bounds is None:
        box = default_spec(network, margin, resolution or 1000.0)
        bounds = (box.x_min, box.x_max, box.y_min, box.y_max)
    if resolution is None:
        span = max(bounds[1] - bounds[0], bounds[3] - bounds[2])
        resolution = _nice(span / 800.0)
    return GridSpec(*bounds, resolution)


def _nice(step: float) -> float:
    """The round value (1, 2, 2.5, 5 × 10^n) nearest above step."""
    if not (math.isfinite(step) and step > 0):
        raise ValueError("grid bounds must span a positive area")
    exp = 10.0 ** math.floor(math.log10(step))
    return next(m * exp for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * exp >= step * (1 - 1e-9))


def contour_levels(lo: float, hi: float, max_levels: int = 7) -> np.ndarray:
    """Round values (1, 1.2, 1.5, 2, … × 10^n) strictly inside (lo, hi), thinned to ≤ max_levels."""
    decades = range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1)
    cands = np.array([m * 10.0 ** d for d in decades for m in ROUND])
    cands = cands[(cands > lo * 1.005) & (cands < hi)]
    step = max(1, math.ceil(len(cands) / max_levels))
    return cands[::step]


def _dilate(mask: np.ndarray) -> np.ndarray:
    """mask grown by one node in each of the 8 directions."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    grown = out.copy()
    grown[:, 1:] |= out[:, :-1]
    grown[:, :-1] |= out[:, 1:]
    return grown


def _at_sites(spec, network) -> np.ndarray:
    """(ny, nx) True on nodes within one node spacing of a radar site."""
    near = np.zeros((spec.ny, spec.nx), dtype=bool)
    for sx, sy in network.sites:
        near |= (np.abs(spec.y[:, None] - sy) <= spec.resolution) & (np.abs(spec.x[None, :] - sx) <= spec.resolution)
    return near


def _bar_ticks(lo: float, hi: float, levels: np.ndarray) -> np.ndarray:
    """Colour-bar ticks: the contour levels plus both ends, ends dropped when too close to a level."""
    ticks = list(levels)
    for end in (float(f"{lo:.3g}"), float(f"{hi:.2g}")):
        if all(abs(math.log10(end / t)) > 0.04 * math.log10(hi / lo) for t in ticks):
            ticks.append(end)
    return np.array(sorted(ticks))


def _roomy_levels(cs, min_extent: float) -> list[float]:
    """Contour levels with a line at least min_extent long (data units): the ones worth a label."""
    out = []
    for level, segs in zip(cs.levels, cs.allsegs):
        if any(len(seg) and np.ptp(seg, axis=0).max() >= min_extent for seg in segs):
            out.append(level)
    return out


def _label_offsets(sites_km: np.ndarray, span_km: float) -> list[tuple[float, float]]:
    """Label offsets [points]: sites closer than 4 % of the span share a column of labels."""
    offsets, placed = [], []
    for s in sites_km:
        near = sum(np.hypot(*(s - p)) < 0.04 * span_km for p in placed)
        offsets.append((7.0, 5.0 - 11.0 * near))
        placed.append(s)
    return offsets


def render_accuracy_map(cfg, out: Path | str, title_source: Path | str | None = None, spec=None,
                        units: str = "mrad", title: str | None = None, dpi: int = 150) -> Path:
    """Write the accuracy map of cfg.network (a NetworkConfig) to out (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.closed_form import accuracy_grid

    network = cfg.network
    spec = spec or grid_spec(network)
    scale, unit = UNITS[units]
    j, _ = accuracy_grid(network, spec.x, spec.y)
    root = np.sqrt(j) * scale
    ok = np.isfinite(root)
    if not ok.any():
        raise ValueError("λ is not observable anywhere on this grid (one radar, or all sites on one line?)")
    xk, yk = spec.x / 1e3, spec.y / 1e3
    fig, ax = plt.subplots(figsize=(8.2, 8.2 * min(1.6, max(0.6, (yk[-1] - yk[0]) / (xk[-1] - xk[0])))) )
    ax.set_facecolor("#d9d9d9")
    blind = ~ok & ~_at_sites(spec, network)  # a site on a node alone is not worth a legend entry
    _draw_accuracy(fig, ax, xk, yk, root, ok, blind.any(), unit)
    _draw_sites(ax, network, xk, yk, blind.any())
    ax.set_aspect("equal")
    ax.set_xlim(xk[0], xk[-1])
    ax.set_ylim(yk[0], yk[-1])
    ax.set_xlabel("x, east [km]")
    ax.set_ylabel("y, north [km]")
    _draw_titles(ax, cfg, title or f"Geometric accuracy of the azimuth-bias estimate: "
                 f"{network_name(cfg, title_source)} ({len(network)} radars)", spec, scale, unit)
    ax.grid(True, color="white", lw=0.4, alpha=0.5)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight", format="png")  # at out exactly, whatever its suffix
    plt.close(fig)
    return out


def _draw_accuracy(fig, ax, xk, yk, root: np.ndarray, ok: np.ndarray, hatch: bool, unit: str) -> None:
    """√J on a log colour scale with labelled contours and its colour bar; where it is not
    observable (~ok), hatched grey (hatch: when more than the sites' own nodes)."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.ticker import FuncFormatter

    lo, hi = float(root[ok].min()), float(np.percentile(root[ok], 99.5))
    hi = max(hi, lo * 1.05)
    shown = _dilate(~ok)  # u = 0 often holds on lines one node wide: widen them to be seen
    cmap = plt.get_cmap("viridis_r").with_extremes(bad="#d9d9d9")
    mesh = ax.pcolormesh(xk, yk, np.ma.masked_where(shown, root), cmap=cmap, shading="nearest",
                         norm=LogNorm(vmin=lo, vmax=hi), rasterized=True)
    if hatch:  # not observable: hatched grey
        ax.contourf(xk, yk, shown.astype(float), levels=[0.5, 1.5], colors="none", hatches=["/////"])
    levels = contour_levels(lo, hi)
    if levels.size:
        cs = ax.contour(xk, yk, np.where(ok, root, hi * 10), levels=levels, colors="k", linewidths=0.7, alpha=0.75)
        roomy = _roomy_levels(cs, 0.06 * max(xk[-1] - xk[0], yk[-1] - yk[0]))
        if roomy:
            ax.clabel(cs, roomy, fmt=lambda v: f"{v:g}", fontsize=8, inline=True, inline_spacing=3)
    bar = fig.colorbar(mesh, ax=ax, shrink=0.82, pad=0.02, extend="max" if root[ok].max() > hi else "neither")
    bar.set_label(f"√J = √tr P$_{{λλ}}$  [{unit}]  (log scale)")
    bar.set_ticks(_bar_ticks(lo, hi, levels))
    bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bar.ax.minorticks_off()
    if levels.size:
        bar.add_lines(cs)


def _draw_sites(ax, network, xk, yk, blind: bool) -> None:
    """The radar sites, labelled, and the legend (with the not-observable hatch when blind)."""
    from matplotlib.patches import Patch

    sites = network.sites / 1e3
    span = max(xk[-1] - xk[0], yk[-1] - yk[0])
    ax.plot(sites[:, 0], sites[:, 1], "^", ms=8, mfc="#d62728", mec="white", mew=1.2, zorder=5, label="radar site")
    for (sx, sy), rid, off in zip(sites, network.radar_ids, _label_offsets(sites, span)):
        ax.annotate(rid, (sx, sy), xytext=off, textcoords="offset points", fontsize=8.5, zorder=6,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    handles = [ax.lines[-1]]
    if blind:
        handles.append(Patch(fc="#d9d9d9", ec="k", hatch="////", lw=0.5, label="λ not observable"))
    ax.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.9)


def _draw_titles(ax, cfg, title: str, spec, scale: float, unit: str) -> None:
    """The title, and under it the model's figures: N_k, σ_φ, σ_r, the accuracy floor, the grid."""
    network = cfg.network
    n_k = sorted({int(n) for n in network.plots_per_segment})
    sf = sorted({f"{1e3 * s:g}" for s in network.sigma_azimuth})
    sr = sorted({f"{s:g}" for s in network.sigma_range})
    floor = math.sqrt(float(np.sum(network.sigma_azimuth ** 2 / network.plots_per_segment))) * scale
    ax.set_title(title, fontsize=11, pad=22)
    ax.text(0.5, 1.012, f"paper eq. 8; N$_k$ = {'/'.join(map(str, n_k))} plots per radar, σ$_φ$ = {'/'.join(sf)} mrad, "
            f"σ$_r$ = {'/'.join(sr)} m; floor √Σσ$_φ^2$/N$_k$ = {floor:.3g} {unit}; grid {spec.resolution / 1e3:g} km", transform=ax.transAxes,
            ha="center", va="bottom", fontsize=8.5, color="#444444")


def run(args: argparse.Namespace) -> int:
    from ..io.config import load_config

    check_arguments(args)
    cfg = load_config(args.config)
    bounds = parse_grid(args.grid) if args.grid else None
    spec = grid_spec(cfg.network, bounds, args.margin, args.resolution)
    if spec.nx * spec.ny * len(cfg.network) > MAX_NODE_RADARS:
        raise ValueError(f"grid of {spec.nx}×{spec.ny} nodes for {len(cfg.network)} radars is too large "
                         f"(nodes × radars at most {MAX_NODE_RADARS:.0e}): coarsen --resolution")
    path = render_accuracy_map(cfg, args.out, args.config, spec, args.units, args.title, args.dpi)
    print(f"wrote {path} ({spec.nx}×{spec.ny} nodes at {spec.resolution:g} m)")
    return 0
