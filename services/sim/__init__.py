"""The software-in-the-loop simulator: one vehicle, one physics state, both modes.

Consumes: nothing on the bus — it is driven over the vehicle's own interfaces: ``VCU_Command``
CAN frames (socketcan ``vcan0`` when it exists, else slcan on a pseudo-terminal it opens) and
MAVLink 2 from a companion computer or ground station (loopback UDP/TCP), exactly what real
hardware would receive. Produces: ``SIM_CLOCK`` (simulation time, for services on simulated
time), ``SIM_TRUTH`` (VehicleState), simulated sensors ``SIM_GPS``, ``SIM_IMU``,
``SIM_MAGNETOMETER``, ``SIM_BAROMETER``, ``SIM_ULTRASONIC``, ``SIM_VISION`` (static obstacles
the camera sees), ``SIM_AIRSPEED``, and
``SIM_REPORT`` (the pty path, the MAVLink URL, collisions); VCU/MCU/steering status frames on
CAN and ArduPilot-Copter-style telemetry on MAVLink.

Pure cores: ``physics``, ``copter`` (autopilot behaviour), ``sensors``, ``vision``,
``vcu_device``.
Adapters: ``can_endpoint`` (pty/SLCAN, vcan), ``mavlink_autopilot`` (pymavlink).
``simulation`` puts them together without the bus; ``service`` is the bus shell.
"""
