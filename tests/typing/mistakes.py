"""Deliberate mistakes that mypy must reject (``tests/unit/test_typing.py`` runs it on this
file and expects exactly the errors marked ``# error: <code>`` on their lines). Never run."""

from schemas.planning import PlanRequest
from schemas.vehicle import GroundCommand
from services.control.config import ControlConfig
from services.trajectory.config import TrajectorySettings

GroundCommand(stamp_s="now", target_speed_m_s=1.0, steering_angle_rad=0.0)  # error: arg-type
GroundCommand(stamp_s=1.0, target_sped_m_s=1.0, steering_angle_rad=0.0)  # error: call-arg
GroundCommand(1.0, 1.0, 0.0)  # error: call-arg
command = GroundCommand(stamp_s=1.0, target_speed_m_s=1.0, steering_angle_rad=0.0)
command.stamp_s = 2.0  # error: misc
PlanRequest(start_m=(0.0, 0.0), goal_m=(1.0, 1.0, 0.0))  # error: arg-type
ControlConfig(ground_rate_hz="fast")  # error: arg-type
ControlConfig(vehicle_id=7)  # error: arg-type
TrajectorySettings(planer=None)  # error: call-arg
speed: str = command.target_speed_m_s  # error: assignment
