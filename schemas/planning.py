"""Messages of planning: plan requests and results (decision), motion indices, trajectories."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from schemas.base import Angle, Message, Name, NonNegative, Positive, Stamp, Text, Vector3
from schemas.objects import TrackedObject
from schemas.vehicle import FailsafeKind

Mode = Literal["drive", "fly"]
"""How the vehicle moves along a segment: on its wheels or on its rotors."""

MAX_NO_GO_AREAS = 32
"""The most no-go areas a plan request or a mission may carry (each costs a rasterisation)."""


class NoGoArea(Message, frozen=True, kw_only=True):
    """An axis-aligned box from ``min_m`` to ``max_m`` (m, world frame) the vehicle keeps
    out of, on its wheels and in the air: planned around like a building (inflated by the
    vehicle's radius and the clearance alike). The operator draws them on the ground
    station's page; a plan or mission with one outside the map is refused (``bad_no_go_area``).
    """

    min_m: Vector3
    max_m: Vector3

    def __post_init__(self) -> None:
        for axis, (low, high) in enumerate(zip(self.min_m, self.max_m, strict=True)):
            if not high > low:
                raise ValueError(
                    f"no-go area: max_m[{axis}] = {high} must exceed min_m[{axis}] = {low}"
                )


NoGoAreas = Annotated[list[NoGoArea], msgspec.Meta(max_length=MAX_NO_GO_AREAS)]


class PlanRequest(Message, frozen=True, kw_only=True):
    """A request to ``decision/plan``: plan a hybrid path from ``start_m`` to ``goal_m``.

    ``world`` is an inline world document (``schemas.world.World`` as JSON object) to plan on
    instead of the live map. ``parameters`` overrides decision's search parameters by dotted
    name (e.g. ``{"search.takeoff_threshold": 40}``); unknown names are errors.
    ``no_go_areas``: boxes the path keeps out of, on the live map or the inline world.
    """

    start_m: Vector3
    goal_m: Vector3
    world: dict[str, Any] | None = None
    parameters: dict[str, Any] = {}
    request_id: Name | None = None
    no_go_areas: NoGoAreas = []


class Segment(Message, frozen=True, kw_only=True):
    """One stretch of a path in one mode; ``points_m`` are node positions, world metres."""

    mode: Mode
    points_m: Annotated[list[Vector3], msgspec.Meta(min_length=1)]
    length_m: NonNegative
    speed_limit_m_s: Positive


class PathLength(Message, frozen=True, kw_only=True):
    """Path length split by mode (m)."""

    drive_m: NonNegative
    fly_m: NonNegative


class PlanResult(Message, frozen=True, kw_only=True):
    """The hybrid path of claim 1 s4, with its costs and the search statistics.

    ``budget_hit`` is set (with ``status`` "budget") when the search ran out of nodes or time.
    """

    status: Literal["ok", "budget"]
    segments: list[Segment]
    takeoff_points_m: list[Vector3]
    landing_points_m: list[Vector3]
    length_m: PathLength
    energy_j: NonNegative
    duration_s: NonNegative
    expanded_nodes: Annotated[int, msgspec.Meta(ge=0)]
    planning_time_s: NonNegative
    planner: Name = "hybrid"
    request_id: Name | None = None


class MotionIndices(Message, frozen=True, kw_only=True):
    """Decision's order to trajectory (claim 1): the segments to realise, round by round.

    ``round`` counts re-issues after "no feasible trajectory" verdicts (0 = first).
    ``clearance_m`` is the extra clearance the candidates must keep; ``forbidden_segments``
    lists indices of segments of the previous round that failed. ``world`` is an inline world
    document to check against instead of the live map (as in ``PlanRequest``);
    ``time_budget_s`` caps trajectory's planning time for this round (its config otherwise).
    ``start_yaw_rad`` is the vehicle's heading at the start (rad, ENU, from east), which the
    first drive curve leaves along (a car cannot start across its heading); None when the
    indices are not for the vehicle where it stands (a plan query): then the start velocity's
    direction, or the first segment's. ``moving_objects``: perception's tracks (predicted
    positions on the clock of ``stamp_s``) whose predicted volumes the candidates must keep
    out of; decision passes on the newest ones. ``no_go_areas``: the mission's no-go boxes,
    which the candidates must keep out of as out of buildings.
    """

    plan_id: Name
    round: Annotated[int, msgspec.Meta(ge=0, le=100)]
    segments: Annotated[list[Segment], msgspec.Meta(min_length=1)]
    takeoff_points_m: list[Vector3]
    landing_points_m: list[Vector3]
    clearance_m: NonNegative = 0.0
    forbidden_segments: list[Annotated[int, msgspec.Meta(ge=0)]] = []
    start_velocity_m_s: Vector3 = (0.0, 0.0, 0.0)
    stamp_s: Stamp = 0.0
    world: dict[str, Any] | None = None
    time_budget_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] | None = None
    start_yaw_rad: Angle | None = None
    moving_objects: Annotated[list[TrackedObject], msgspec.Meta(max_length=1000)] = []
    no_go_areas: NoGoAreas = []


class TrajectorySample(Message, frozen=True, kw_only=True):
    """One sample of a time-parametrised trajectory (world frame)."""

    t_s: NonNegative
    position_m: Vector3
    velocity_m_s: Vector3
    yaw_rad: Annotated[float, msgspec.Meta(ge=-7.0, le=7.0)]
    mode: Mode


class CandidateSummary(Message, frozen=True, kw_only=True):
    """How one candidate fared: planner, cost terms, verdict and the reason if rejected.

    ``is_blocked_by_moving_object``: its collision is with a moving object's predicted
    volume, and no wait along its path cleared it (it may clear later: decision waits)."""

    planner: Name
    verdict: Literal["feasible", "collision", "limit", "timeout", "failed"]
    reason: Text = ""
    cost: NonNegative | None = None
    cost_terms: dict[str, float] = {}
    is_blocked_by_moving_object: bool = False


class Trajectory(Message, frozen=True, kw_only=True):
    """A time-parametrised trajectory: trajectory's winner, and what decision commits."""

    plan_id: Name
    samples: Annotated[list[TrajectorySample], msgspec.Meta(min_length=1)]
    stamp_s: Stamp
    energy_j: NonNegative | None = None
    """Electric energy (J) the trajectory needs by the vehicle's energy model (spin-up and
    spin-down included), as trajectory's evaluation estimated it; None if not estimated."""


LegIndex = Annotated[int, msgspec.Meta(ge=0, le=99)]
"""A mission's leg: the index of the waypoint it goes to (a mission has at most 100)."""


class CommittedTrajectory(Message, frozen=True, kw_only=True):
    """Decision's authorisation of a trajectory ([0057]): the one control is to follow.

    Published by decision on ``decision/trajectory`` once trajectory has accepted a leg's
    motion indices. ``mission_id`` and ``leg_index`` name the mission and its leg (the
    trajectory's ``plan_id`` is ``<mission_id>.<leg_index>``); ``stamp_s`` is when decision
    committed it (decision's clock, s). ``decision/committed`` returns the same message for
    as long as decision stands behind it.
    """

    mission_id: Name
    leg_index: LegIndex
    trajectory: Trajectory
    stamp_s: Stamp


class CommitQuery(Message, frozen=True, kw_only=True):
    """A request to ``decision/committed``: decision's current commit for this mission's leg."""

    mission_id: Name
    leg_index: LegIndex


class TrajectoryResult(Message, frozen=True, kw_only=True):
    """Reply of ``trajectory/generate``: the winner, or verdict "none" with every reason.

    ``reason`` says in one sentence why the verdict is "none" (round limit reached, start in
    collision, no feasible candidate); each candidate's own reason is in its summary.
    """

    verdict: Literal["ok", "none"]
    trajectory: Trajectory | None
    candidates: list[CandidateSummary]
    round: Annotated[int, msgspec.Meta(ge=0)]
    planning_time_s: NonNegative
    reason: Text = ""
    failed_segment: Annotated[int, msgspec.Meta(ge=0)] | None = None
    """Index of the motion-indices segment no candidate could realise, when one is to blame."""


class Mission(Message, frozen=True, kw_only=True):
    """A mission from the ground station: visit ``waypoints_m`` in order, then stop, keeping
    out of ``no_go_areas`` in every leg, return and landing (a mission sent while another
    runs replaces it: that is how the ground station re-plans with a new no-go area)."""

    mission_id: Name
    waypoints_m: Annotated[list[Vector3], msgspec.Meta(min_length=1, max_length=100)]
    world: dict[str, Any] | None = None
    no_go_areas: NoGoAreas = []


class MissionReply(Message, frozen=True, kw_only=True):
    """Reply of ``gcs/mission``: accepted with the plan, or refused (as an error reply)."""

    mission_id: Name
    accepted: bool
    detail: Text = ""


class TaskCommand(Message, frozen=True, kw_only=True):
    """Tell decision what became of the current task, with the reason.

    ``terminate``: a manual takeover ended it; ``replan``: the vehicle deviated, plan the leg
    again from where it is; ``abort``: control aborted the leg to its safe state (stuck,
    collision, tracking error, stale feedback): re-plan from where the vehicle is, or fail the
    mission with the reason; ``return``: a failsafe (battery low) asks for a plan back to the
    mission's start; ``land``: a failsafe in the air asks for a plan to the nearest safe
    landing point; ``resume``: the operator asked for autonomy again after a manual takeover
    ended the mission: plan its current leg from where the vehicle is now and commit it.
    ``failsafe`` names the failsafe behind an abort, return or land (None: none, or unknown).
    """

    action: Literal["terminate", "replan", "abort", "return", "land", "resume"]
    reason: Text
    stamp_s: Stamp
    failsafe: FailsafeKind | None = None


MissionState = Literal["idle", "driving", "done", "failed", "terminated", "returning", "landing"]


class MissionStatus(Message, frozen=True, kw_only=True):
    """Decision -> bus: where the mission stands (on every change, and at 1 Hz).

    ``leg_index`` counts from 0; ``detail`` says why (for ``failed``: what failed and how).
    """

    stamp_s: Stamp
    mission_id: str = ""
    state: MissionState
    leg_index: Annotated[int, msgspec.Meta(ge=0)] = 0
    leg_count: Annotated[int, msgspec.Meta(ge=0)] = 0
    detail: Text = ""


class Progress(Message, frozen=True, kw_only=True):
    """Control's execution progress along the current trajectory."""

    plan_id: Name
    segment_index: Annotated[int, msgspec.Meta(ge=0)]
    distance_to_go_m: NonNegative
    eta_s: NonNegative
    stamp_s: Stamp
