"""Decision's configuration: every threshold of the search with its default and unit.

The vehicle itself (its size, speeds and energy) is not configured here: it is the one
``VehicleDescription`` (design §11) that the planners receive as an argument.

Overrides arrive by dotted name (``{"search.takeoff_threshold": 40}``) in a plan request or on
the command line; ``with_overrides`` applies them and validates the result against the limits
below, so a bad value is refused with the field named.
"""

from __future__ import annotations

from typing import Annotated, Any

import msgspec


def _field(low: float, high: float, text: str, *, exclusive_low: bool = False) -> msgspec.Meta:
    """Limits and description of one numeric setting."""
    if exclusive_low:
        return msgspec.Meta(gt=low, le=high, description=text)
    return msgspec.Meta(ge=low, le=high, description=text)


class SearchConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Thresholds of the graph search (claim 1 s2–s4, figs. 3 and 4)."""

    takeoff_threshold: Annotated[int, _field(0, 10_000_000, (
        "thre of fig. 3 (loops): take off when more than this many consecutive 2D A* loops "
        "generate no heuristic below H_min."))] = 400
    direct_flight_distance_m: Annotated[float, _field(0.0, 100_000.0, (
        "s3 (m): closer than this 3D distance to the goal, fly straight there with plain 3D "
        "A*; farther, search a landing point with the modified 3D A*."))] = 30.0
    escape_progress_m: Annotated[float, _field(0.0, 100_000.0, (
        "C_escape of fig. 4 (m of H_2D): below this progress since take-off the search climbs "
        "(z_dummy = z_curr + ε)."))] = 2.0
    landing_progress_m: Annotated[float, _field(0.0, 100_000.0, (
        "C_landing of fig. 4 (m of H_2D): from this progress on the search is attracted to "
        "the ground (z_dummy = z_ground) and lands on the first drivable node."))] = 8.0
    climb_bias_m: Annotated[float, _field(0.0, 1_000.0, (
        "ε of fig. 4 (m): z_dummy = z_curr + ε in the climb stage, so H is lowest ε above the "
        "node expanded; from about 1.5 cells a climbing step beats a level one and the flight "
        "leaves the climb stage above the minimum cruise altitude (2 cells: one layer above, "
        "docs/decision.md)."))] = 1.0
    max_altitude_m: Annotated[float, _field(0.0, 10_000.0, (
        "Highest flight level above the ground (m); the grid's top caps it as well."))] = 60.0
    clearance_m: Annotated[float, _field(0.0, 100.0, (
        "Extra clearance (m) added to the vehicle's inflation radius when a world is "
        "rasterised."))] = 0.0
    node_budget: Annotated[int, _field(1, 2_000_000_000, (
        "Most node expansions (count) per plan query, all sub-searches together."))] = 30_000_000
    time_budget_s: Annotated[float, _field(0.0, 3_600.0, (
        "Most wall-clock time per plan query (s); checked every 65 536 expansions."),
        exclusive_low=True)] = 10.0
    max_takeoffs: Annotated[int, _field(1, 1_000, (
        "Most take-offs (count) in one plan: the last one allowed flies straight to the goal "
        "with plain 3D A* (bounds the s2 <-> s3 alternation)."))] = 4
    improvement_time_s: Annotated[float, _field(0.0, 60.0, (
        "Time (s) after the patent's search for the anytime improvement (the shortest drive, "
        "shorter hops; planner.Improvement), kept when it is cheaper; 0 turns it off."))] = 0.05


class MotionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How fast the motion indices let trajectory go, relative to the vehicle's limits."""

    cruise_fraction: Annotated[float, _field(0.0, 1.0, (
        "Cruise speed as a fraction (ratio) of the vehicle's max ground speed and max "
        "horizontal air speed: the segments' speed limits and the plan's energy and time."),
        exclusive_low=True)] = 0.6


class BehaviourConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Re-issue policy of the behaviour decision after "no feasible trajectory" verdicts."""

    max_rounds: Annotated[int, _field(0, 100, (
        "Most re-issued sets of motion indices before the task fails (rounds)."))] = 4
    clearance_step_m: Annotated[float, _field(0.0, 10.0, (
        "Clearance (m) added in a round that asks for more clearance."))] = 0.5
    takeoff_threshold_factor: Annotated[float, _field(1.0, 100.0, (
        "Factor (ratio) on thre in a round that asks for another take-off point."),
        exclusive_low=False)] = 2.0


class DecisionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Everything decision is configured with."""

    search: SearchConfig = SearchConfig()
    motion: MotionConfig = MotionConfig()
    behaviour: BehaviourConfig = BehaviourConfig()


class ConfigError(ValueError):
    """An override names an unknown setting or gives a value outside its limits."""


def with_overrides(config: DecisionConfig, overrides: dict[str, Any]) -> DecisionConfig:
    """A copy of ``config`` with ``overrides`` (dotted name -> value) applied and validated."""
    document = msgspec.to_builtins(config)
    for name, value in overrides.items():
        section_name, _, field_name = name.partition(".")
        section = document.get(section_name)
        if not isinstance(section, dict) or field_name not in section:
            raise ConfigError(f"unknown parameter {name!r}")
        section[field_name] = value
    try:
        return msgspec.convert(document, type=DecisionConfig)
    except msgspec.ValidationError as error:
        raise ConfigError(f"bad parameter value: {error}") from None
