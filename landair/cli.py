"""``landair``: the command line. Each module of ``landair.commands`` adds its subcommands.

A subcommand sets ``handler`` (``handler(arguments) -> exit code``) with ``set_defaults``.
Errors a user can make print one line naming the problem and exit non-zero.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from collections.abc import Sequence

import landair.commands


def build_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand module registered."""
    parser = argparse.ArgumentParser(prog="landair", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_info in sorted(pkgutil.iter_modules(landair.commands.__path__), key=str):
        module = importlib.import_module(f"landair.commands.{module_info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return its exit code."""
    arguments = build_parser().parse_args(argv)
    return int(arguments.handler(arguments))


if __name__ == "__main__":
    raise SystemExit(main())
