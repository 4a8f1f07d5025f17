"""`radar-bias`: the command line. Each subcommand lives in radar_bias_ros/commands/<name>.py.

A command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Errors a user can cause (bad files, bad values) surface as one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "simulate": "simulate",
    "estimate": "estimate",
    "accuracy": "accuracy",
    "accuracy-map": "accuracy_map",
    "replay": "replay",
    "record": "record",
    "import-asterix": "import_asterix",
    "demo": "demo",
}


class UserError(Exception):
    """A problem with the user's input: reported as one line, never a traceback."""


def _load(module: str):
    try:
        return importlib.import_module(f"radar_bias_ros.commands.{module}")
    except ModuleNotFoundError as exc:
        if exc.name == f"radar_bias_ros.commands.{module}":
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="radar-bias", description="Radar azimuth bias estimation (Bedin).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        mod = _load(module)
        if mod is None:
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (UserError, OSError, ValueError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"radar-bias {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
