"""The only code that touches zenoh, config files, signals, clocks and processes.

Services build on ``runtime.service.run_service``: it loads the typed config, opens the bus,
installs the signal handlers, declares the liveliness token and heartbeats the status, and
closes everything on the way out.
"""
