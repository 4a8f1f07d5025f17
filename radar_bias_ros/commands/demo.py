"""`radar-bias demo`: synthetic radars, the live estimator and the accuracy server together.

Starts the three nodes as processes over DDS (loopback only unless ROS_AUTOMATIC_DISCOVERY_RANGE
says otherwise), follows `bias_estimate` and `true_bias`, shows a live table of λ̂_k ± σ_k
against the truth, and on exit (the simulated duration elapsed, or Ctrl-C) writes the
convergence plot and the accuracy map into --out.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


HELP = "run synthetic radars, the estimator and the accuracy server live; plot the convergence"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path, help="network parameter file")
    p.add_argument("--duration", type=float, default=1800.0, help="simulated seconds [default 1800]")
    p.add_argument("--time-scale", type=float, default=30.0, help="simulated seconds per wall second")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for the pictures")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--biases", choices=["realistic", "config"], default="realistic",
                   help="true range biases, gains and time biases of the synthetic radars: 'realistic' "
                        "(b 150, -100, 200, -150 m; g 1, -2, 0.5, 2 ·10⁻⁴; τ 0.5, -0.3, 0.8, 0 s, cycled over "
                        "the radars) or 'config' (synthetic_radars true_range_bias, ... of the file)")


def run(args: argparse.Namespace) -> int:
    from ..io.config import load_config
    from .demo_live import DemoSession

    cfg = load_config(args.config)  # fail fast, with one line, on a bad file
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    args.out.mkdir(parents=True, exist_ok=True)
    session = DemoSession(args.config, cfg, args)
    try:
        session.run()
    except KeyboardInterrupt:
        print("\ninterrupted: writing what was seen so far", file=sys.stderr)
    finally:
        session.stop()
    paths = session.write_pictures(args.out)
    for path in paths:
        print(f"wrote {path}")
    return 0
