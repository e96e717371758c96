"""RC gateway: the land-air remote's receiver, one transmitter for the ground and the air.

Consumes: one input chosen by config, each on its own transport: an SBUS receiver on a
serial port or pty (``landlib.sbus``), MAVLink RC_CHANNELS / RC_CHANNELS_OVERRIDE /
MANUAL_CONTROL on a pymavlink link (``mavlink_input``), or the ground station's UDP stream
(``ground_stream``, stale and replayed packets rejected).
Produces: ``rc_gateway/input`` (``RcInput``: mapped sticks, switches, link quality, source)
at its rate, as loss (``is_signal_ok`` False, neutral sticks) when the RC is lost (``gateway``).

Core modules are pure (``frames``, ``mapping``, ``gateway``, ``ground_stream``); ``inputs``
owns the transports' threads; ``service`` is the only bus code. ``transmitter`` is the
virtual transmitter for tests and the simulator; ``sticks``, ``keyboard`` (pure),
``terminal`` and ``gamepad`` are its live inputs for ``landair rc``. docs/rc_gateway.md has
the details.
"""
