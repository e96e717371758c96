"""Typed configuration of trajectory generation: planners, timing, cost weights, seed.

The vehicle itself (body box, wheelbase, turning radius, ground and air limits, vertical
phases, minimum cruise altitude, energy model) is not configured here: it is the one
``VehicleDescription`` (design §11) the generator receives. Every setting is range-checked
in its type, so a zero or negative time limit is rejected when the config is built, with the
field's name in the message. Units are in the names (SI).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from runtime.config import ServiceConfig, Settings

PositiveFloat = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NonNegativeFloat = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
PlannerName = Literal["RRTConnect", "RRT", "KPIECE1", "LBKPIECE1", "BKPIECE1"]
DrivePlannerName = Literal["RRT", "KPIECE1"]
"""Unidirectional planners only: the bidirectional ones grow the goal tree forward from the
goal pose, which in the (asymmetric) Dubins space means driving away from it."""


class PlannerSettings(Settings, frozen=True, kw_only=True):
    """Candidate generation: how many, which planners, their time limits and corridors."""

    candidate_count: Annotated[int, msgspec.Meta(ge=1, le=64)] = 8
    fly_planners: Annotated[tuple[PlannerName, ...], msgspec.Meta(min_length=1)] = (
        "RRTConnect",
        "RRT",
        "KPIECE1",
        "LBKPIECE1",
    )
    """Candidate ``i`` flies with ``fly_planners[i % len(fly_planners)]``."""
    drive_planners: Annotated[tuple[DrivePlannerName, ...], msgspec.Meta(min_length=1)] = (
        "RRT",
        "KPIECE1",
    )
    """Candidate ``i`` drives with ``drive_planners[i % len(drive_planners)]``."""
    clearance_steps_m: Annotated[tuple[NonNegativeFloat, ...], msgspec.Meta(min_length=1)] = (
        0.0,
        0.5,
    )
    """Extra clearance per group of ``len(fly_planners)`` candidates, on top of the request's."""
    speed_scales: Annotated[
        tuple[Annotated[float, msgspec.Meta(gt=0.0, le=1.0)], ...], msgspec.Meta(min_length=1)
    ] = (1.0, 0.8)
    """Fraction of the speed limits, alternating between pairs of candidates."""
    segment_time_limit_s: PositiveFloat = 0.03
    """Time limit of each OMPL planner call (one segment of one candidate)."""
    simplify_steps: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 20
    """Vertex-reduction attempts on each planner path: a fixed amount of work, not a time
    limit, so that the simplified path does not depend on the machine's load."""
    random_seed: Annotated[int, msgspec.Meta(ge=1, le=2**31 - 1)] = 1
    """Root of every planner's random numbers: the same request gives the same trajectory."""
    request_time_budget_s: PositiveFloat = 1.0
    """Candidates not started within this time of the request are reported as timeouts."""
    corridor_half_width_m: PositiveFloat = 6.0
    """How far the candidates may stray from decision's path (m)."""
    drive_piece_m: Annotated[float, msgspec.Meta(ge=10.0, le=1000.0)] = 150.0
    """A drive segment longer than two of these (m) is planned in pieces of about this
    length, cut where decision's path runs straight (``candidates._drive_waypoints``). The
    city overlay sets 40 m (``deploy/overlays/city/trajectory.toml``); the default leaves the
    sim profile's river and loop drives whole, as before pieces (cut at 40 m, the fault
    suite's loop legs drifted 3 m off their path at the joints on the CI run)."""
    max_rounds: Annotated[int, msgspec.Meta(ge=1, le=100)] = 5
    """Rounds of re-issued motion indices answered; later rounds get verdict "none"."""
    path_step_m: PositiveFloat = 0.1
    """Spacing of the dense path the time parametrisation and the smoothing work on."""
    check_step_m: PositiveFloat = 0.5
    """Spacing of the planners' validity checks along a motion (a fraction of a cell)."""


class TimingSettings(Settings, frozen=True, kw_only=True):
    """Time parametrisation resolution and the output sample period."""

    ground_profile_points: Annotated[int, msgspec.Meta(ge=10, le=2000)] = 120
    air_knots: Annotated[int, msgspec.Meta(ge=10, le=400)] = 40
    air_time_stretch: Annotated[float, msgspec.Meta(ge=1.0, le=5.0)] = 1.0
    """The jerk-limited flight first gets the minimum-time (speed and acceleration) duration
    times this. The time the vertical phases' overlap with the cruise saves gives the jerk
    room on a straight flight, so 1.0 is feasible there; flights with climbs and turns of
    their own need a retry (half of the bench's flights)."""
    air_retry_stretch: Annotated[float, msgspec.Meta(gt=1.0, le=3.0)] = 1.1
    """Each retry of an infeasible flight QP multiplies its duration by this."""
    air_retries: Annotated[int, msgspec.Meta(ge=0, le=10)] = 4
    sample_dt_s: PositiveFloat = 0.1
    limit_margin: Annotated[float, msgspec.Meta(gt=0.5, le=1.0)] = 0.99
    """Generators aim at this fraction of each limit, so sampling never overshoots it."""
    check_tolerance: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.05
    """Relative slack of the limit re-check for finite-difference estimates."""


class CostWeights(Settings, frozen=True, kw_only=True):
    """Weights of the candidate cost: time (per s), energy (per MJ), jerk, clearance."""

    time_per_s: NonNegativeFloat = 1.0
    energy_per_mj: NonNegativeFloat = 10.0
    jerk: NonNegativeFloat = 0.05
    """Per (m/s³)²·s of integrated squared jerk."""
    clearance: NonNegativeFloat = 2.0
    """Per second spent closer than ``clearance_target_m`` to an obstacle, per metre short."""
    clearance_target_m: NonNegativeFloat = 2.0


class TrajectorySettings(Settings, frozen=True, kw_only=True):
    """Everything the trajectory core needs, grouped."""

    planner: PlannerSettings = msgspec.field(default_factory=PlannerSettings)
    timing: TimingSettings = msgspec.field(default_factory=TimingSettings)
    cost: CostWeights = msgspec.field(default_factory=CostWeights)
    moving_object_growth_m_s: NonNegativeFloat = 0.3
    """A moving object's predicted radius grows by this per second past its prediction
    horizon (perception's predictions carry their own uncertainty within it)."""
    moving_object_max_growth_m: NonNegativeFloat = 2.0
    """Cap of that growth: predictions are refreshed long before it matters more."""
    moving_object_waits_s: tuple[PositiveFloat, ...] = (
        0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0
    )
    """Re-timing: a candidate that meets a moving object's predicted volume is tried again
    braking to a stop and waiting this long (s), shortest first (a walker's predicted volume
    of about 3 m radius takes some 12 s to cross a lane at 0.8 m/s)."""
    world_cache_bytes: Annotated[int, msgspec.Meta(ge=0, le=2**40)] = 1_000_000_000
    """Most bytes (grids and clearance maps) of the world models kept between requests; the
    least recently used are dropped first. A model takes 7.1 bytes a cell: 1 GB holds the
    built-in map (1 M cells) and 13 worlds of the inline budget (10 M cells, 71 MB each)."""


class TrajectoryServiceConfig(ServiceConfig, frozen=True, kw_only=True):
    """The service's config file: the bus part plus the core settings and the map."""

    map_source: Literal["perception", "world_file"] = "perception"
    """Where the map the candidates are checked against (when a request has no inline world)
    comes from: "perception" (its live grid: the built-in map and the sensed layer,
    ``runtime.live_grid``) or "world_file" (``world_file`` alone, for tools and tests that run
    trajectory without perception)."""
    world_file: str | None = "worlds/river.json"
    """The built-in map with ``map_source = "world_file"`` (None: no map, inline worlds
    only)."""
    trajectory: TrajectorySettings = msgspec.field(default_factory=TrajectorySettings)
    max_inline_world_cells: Annotated[int, msgspec.Meta(ge=1, le=600_000_000)] = 10_000_000
    """The most cells (count) of an inline world; larger ones are refused with
    ``world_too_large`` before anything is rasterised. 10 M cells take 2.5 s and peak at
    0.7 GB to build (rasterise, distance transforms, FCL), within decision's 5 s
    ``generate_timeout_s``; 50 M take 21 s and 2.7 GB (docs/trajectory.md)."""
