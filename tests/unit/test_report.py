"""The mission report from a recording, on a drawn run: drive 10 m east, climb to 5 m, fly
10 m, come down, drive 10 m more; the commit is the path itself except 0.5 m off where the
vehicle drifted."""

from __future__ import annotations

import io
import math
from pathlib import Path

import msgspec
import pytest

from landair.report import MissionRecord, draw_report, summarise
from runtime.recording import McapRecorder, RecordedMessage, read_recording, recorded_topics
from schemas import topics
from schemas.planning import CommittedTrajectory, Trajectory, TrajectorySample
from schemas.vehicle import FailsafeEvent, VehicleState
from schemas.world import decode_world

WORLD = decode_world(b'{"name":"strip","size_m":[40,10,10],"resolution_m":1.0,"obstacles":[]}')


def drawn_run() -> tuple[list[VehicleState], Trajectory]:
    """States 1 s apart and the planned path (m, s, J)."""
    points = (
        [(float(x), 5.0, 0.0) for x in range(0, 11)]
        + [(10.0, 5.0, 5.0)]
        + [(float(x), 5.0, 5.0) for x in range(11, 21)]
        + [(20.0, 5.0, 0.0)]
        + [(float(x), 5.0, 0.0) for x in range(21, 31)]
    )
    states = []
    for index, point in enumerate(points):
        drifted = (point[0], 5.5, point[2]) if index == 5 else point
        states.append(
            VehicleState(
                stamp_s=float(index),
                position_m=drifted,
                velocity_m_s=(1.0, 0.0, 0.0),
                yaw_rad=0.0,
                mode="fly" if point[2] > 0.0 else "drive",
                is_airborne=point[2] > 0.0,
                energy_used_j=1000.0 * index,
            )
        )
    samples = [
        TrajectorySample(
            t_s=float(index),
            position_m=point,
            velocity_m_s=(1.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="fly" if point[2] > 0.0 else "drive",
        )
        for index, point in enumerate(points)
    ]
    return states, Trajectory(plan_id="m.0", samples=samples, stamp_s=0.0)


def recorded(states: list[VehicleState], trajectory: Trajectory) -> list[RecordedMessage]:
    """The run as a recording holds it: the commit after the first state, a failsafe."""
    output = io.BytesIO()
    recorder = McapRecorder(output, recorded_topics("car1"))
    commit = CommittedTrajectory(mission_id="m", leg_index=0, trajectory=trajectory, stamp_s=0.0)
    event = FailsafeEvent(
        stamp_s=3.0,
        service="control",
        kind="no_progress",
        state="raised",
        action="stop",
        detail="stuck",
        is_latched=True,
    )
    for index, state in enumerate(states):
        recorder.record(topics.SIM_TRUTH.key("car1"), msgspec.json.encode(state), index * 10)
        if index == 0:
            recorder.record(topics.DECISION_TRAJECTORY.key("car1"), msgspec.json.encode(commit), 5)
        if index == 3:
            recorder.record(topics.CONTROL_FAILSAFE.key("car1"), msgspec.json.encode(event), 35)
    recorder.close()
    return list(read_recording(io.BytesIO(output.getvalue())))


def test_the_summary_counts_what_the_truth_did_against_the_commit() -> None:
    states, trajectory = drawn_run()
    summary = summarise(MissionRecord.of(recorded(states, trajectory), "car1"))
    assert summary.duration_s == 32.0
    assert summary.drive_distance_m == pytest.approx(20.0 + 2 * math.hypot(1.0, 0.5) - 2.0)
    assert summary.fly_distance_m == pytest.approx(5.0 + 10.0 + 5.0)
    assert (summary.takeoffs, summary.landings, summary.commits) == (1, 1, 1)
    assert summary.energy_used_j == 32_000.0
    assert summary.max_tracking_error_m == pytest.approx(0.5)
    # 22 states on the ground, one 0.5 m off the commit
    assert summary.ground_tracking_rms_m == pytest.approx(math.sqrt(0.25 / 22))
    assert summary.air_tracking_rms_m == 0.0
    assert summary.final_position_m == (30.0, 5.0, 0.0)
    assert summary.failsafes_raised == ["control: no_progress (stuck)"]


def test_the_figures_are_written_and_an_empty_recording_is_said_so(tmp_path: Path) -> None:
    states, trajectory = drawn_run()
    record = MissionRecord.of(recorded(states, trajectory), "car1")
    written = draw_report(record, WORLD, tmp_path / "report")
    assert [path.name for path in written] == ["mission.png", "plots.png"]
    assert all(path.stat().st_size > 10_000 for path in written)
    with pytest.raises(ValueError, match="no sim/truth"):
        summarise(MissionRecord.of([], "car1"))
