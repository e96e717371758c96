"""The trajectory evaluation node: collision, dynamic limits and cost of one candidate.

Checks run from the samples alone (not from the generator's internals), so they catch what
generation got wrong: limits from finite differences of the sampled velocities, collisions of
the vehicle's yawed box with FCL at every sample. A grid broad phase skips FCL where the box's
bounding sphere is certainly clear of every obstacle cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from landlib.energy import air_power_w, ground_power_w, hover_power_w
from landlib.frames import wrap_angle
from schemas.objects import TrackedObject
from schemas.planning import MotionIndices
from schemas.vehicle_description import VehicleDescription
from services.trajectory.aliases import FloatArray
from services.trajectory.candidates import AIRBORNE_HEIGHT_M, Candidate, Context
from services.trajectory.config import TrajectorySettings
from services.trajectory.fcl_adapter import CollisionModel
from services.trajectory.occupancy import body_sphere_radius_m, sample_clearance

MOVING_COLLISION = "with moving object"
"""What a collision reason says when it is a moving object's predicted volume."""
STEERING_SPAN_SAMPLES = 4
"""Samples the steering rate is estimated over (0.4 s at the default sample period): an even
span, since the aliasing of the dense path alternates from one sample to the next."""


@dataclass(frozen=True)
class MovingObstacle:
    """A predicted moving object (one of perception's tracks): spheres, centres (m) and radii
    (m), at stamps (s, the motion indices' clock, increasing), and the velocity (m/s) it is
    carried on at past the last stamp."""

    name: str
    stamps_s: FloatArray
    positions_m: FloatArray
    radii_m: FloatArray
    velocity_m_s: FloatArray

    @classmethod
    def of_track(cls, track: TrackedObject) -> MovingObstacle:
        """The obstacle of ``track`` (its predictions stamped on the indices' clock)."""
        return cls(
            f"{track.kind} {track.track_id}",
            np.array([item.stamp_s for item in track.predictions]),
            np.array([item.position_m for item in track.predictions]),
            np.array([item.radius_m for item in track.predictions]),
            np.array(track.velocity_m_s),
        )

    def at(
        self, times_s: FloatArray, growth_m_s: float, max_growth_m: float
    ) -> tuple[FloatArray, FloatArray]:
        """Centres (m) and radii (m) at ``times_s``: interpolated between the predictions,
        the first one before them; past the horizon carried on at the velocity, the radius
        growing by ``growth_m_s`` per second past it, at most by ``max_growth_m``."""
        stamps, last = self.stamps_s, self.stamps_s[-1]
        centres = np.column_stack(
            [np.interp(times_s, stamps, self.positions_m[:, axis]) for axis in range(3)]
        )
        radii = np.interp(times_s, stamps, self.radii_m)
        beyond = np.maximum(times_s - last, 0.0)
        centres = centres + beyond[:, None] * self.velocity_m_s
        radii = radii + np.minimum(growth_m_s * beyond, max_growth_m)
        return centres, radii


@dataclass(frozen=True)
class Evaluation:
    """How a candidate fared: verdict ("feasible", "collision", "limit"), reason, cost terms."""

    verdict: str
    reason: str = ""
    cost: float | None = None
    cost_terms: dict[str, float] = field(default_factory=dict)
    segment: int | None = None
    """Index of the segment where the candidate failed, when known."""


@dataclass
class CollisionCounter:
    """Poses checked so far (grid broad phase plus FCL), for throughput reports."""

    poses: int = 0
    fcl_calls: int = 0


def first_collision(
    candidate: Candidate,
    context: Context,
    model: CollisionModel,
    moving: list[MovingObstacle],
    start_time_s: float,
    counter: CollisionCounter,
) -> tuple[str, int] | None:
    """The first collision along ``candidate`` (reason, sample index), or None when clear."""
    grid = context.grid
    resolution = grid.resolution_m
    half_height = 0.5 * context.vehicle.body.height_m
    centres = candidate.position_m + np.array([0.0, 0.0, half_height])
    sphere = body_sphere_radius_m(context.vehicle)
    clearance = sample_clearance(context.clearance.air, resolution, centres)
    # Distance from a point to an obstacle cell's surface is at least the clearance minus
    # 1.24 cells (both cells' half diagonals less the half cell already subtracted).
    is_near = clearance - 1.24 * resolution <= sphere
    counter.poses += len(centres)
    for index in np.flatnonzero(is_near):
        counter.fcl_calls += 1
        if model.collides(candidate.position_m[index], float(candidate.yaw_rad[index])):
            return _at("collision", candidate, int(index), "with an obstacle")
    ground = np.flatnonzero(~candidate.is_air)
    if len(ground):
        cells = np.floor(candidate.position_m[ground, :2] / resolution).astype(int)
        inside = np.all((cells >= 0) & (cells < np.array(grid.shape[:2])), axis=1)
        drivable = np.zeros(len(ground), dtype=bool)
        drivable[inside] = grid.drivable[cells[inside, 0], cells[inside, 1]]
        if not drivable.all():
            return _at(
                "collision", candidate, int(ground[np.argmin(drivable)]), "off drivable ground"
            )
    return first_moving_collision(candidate, context, model, moving, start_time_s, counter)


def first_moving_collision(
    candidate: Candidate,
    context: Context,
    model: CollisionModel,
    moving: list[MovingObstacle],
    start_time_s: float,
    counter: CollisionCounter,
) -> tuple[str, int] | None:
    """The first sample of ``candidate`` inside a moving object's predicted volume (reason,
    sample index), or None when clear; the time of sample t is ``start_time_s + t``."""
    settings = context.settings
    centres = candidate.position_m + np.array([0.0, 0.0, 0.5 * context.vehicle.body.height_m])
    sphere = body_sphere_radius_m(context.vehicle)
    for obstacle in moving:
        predicted, radius = obstacle.at(
            start_time_s + candidate.time_s,
            settings.moving_object_growth_m_s,
            settings.moving_object_max_growth_m,
        )
        distance = np.linalg.norm(predicted - centres, axis=1)
        for index in np.flatnonzero(distance <= sphere + radius):
            counter.fcl_calls += 1
            if model.collides_with_sphere(
                candidate.position_m[index],
                float(candidate.yaw_rad[index]),
                predicted[index],
                float(radius[index]),
            ):
                return _at(
                    "collision", candidate, int(index), f"{MOVING_COLLISION} {obstacle.name}"
                )
    return None


def _at(kind: str, candidate: Candidate, index: int, what: str) -> tuple[str, int]:
    x, y, z = candidate.position_m[index]
    reason = f"{kind} at t={candidate.time_s[index]:.1f} s ({x:.1f}, {y:.1f}, {z:.1f}) {what}"
    return reason, index


def limit_violation(
    candidate: Candidate,
    indices: MotionIndices,
    settings: TrajectorySettings,
    vehicle: VehicleDescription,
) -> tuple[str, int] | None:
    """The first limit of ``vehicle`` or of the segments the samples exceed (with the
    settings' tolerance): reason, sample index."""
    slack = 1.0 + settings.timing.check_tolerance
    ground = vehicle.ground
    air = vehicle.air
    time_s = candidate.time_s
    velocity = candidate.velocity_m_s
    is_air = candidate.is_air
    segment_limits = np.array([segment.speed_limit_m_s for segment in indices.segments])
    limit_at = segment_limits[candidate.segment_index]
    horizontal = np.hypot(velocity[:, 0], velocity[:, 1])
    checks: list[tuple[str, FloatArray, FloatArray]] = []
    on_ground = ~is_air
    checks.append(
        ("ground speed", horizontal * on_ground, np.minimum(limit_at, ground.max_speed_m_s))
    )
    checks.append(
        (
            "air horizontal speed",
            horizontal * is_air,
            np.minimum(limit_at, air.max_horizontal_speed_m_s),
        )
    )
    checks.append(
        (
            "climb speed",
            np.maximum(velocity[:, 2], 0.0),
            np.full(len(time_s), air.max_climb_speed_m_s),
        )
    )
    checks.append(
        (
            "descent speed",
            np.maximum(-velocity[:, 2], 0.0),
            np.full(len(time_s), air.max_descent_speed_m_s),
        )
    )
    step = np.diff(time_s)
    same_mode = is_air[1:] == is_air[:-1]
    both_ground = same_mode & ~is_air[1:]
    both_air = same_mode & is_air[1:]
    acceleration = np.diff(velocity, axis=0) / step[:, None]
    speed_change = np.diff(np.linalg.norm(velocity, axis=1)) / step
    checks.append(
        (
            "ground acceleration",
            np.maximum(speed_change, 0.0) * both_ground,
            np.full(len(step), ground.max_acceleration_m_s2),
        )
    )
    checks.append(
        (
            "ground deceleration",
            np.maximum(-speed_change, 0.0) * both_ground,
            np.full(len(step), ground.max_deceleration_m_s2),
        )
    )
    checks.append(
        (
            "air horizontal acceleration",
            np.hypot(acceleration[:, 0], acceleration[:, 1]) * both_air,
            np.full(len(step), air.max_horizontal_acceleration_m_s2),
        )
    )
    checks.append(
        (
            "air vertical acceleration",
            np.abs(acceleration[:, 2]) * both_air,
            np.full(len(step), air.max_vertical_acceleration_m_s2),
        )
    )
    if len(step) > 1:
        jerk = np.diff(acceleration, axis=0) / (0.5 * (step[1:] + step[:-1]))[:, None]
        triple_air = both_air[1:] & both_air[:-1]
        checks.append(
            (
                "air jerk",
                np.linalg.norm(jerk, axis=1) * triple_air,
                np.full(len(jerk), air.max_jerk_m_s3),
            )
        )
    distance = np.linalg.norm(np.diff(candidate.position_m[:, :2], axis=0), axis=1)
    yaw_change = np.abs(wrap_angle(np.diff(candidate.yaw_rad)))
    moving = both_ground & (distance > 0.05)
    curvature = np.where(moving, yaw_change / np.maximum(distance, 1e-9), 0.0)
    checks.append(
        ("ground curvature", curvature, np.full(len(step), 1.0 / vehicle.min_turning_radius_m))
    )
    mean_speed = 0.5 * (horizontal[1:] + horizontal[:-1])
    checks.append(
        (
            "ground lateral acceleration",
            (yaw_change / step) * mean_speed * both_ground,
            np.full(len(step), ground.max_lateral_acceleration_m_s2),
        )
    )
    span = STEERING_SPAN_SAMPLES
    if len(step) > span:
        # Over a few samples, not one: at low speed consecutive samples lie closer together
        # than the dense path's points, and one-sample differences alias its steps.
        steering = np.arctan(vehicle.body.wheelbase_m * curvature)
        elapsed = time_s[span + 1 :] - time_s[1:-span]
        steering_rate = np.abs(steering[span:] - steering[:-span]) / elapsed
        valid = moving[span:] & moving[:-span]
        checks.append(
            (
                "ground steering rate",
                steering_rate * valid,
                np.full(len(steering_rate), ground.max_steering_rate_rad_s),
            )
        )
    for name, values, limits in checks:
        over = values > limits * slack
        if over.any():
            index = int(np.argmax(over))
            return (
                f"limit exceeded: {name} {values[index]:.2f} > {limits[index]:.2f} "
                f"at t={time_s[index]:.1f} s",
                index,
            )
    return None


def cost_terms(candidate: Candidate, context: Context) -> dict[str, float]:
    """Raw cost terms: time (s), energy (MJ), integrated squared jerk, clearance deficit (m·s).

    The energy is the one model of ``landlib.energy`` (the one decision estimates with)
    integrated over the sample intervals: ground power from the speed and its rate, air power
    from the velocity and acceleration vectors, each interval in the mode of its later sample;
    plus the rotors' spin-up on the ground before each take-off and spin-down after each
    landing at hover power, as ``takeoff_estimate`` / ``landing_estimate`` count them.
    """
    vehicle = context.vehicle
    time_s = candidate.time_s
    step = np.diff(time_s)
    velocity = candidate.velocity_m_s
    speed = np.linalg.norm(velocity, axis=1)
    middle_speed = 0.5 * (speed[1:] + speed[:-1])
    safe_step = np.maximum(step, 1e-9)
    is_air = candidate.is_air[1:]
    vector_acceleration = np.diff(velocity, axis=0) / safe_step[:, None]
    ground_power = ground_power_w(vehicle, middle_speed, np.diff(speed) / safe_step)
    air_power = air_power_w(vehicle, 0.5 * (velocity[1:] + velocity[:-1]), vector_acceleration)
    energy_j = float(np.sum(np.where(is_air, air_power, ground_power) * step))
    takeoffs, landings = _takeoffs_and_landings(candidate)
    energy_j += (takeoffs + landings) * hover_power_w(vehicle) * vehicle.air.spin_up_s
    jerk_integral = 0.0
    if len(step) > 1:
        jerk = np.diff(vector_acceleration, axis=0) / safe_step[1:, None]
        same = (candidate.is_air[2:] == candidate.is_air[1:-1]) & (
            candidate.is_air[1:-1] == candidate.is_air[:-2]
        )
        jerk_integral = float(np.sum(np.sum(jerk**2, axis=1) * step[1:] * same))
    centres = candidate.position_m + np.array([0.0, 0.0, 0.5 * vehicle.body.height_m])
    clearance = sample_clearance(context.clearance.air, context.grid.resolution_m, centres)
    body_clearance = np.maximum(clearance - 0.5 * vehicle.body.width_m, 0.0)
    deficit = np.maximum(context.settings.cost.clearance_target_m - body_clearance, 0.0)
    return {
        "time_s": float(time_s[-1]),
        "energy_mj": energy_j / 1e6,
        "jerk_m2_s5": jerk_integral,
        "clearance_deficit_m_s": float(np.sum(0.5 * (deficit[1:] + deficit[:-1]) * step)),
    }


def _takeoffs_and_landings(candidate: Candidate) -> tuple[int, int]:
    """How many flights of ``candidate`` leave the ground and how many end on it."""
    is_air = candidate.is_air.astype(int)
    starts = np.flatnonzero(np.diff(np.concatenate([[0], is_air])) == 1)
    ends = np.flatnonzero(np.diff(np.concatenate([is_air, [0]])) == -1)
    height = candidate.position_m[:, 2]
    return (
        int(np.sum(height[starts] < AIRBORNE_HEIGHT_M)),
        int(np.sum(height[ends] < AIRBORNE_HEIGHT_M)),
    )


def weighted_cost(terms: dict[str, float], settings: TrajectorySettings) -> float:
    """The scalar cost the candidates are ranked by."""
    weights = settings.cost
    return (
        weights.time_per_s * terms["time_s"]
        + weights.energy_per_mj * terms["energy_mj"]
        + weights.jerk * terms["jerk_m2_s5"]
        + weights.clearance * terms["clearance_deficit_m_s"]
    )


def evaluate(
    candidate: Candidate,
    indices: MotionIndices,
    context: Context,
    model: CollisionModel,
    moving: list[MovingObstacle],
    counter: CollisionCounter,
) -> Evaluation:
    """Check limits, then collisions, then score: the evaluation node's verdict."""
    settings = context.settings
    terms = cost_terms(candidate, context)
    cost = weighted_cost(terms, settings)
    violation = limit_violation(candidate, indices, settings, context.vehicle)
    if violation is not None:
        reason, index = violation
        return Evaluation("limit", reason, cost, terms, int(candidate.segment_index[index]))
    collision = first_collision(candidate, context, model, moving, indices.stamp_s, counter)
    if collision is not None:
        reason, index = collision
        return Evaluation("collision", reason, cost, terms, int(candidate.segment_index[index]))
    return Evaluation("feasible", "", cost, terms)
