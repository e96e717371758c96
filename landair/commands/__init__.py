"""Subcommands of ``landair``: each module has ``register(subparsers)``."""
