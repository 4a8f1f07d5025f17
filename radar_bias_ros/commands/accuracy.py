"""`radar-bias accuracy`: geometric accuracy of the bias estimate at given points (paper eq. 8).

    radar-bias accuracy --config config/novosibirsk.yaml --at 100000,150000 --at=-50000,20000 [--json]

Points are X,Y in plane Π [m] (a negative X needs the --at=X,Y form). The human output is a
table of √J and √J_k in milliradians and degrees; --json prints the object of interfaces.md
(null for J, J_k and covariance where λ is not observable).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

HELP = "geometric accuracy J = tr P_λλ at points (closed form, paper eq. 8)"


MAX_COORDINATE = 1e7  # [m]


def parse_point(text: str) -> tuple[float, float]:
    """'X,Y' [m] → (x, y); ValueError (one line) when malformed or not finite."""
    parts = text.replace(" ", "").split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--at {text!r}: expected X,Y in metres, e.g. --at 100000,-25000") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"--at {text!r}: coordinates must be finite")
    if max(abs(x), abs(y)) > MAX_COORDINATE:  # the tangent plane means nothing that far (r² overflows)
        raise ValueError(f"--at {text!r}: coordinates must be within ±{MAX_COORDINATE / 1e3:g} km")
    return x, y


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path, help="network parameter file (interfaces.md)")
    p.add_argument("--at", action="append", required=True, metavar="X,Y",
                   help="query point in plane Π [m], x east, y north; repeat for more (negative X: --at=-5000,0)")
    p.add_argument("--json", action="store_true", help="print one JSON object (interfaces.md)")


def evaluate(network, points: np.ndarray) -> dict:
    """The interfaces.md object for points (n, 2) [m]: J, J_k, P_λλ by eq. 8; None where not observable."""
    from ..core.closed_form import accuracy, closed_form_covariance

    acc, per = accuracy(network, points)
    cov, observable = closed_form_covariance(network, points)
    out = []
    for k, (x, y) in enumerate(points):
        ok = bool(observable[k]) and math.isfinite(acc[k])
        out.append({"x": float(x), "y": float(y),
                    "accuracy": float(acc[k]) if ok else None,
                    "per_radar": [float(v) if ok and math.isfinite(v) else None for v in per[k]],
                    "covariance": cov[k].tolist() if ok else None})
    return {"radar_ids": list(network.radar_ids), "points": out}


def _root(v: float | None, scale: float) -> str:
    return "—" if v is None else f"{math.sqrt(v) * scale:.{4 if scale > 100 else 5}f}"


def table(result: dict) -> str:
    """Readable table: √J and √J_k [mrad], √J [deg]; 'not observable' rows."""
    ids = result["radar_ids"]
    width = max(9, *(len(i) + 2 for i in ids))
    head = f"{'x [km]':>10} {'y [km]':>10}{'√J [mrad]':>12}{'√J [deg]':>11}" + "".join(f"{i:>{width}}" for i in ids)
    lines = ["geometric accuracy of the azimuth-bias estimate (paper eq. 8); per radar: √J_k [mrad]", head]
    for p in result["points"]:
        row = f"{p['x'] / 1e3:>10.3f} {p['y'] / 1e3:>10.3f}"
        if p["accuracy"] is None:
            why = ("one radar cannot tell its bias from the track" if len(ids) == 1
                   else "u = 0: collinear sites or a point on a site")
            row += f"   not observable here ({why})"
        else:
            row += f"{_root(p['accuracy'], 1e3):>12}{_root(p['accuracy'], 180 / math.pi):>11}"
            row += "".join(f"{_root(v, 1e3):>{width}}" for v in p["per_radar"])
        lines.append(row)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ..io.config import load_config

    points = np.array([parse_point(a) for a in args.at], dtype=float).reshape(-1, 2)
    result = evaluate(load_config(args.config).network, points)
    print(json.dumps(result, allow_nan=False) if args.json else table(result))
    return 0
