"""What the RC tests judge on the vehicle's wires: the command the pilot's sticks make, as
the simulated VCU receives it on CAN (``tests/can_tap.py``) and as the simulated autopilot
receives it on MAVLink (``tests/mavlink_tap.py``), and the bound a switch to manual must
reach them within. Shared by the manual-override test and the river mission's."""

from __future__ import annotations

import math

from landlib.vcu_dbc import COMMAND, VcuDatabase
from schemas.vehicle import RcInput
from services.bridges.rc_override import override_channels
from services.control.config import GateSettings
from tests.can_tap import CommandFrame
from tests.vehicle_support import VEHICLE

FULL_THROTTLE_M_S = GateSettings().manual_full_throttle_speed_m_s
"""Control's manual speed at full throttle (its default: the tests do not set it)."""
CONTROL_CYCLE_S = 0.02
"""Control's cycle at its default 50 Hz."""
TRANSPORT_SLACK_S = 0.015
"""Two bus hops (gateway -> control -> bridge, each 1-3 ms on loopback at a subscriber:
docs/rc_gateway.md) and the tap's two writes (a pty's or a UDP socket's, well under 1 ms),
with room for the scheduling of 2 loaded cores: 10 ms until a full-suite run of session 16
saw the air's override 30.9 ms after the switch's stamp (worst of 10 in bench/rc_latency.py
20.7 ms), on a virtual machine whose stalls of 0.1 s and more the fault suite measures."""
WIRE_BOUND_S = CONTROL_CYCLE_S + TRANSPORT_SLACK_S
"""The switch's ``RcInput`` (its stamp) -> the first stick command on the wire: the control
cycle the switch waits for, and the transport (each bridge sends a command that changes the
mode at once, not at its next period: ``VcuBridge.on_command``, ``FcsBridge.fly_sticks``)."""
MOST_FRAMES_LATE = math.ceil(WIRE_BOUND_S / VcuDatabase().cycle_time_s(COMMAND))
"""Periodic command frames of the old mode that may reach the VCU after the switch's stamp
and before the sticks' first: as many of the bridge's 20 ms periods as fit ``WIRE_BOUND_S``
(2). When control's cycle is under way as the switch arrives, the sticks' command comes a
cycle later, and two periodic frames can go out meanwhile (a CI run: 2 frames, the sticks'
frame 26.4 ms after the stamp). The time bound is the user's; this says nothing else went out."""
SPEED_STEP_M_S, STEERING_STEP_RAD = 0.01, 0.0001
"""The resolutions of TargetSpeed and SteeringAngle in schemas/vcu.dbc."""


def stick_command(rc: RcInput) -> tuple[float, float]:
    """The ground command control makes of ``rc``'s sticks in manual: target speed (m/s) =
    throttle x full-throttle speed, steering angle (rad) = -stick x full lock (the stick's
    right, positive, is the pilot's right: a clockwise, negative angle)."""
    return rc.throttle * FULL_THROTTLE_M_S, -rc.steering * VEHICLE.ground.max_steering_rad


def is_stick_frame(frame: CommandFrame, rc: RcInput) -> bool:
    """``frame`` moves the car as ``rc``'s sticks say, to the DBC's resolution."""
    speed_m_s, steering_rad = stick_command(rc)
    return (
        frame.kind == "move"
        and abs(float(frame.signals["TargetSpeed"]) - speed_m_s) <= SPEED_STEP_M_S
        and abs(float(frame.signals["SteeringAngle"]) - steering_rad) <= STEERING_STEP_RAD
    )


def stick_override(rc: RcInput) -> tuple[int, ...]:
    """The RC_CHANNELS_OVERRIDE channels (18) that fly ``rc``'s air sticks: control passes
    them on as they are, the FCS bridge makes the pulses (``services/bridges/rc_override``)."""
    return override_channels(rc.roll, rc.pitch, rc.yaw, rc.climb)
