"""Vehicle bridges: the VCU over CAN and the FCS (flight controller) over MAVLink.

VCU bridge — consumes ``CONTROL_GROUND_COMMAND`` (GroundCommand); sends ``VCU_Command`` CAN
frames (``schemas/vcu.dbc``, E2E protected) at the DBC rate; reads VCU, MCU and steering
status frames and produces ``BRIDGE_GROUND_STATE`` (GroundState). No fresh command within
the timeout -> the stop frame (speed 0, full brake, stop request), reported in the state.

FCS bridge — consumes ``CONTROL_FLIGHT_SETPOINT`` (FlightSetpoint, world ENU) and
``CONTROL_FLIGHT_COMMAND`` (FlightCommand); talks MAVLink 2 to an ArduPilot-Copter-style
autopilot as a companion computer; produces ``BRIDGE_FLIGHT_STATE`` (FlightState, world ENU).
ENU <-> NED conversion is ``landlib.frames`` (shared with the simulated autopilot only).

Pure cores: ``vcu_bridge`` (frames in, frames out), ``fcs_bridge`` (over a small link
interface), ``fcs_commands`` (the flight-command executor). Adapters: ``can_transport``
(python-can), ``mavlink_link`` (pymavlink).
"""
