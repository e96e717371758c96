"""``landair``: the command line. Each module of ``landair.commands`` adds its subcommands.

A module named like its subcommand (``plan.py`` adds ``plan``) has ``register(subparsers)``,
which sets ``handler`` (``handler(arguments) -> exit code``) with ``set_defaults``. Only the
module of the subcommand being run is imported, so ``landair status`` does not pay for
numba, OMPL or matplotlib; ``--help`` imports them all to list them.
Errors a user can make print one line naming the problem and exit non-zero.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import landair.commands


def command_names() -> list[str]:
    """The subcommand modules, by name."""
    return sorted(info.name for info in pkgutil.iter_modules(landair.commands.__path__))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand module registered (or just ``only``)."""
    parser = argparse.ArgumentParser(
        prog="landair", description="landair: the autonomy stack of a land-air flying car"
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in command_names():
        if only is None or name == only:
            importlib.import_module(f"landair.commands.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return its exit code."""
    arguments_list = list(sys.argv[1:] if argv is None else argv)
    first = arguments_list[0] if arguments_list else None
    only = first if first in command_names() else None
    arguments = build_parser(only).parse_args(arguments_list)
    return int(arguments.handler(arguments))


if __name__ == "__main__":
    raise SystemExit(main())
