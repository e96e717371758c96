"""The ``landair`` command line: one subcommand module per area under ``landair.commands``.

This package is the top layer: it may import services' pure cores (to plan on a world file,
say) because it is an entry point, not a service.
"""
