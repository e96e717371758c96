"""The mission report from a recording: what was planned, what was driven and flown, and how.

Read from a ``landair record`` file (``runtime.recording``): the simulator's truth
(``sim/truth``: where the vehicle really was), decision's commits (``decision/trajectory``:
what it was to follow) and the failsafe events (``control/failsafe``,
``supervisor/failsafe``). The figures are measured against the truth:

- distance per mode (m): the truth's steps, by its ``mode`` (drive / fly);
- take-offs and landings: the truth's ``is_airborne`` rising and falling;
- energy (J): the truth's ``energy_used_j`` at the end less at the start;
- tracking error (m): each truth position's distance to the trajectory committed last
  before it (horizontal on the ground, 3D in the air; from the first commit on);
- failsafes: every kind raised, in order, with the service and detail.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from landair.plotting import draw_top_view, plt
from landlib.world import rasterise
from runtime.recording import RecordedMessage
from schemas import topics
from schemas.planning import CommittedTrajectory
from schemas.vehicle import FailsafeEvent, VehicleState
from schemas.world import World


class MissionSummary(msgspec.Struct, frozen=True, kw_only=True):
    """The report's JSON summary (units in the names)."""

    duration_s: float
    drive_distance_m: float
    fly_distance_m: float
    takeoffs: int
    landings: int
    energy_used_j: float
    max_tracking_error_m: float
    ground_tracking_rms_m: float
    air_tracking_rms_m: float
    commits: int
    final_position_m: tuple[float, float, float]
    failsafes_raised: list[str]
    """``service: kind (detail)`` of every failsafe raised, in order."""


@dataclass
class MissionRecord:
    """The messages of a recording the report reads, in log-time order."""

    states: list[VehicleState] = field(default_factory=list)
    commits: list[tuple[float, CommittedTrajectory]] = field(default_factory=list)
    """(the truth's time when it was recorded, s; the commit)."""
    failsafes: list[FailsafeEvent] = field(default_factory=list)

    @classmethod
    def of(cls, messages: Iterable[RecordedMessage], vehicle_id: str) -> MissionRecord:
        """Decode the report's topics of ``vehicle_id`` from ``messages``; others are
        passed over. ``msgspec.ValidationError`` for a recorded message that is not its
        topic's type."""
        record = cls()
        truth = topics.SIM_TRUTH.key(vehicle_id)
        commits = topics.DECISION_TRAJECTORY.key(vehicle_id)
        failsafes = {
            topics.CONTROL_FAILSAFE.key(vehicle_id),
            topics.SUPERVISOR_FAILSAFE.key(vehicle_id),
        }
        for message in messages:
            if message.key == truth:
                record.states.append(msgspec.json.decode(message.payload, type=VehicleState))
            elif message.key == commits:
                commit = msgspec.json.decode(message.payload, type=CommittedTrajectory)
                at_s = record.states[-1].stamp_s if record.states else -math.inf
                record.commits.append((at_s, commit))
            elif message.key in failsafes:
                record.failsafes.append(msgspec.json.decode(message.payload, type=FailsafeEvent))
        return record


def _distance_to_path_m(position: np.ndarray, path: np.ndarray, horizontal: bool) -> float:
    """The distance (m) from ``position`` to the polyline ``path`` (k×3)."""
    if horizontal:
        position, path = position[:2], path[:, :2]
    if len(path) == 1:
        return float(np.linalg.norm(position - path[0]))
    starts, directions = path[:-1], np.diff(path, axis=0)
    lengths = np.einsum("ij,ij->i", directions, directions)
    fractions = np.clip(
        np.einsum("ij,ij->i", position - starts, directions) / np.maximum(lengths, 1e-12), 0, 1
    )
    closest = starts + fractions[:, None] * directions
    return float(np.min(np.linalg.norm(closest - position, axis=1)))


def tracking_errors_m(record: MissionRecord) -> list[tuple[float, float, bool]]:
    """(time s, error m, airborne) of every truth state from the first commit on."""
    errors = []
    commit_index = -1
    path = np.zeros((0, 3))
    for state in record.states:
        while (
            commit_index + 1 < len(record.commits)
            and record.commits[commit_index + 1][0] <= state.stamp_s
        ):
            commit_index += 1
            samples = record.commits[commit_index][1].trajectory.samples
            path = np.array([sample.position_m for sample in samples])
        if commit_index < 0:
            continue
        error = _distance_to_path_m(np.array(state.position_m), path, not state.is_airborne)
        errors.append((state.stamp_s, error, state.is_airborne))
    return errors


def _rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else 0.0


def summarise(record: MissionRecord) -> MissionSummary:
    """The figures of the module docstring; ``ValueError`` for a record without states."""
    states = record.states
    if not states:
        raise ValueError("the recording has no sim/truth: nothing to report")
    distances = {"drive": 0.0, "fly": 0.0}
    takeoffs = landings = 0
    for earlier, later in zip(states, states[1:], strict=False):
        step = math.dist(earlier.position_m, later.position_m)
        distances["fly" if later.is_airborne or earlier.is_airborne else "drive"] += step
        takeoffs += not earlier.is_airborne and later.is_airborne
        landings += earlier.is_airborne and not later.is_airborne
    errors = tracking_errors_m(record)
    return MissionSummary(
        duration_s=states[-1].stamp_s - states[0].stamp_s,
        drive_distance_m=distances["drive"],
        fly_distance_m=distances["fly"],
        takeoffs=takeoffs,
        landings=landings,
        energy_used_j=states[-1].energy_used_j - states[0].energy_used_j,
        max_tracking_error_m=max((error for _, error, _ in errors), default=0.0),
        ground_tracking_rms_m=_rms([error for _, error, air in errors if not air]),
        air_tracking_rms_m=_rms([error for _, error, air in errors if air]),
        commits=len(record.commits),
        final_position_m=states[-1].position_m,
        failsafes_raised=[
            f"{event.service}: {event.kind} ({event.detail})"
            for event in record.failsafes
            if event.state == "raised"
        ],
    )


def draw_report(record: MissionRecord, world: World, out_dir: Path) -> list[Path]:
    """``mission.png`` (planned and driven paths over the map, take-off and landing points)
    and ``plots.png`` (altitude, speed, energy and tracking error over time) in ``out_dir``;
    the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    states = record.states
    stamps = np.array([state.stamp_s for state in states]) - states[0].stamp_s
    positions = np.array([state.position_m for state in states])
    airborne = np.array([state.is_airborne for state in states])
    figure, top = plt.subplots(figsize=(9, 7), constrained_layout=True)
    draw_top_view(top, world, rasterise(world, 1.0))
    for index, (_, commit) in enumerate(record.commits):
        planned = np.array([sample.position_m for sample in commit.trajectory.samples])
        top.plot(
            planned[:, 0],
            planned[:, 1],
            color="tab:blue",
            linewidth=3,
            alpha=0.25 if index < len(record.commits) - 1 else 0.6,
            label="planned (last bold)" if index == 0 else None,
        )
    top.plot(positions[:, 0], positions[:, 1], color="black", linewidth=1, label="driven / flown")
    changes = np.flatnonzero(airborne[1:] != airborne[:-1]) + 1
    for change in changes:
        marker, name = ("^", "take-off") if airborne[change] else ("v", "landing")
        top.plot(*positions[change, :2], marker, color="tab:red", markersize=10, label=name)
    handles, labels = top.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    top.legend(unique.values(), unique.keys(), loc="upper left")
    top.set_title(f"mission on {world.name}: planned and driven")
    mission_path = out_dir / "mission.png"
    figure.savefig(mission_path, dpi=90)
    plt.close(figure)

    errors = tracking_errors_m(record)
    figure, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    axes[0].plot(stamps, positions[:, 2], color="black")
    axes[0].set_ylabel("altitude (m)")
    speeds = np.linalg.norm(np.array([state.velocity_m_s for state in states]), axis=1)
    axes[1].plot(stamps, speeds, color="black")
    axes[1].set_ylabel("speed (m/s)")
    energy = np.array([state.energy_used_j for state in states]) - states[0].energy_used_j
    axes[2].plot(stamps, energy / 1e6, color="black")
    axes[2].set_ylabel("energy used (MJ)")
    if errors:
        times = np.array([time_s for time_s, _, _ in errors]) - states[0].stamp_s
        axes[3].plot(times, [error for _, error, _ in errors], color="black")
    axes[3].set_ylabel("tracking error (m)")
    axes[3].set_xlabel("time (s)")
    plots_path = out_dir / "plots.png"
    figure.savefig(plots_path, dpi=80)
    plt.close(figure)
    return [mission_path, plots_path]
