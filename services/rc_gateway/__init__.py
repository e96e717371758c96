"""RC gateway: the land-air remote's receiver, one transmitter for the ground and the air.

Consumes: one input chosen by config, each on its own transport: an SBUS receiver on a
serial port or pty (``landlib.sbus``), MAVLink RC_CHANNELS / RC_CHANNELS_OVERRIDE /
MANUAL_CONTROL on a pymavlink link (``mavlink_input``), or the ground station's UDP stream
(``ground_stream``, stale and replayed packets rejected); with ``ground_stream_overrides`` the
ground station's stream beside the chosen input, its sticks taking over while it is heard
(``override``).
Produces: ``rc_gateway/input`` (``RcInput``: mapped sticks, switches, link quality, source)
at its rate, as loss (``is_signal_ok`` False, neutral sticks) when the RC is lost (``gateway``);
``rc_gateway/ground_stream`` (where its ground stream listens) once a second when it has one.

Core modules are pure (``frames``, ``mapping``, ``gateway``, ``ground_stream``, ``override``);
the wire formats the transmitters share are in ``landlib`` (``sbus``, ``ground_rc``,
``rc_channels``); ``inputs``
owns the transports' threads; ``service`` is the only bus code. ``transmitter`` is the
virtual transmitter for tests and the simulator; ``sticks``, ``keyboard`` (pure),
``terminal`` and ``gamepad`` are its live inputs for ``landair rc``. docs/rc_gateway.md has
the details.
"""
