"""`radar-bias`: the command line. Each subcommand lives in radar_bias_ros/commands/<name>.py.

A command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Errors a user can cause (bad files, bad values) surface as one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
from pathlib import Path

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


# Arguments naming what a command reads, and the commands whose output is a bag directory
# (whose old *.mcap and metadata.yaml --overwrite removes).
INPUT_ARGS = ("bag", "config", "file")
BAG_OUTPUTS = ("estimate", "simulate", "record", "import-asterix")


class UserError(Exception):
    """A problem with the user's input: reported as one line, never a traceback."""


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def check_outputs(args: argparse.Namespace) -> None:
    """UserError when the output path is an input (or, for a bag directory, holds one or lies in
    one): nothing the user gave as input is ever written over or removed."""
    out = getattr(args, "out", None)
    if not isinstance(out, Path):
        return
    for name in INPUT_ARGS:
        inp = getattr(args, name, None)
        if not isinstance(inp, Path):
            continue
        try:
            o, i = out.resolve(), inp.resolve()
        except FileNotFoundError:  # os.getcwd(): the working directory was removed under the shell
            raise UserError("the working directory no longer exists; give absolute paths") from None
        nested = args.command in BAG_OUTPUTS and (o in i.parents or i in o.parents)
        if _same(out, inp) or nested:
            raise UserError(f"the output {out} {'is' if _same(out, inp) else 'overlaps'} the input {inp}; "
                            "choose another output path")


def _load(module: str):
    try:
        return importlib.import_module(f"radar_bias_ros.commands.{module}")
    except ModuleNotFoundError as exc:
        if exc.name == f"radar_bias_ros.commands.{module}":
            return None
        raise


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (argparse prints the usage block first)."""

    def error(self, message: str):
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {text[:300]} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="radar-bias", description="Radar azimuth bias estimation (Bedin).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        mod = _load(module)
        if mod is None:
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


# Options whose value is a list of numbers, often negative (west or south of the origin)
NUMBER_LIST_OPTIONS = ("--at", "--grid", "--true-bias")
_NUMBERS = re.compile(r"^-[0-9.]")


def _join_negative_values(argv: list[str]) -> list[str]:
    """`--at -5000,3000` as `--at=-5000,3000`: argparse would take -5000,3000 for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in NUMBER_LIST_OPTIONS and i + 1 < len(argv) and _NUMBERS.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that a half-written output is removed on the way out."""


def _on_sigterm(signum, frame) -> None:
    raise _Terminated()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    old = signal.signal(signal.SIGTERM, _on_sigterm) if argv is None else None
    try:
        check_outputs(args)
        return int(args._run(args) or 0)
    except _Terminated:
        return 143
    except KeyboardInterrupt:
        return 130
    except (UserError, OSError, ValueError, KeyError, OverflowError, RecursionError, MemoryError) as exc:
        # the last three: a safety net for sizes nothing upstream bounded (a bug, but one line)
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        if isinstance(exc, (RecursionError, MemoryError)):
            msg = f"input too large or too deeply nested ({type(exc).__name__})"
        text = " ".join(str(msg).split())
        print(f"radar-bias {args.command}: error: {text[:600]}", file=sys.stderr)
        return 2
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
