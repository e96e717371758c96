"""Control follows only what decision committed (description [0057]): control and decision
as processes on a real router, no mission active, and the test as a stranger publishing
trajectories. (``test_control_mission`` does the same while a mission is active.) And
control acts only on its state publisher's states, in sequence: a stranger's, and replays,
never reach its loop."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from runtime.bus import Bus, QueryFailed
from runtime.command_authority import SequencedPublisher
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.planning import (
    CommittedTrajectory,
    Mission,
    MissionStatus,
    Trajectory,
    TrajectorySample,
)
from schemas.status import ServiceStatus
from schemas.vehicle import FailsafeEvent, ModeStatus, OperatorModeCommand, VehicleState
from tests.conftest import start_process, stop_process, wait_until

OLD_TRAJECTORY_KEY = f"{topics.KEY_PREFIX.format(vehicle_id='car1')}/trajectory/chosen"
"""Where trajectory used to publish every winner, and control used to follow it."""
PERCEPTION = "perception-00000000000000aa"
"""The test's stand-in for perception: the one state publisher."""
STRANGER = "stranger-1"


def stranger_trajectory(plan_id: str) -> Trajectory:
    """A drive from where the vehicle stands to 30 m east of it."""
    samples = [
        TrajectorySample(
            t_s=float(step),
            position_m=(20.0 + 3.0 * step, 60.0, 0.0),
            velocity_m_s=(3.0, 0.0, 0.0),
            yaw_rad=0.0,
            mode="drive",
        )
        for step in range(11)
    ]
    return Trajectory(plan_id=plan_id, samples=samples, stamp_s=0.0)


@pytest.fixture
def stack(router_endpoint: str, tmp_path: Path) -> Iterator[tuple[Bus, Path]]:
    """Decision, trajectory and control as processes (control without RC, 0.5 s for
    decision's check),
    the vehicle's state published by the test at 20 Hz (as ``PERCEPTION``, in sequence); the
    test's bus and control's log."""
    control_log = tmp_path / "control.log"
    processes = [
        start_process(
            "services.decision",
            "--config",
            "deploy/profiles/sim/decision.toml",
            # No perception here: the built-in map from the world file.
            "--set",
            "map_source='world_file'",
            "--set",
            f"bus.connect=['{router_endpoint}']",
            log_path=tmp_path / "decision.log",
        ),
        start_process(
            "services.trajectory",
            "--set",
            "map_source='world_file'",
            "--set",
            f"bus.connect=['{router_endpoint}']",
            log_path=tmp_path / "trajectory.log",
        ),
        start_process(
            "services.control",
            "--set",
            f"bus.connect=['{router_endpoint}']",
            "--set",
            "gate.is_rc_required=false",
            "--set",
            "commit_check_timeout_s=0.5",
            log_path=control_log,
        ),
    ]
    stop = threading.Event()
    try:
        with Bus.open(BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test")) as bus:
            state = SequencedPublisher(bus.publisher(topics.PERCEPTION_STATE), PERCEPTION)

            def publish_state() -> None:
                while not stop.wait(0.05):
                    state.put(
                        VehicleState(
                            stamp_s=time.monotonic(),
                            position_m=(20.0, 60.0, 0.0),
                            velocity_m_s=(0.0, 0.0, 0.0),
                            yaw_rad=0.0,
                            mode="drive",
                            is_airborne=False,
                        )
                    )

            threading.Thread(target=publish_state, daemon=True).start()
            try:
                yield bus, control_log
            finally:
                stop.set()
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
        logs = {path.name: path.read_text()[-2000:] for path in tmp_path.glob("*.log")}
        assert codes == [0, 0, 0], logs


def test_a_strangers_trajectory_is_ignored_while_no_mission_is_active(
    stack: tuple[Bus, Path],
) -> None:
    bus, control_log = stack
    control: list[ServiceStatus] = []
    decision: list[ServiceStatus] = []
    modes: list[ModeStatus] = []
    bus.subscribe(topics.status_topic("control"), control.append)
    bus.subscribe(topics.status_topic("decision"), decision.append)
    bus.subscribe(topics.CONTROL_MODE, modes.append)
    # Control's first heartbeats may come from the harness before its loop runs.
    wait_until(
        lambda: (
            decision
            and modes
            and control
            and control[-1].detail.endswith("; no committed trajectory")
        ),
        60.0,
        "control's loop and decision's heartbeat",
    )
    assert control[-1].counters["trajectories_ignored"] == 0

    # A made-up mission on decision's topic: control asks decision, decision has committed
    # nothing, control ignores it.
    commits = bus.publisher(topics.DECISION_TRAJECTORY)
    stranger = CommittedTrajectory(
        mission_id="made_up",
        leg_index=0,
        trajectory=stranger_trajectory("made_up.0"),
        stamp_s=0.0,
    )
    commits.put(stranger)
    wait_until(
        lambda: control[-1].counters["trajectories_ignored"] == 1,
        10.0,
        "control to count the stranger's trajectory",
    )
    # The same from anyone on the old key: nobody listens there any more.
    bus.session.put(OLD_TRAJECTORY_KEY, msgspec.json.encode(stranger.trajectory))
    commits.put(msgspec.structs.replace(stranger, leg_index=3))
    wait_until(
        lambda: control[-1].counters["trajectories_ignored"] == 2,
        10.0,
        "control to count the second stranger's trajectory",
    )
    assert control[-1].detail.endswith("; no committed trajectory")

    # Nothing to follow: the mode is still hold, and autonomy is refused for want of one.
    assert {status.mode for status in modes} == {"hold"}
    requests = bus.publisher(topics.CONTROL_MODE_REQUEST)

    def refused() -> bool:
        requests.put(OperatorModeCommand(stamp_s=0.0, requested_mode="autonomous", operator="x"))
        # (the vehicle's state and VCU are not there either: their failsafes follow)
        return modes[-1].reason.startswith("autonomous refused: no trajectory; failsafe ")

    wait_until(refused, 10.0, f"autonomy refused (last: {modes[-1].reason})")
    assert {status.mode for status in modes} == {"hold"}
    lines = control_log.read_text().splitlines()
    ignored = [line for line in lines if "trajectory ignored" in line]
    assert len(ignored) == 2
    assert 'mission_id="made_up"' in ignored[0] and "leg_index=0" in ignored[0]
    assert (
        'reason="decision does not stand behind it: not_committed: decision has no committed '
        'trajectory"'
    ) in ignored[0]


def test_a_mission_decision_gave_up_on_is_no_longer_followed(stack: tuple[Bus, Path]) -> None:
    """Decision plans and commits a mission; control confirms and follows it. Then decision
    reports the mission failed (as when a re-plan around a new obstacle or a moving object
    finds no way): control drops its trajectory instead of driving on along the old one. A
    failure of another mission changes nothing."""
    bus, control_log = stack
    control: list[ServiceStatus] = []
    bus.subscribe(topics.status_topic("control"), control.append)
    wait_until(
        lambda: control and control[-1].detail.endswith("; no committed trajectory"),
        60.0,
        "control's loop",
    )

    def accepted() -> bool:
        # Until decision serves the query, a request finds nobody and times out at once.
        try:
            reply = bus.request(
                topics.DECISION_MISSION,
                Mission(mission_id="east", waypoints_m=[(50.0, 60.0, 0.0)]),
                30.0,
            )
        except QueryFailed as failure:
            if failure.code == "timeout":
                return False
            raise
        assert reply.accepted, reply
        return True

    wait_until(accepted, 30.0, "decision to take the mission")
    wait_until(lambda: "following mission east" in control[-1].detail, 20.0, "control following it")
    statuses = bus.publisher(topics.DECISION_MISSION_STATUS)
    statuses.put(
        MissionStatus(stamp_s=0.0, mission_id="other", state="failed", detail="not this one")
    )
    statuses.put(
        MissionStatus(stamp_s=0.0, mission_id="east", state="failed", detail="leg 1: no way around")
    )
    wait_until(
        lambda: control[-1].detail.endswith("; no committed trajectory"),
        10.0,
        "control to drop the failed mission's trajectory",
    )
    assert control[-1].counters["missions_failed_while_following"] == 1
    dropped = [line for line in control_log.read_text().splitlines() if "mission failed" in line]
    assert len(dropped) == 1 and 'detail="leg 1: no way around"' in dropped[0]


def test_a_replayed_or_strangers_state_never_reaches_controls_loop(
    stack: tuple[Bus, Path],
) -> None:
    """A stranger replays the state publisher's first state and publishes fresh states of its
    own, 500 m away at 100 m/s: taken, those would raise ``state_invalid`` (implausible).
    Control drops each, counted exactly, logs each burst once, and raises nothing."""
    bus, control_log = stack
    control: list[ServiceStatus] = []
    failsafes: list[FailsafeEvent] = []
    heard: list[VehicleState] = []
    bus.subscribe(topics.status_topic("control"), control.append)
    bus.subscribe(topics.CONTROL_FAILSAFE, failsafes.append)
    bus.subscribe(topics.PERCEPTION_STATE, heard.append)
    wait_until(
        lambda: control and control[-1].counters.get("vehicle_state_owner_changes") == 1,
        60.0,
        "control to take the stand-in's states",
    )
    first = wait_until(lambda: heard and heard[0], 5.0, "the stand-in's state")
    before = dict(control[-1].counters)
    publisher = bus.publisher(topics.PERCEPTION_STATE)
    replays, strangers = 5, 10
    for _ in range(replays):
        publisher.put(msgspec.structs.replace(first, position_m=(500.0, 500.0, 0.0)))
    for sequence in range(1, strangers + 1):
        publisher.put(
            msgspec.structs.replace(
                first,
                stamp_s=time.monotonic(),
                position_m=(500.0, 500.0, 0.0),
                velocity_m_s=(100.0, 0.0, 0.0),
                sender=STRANGER,
                sequence=sequence,
            )
        )
        time.sleep(0.01)

    def counted() -> bool:
        counters = control[-1].counters
        return (
            counters["vehicle_state_out_of_sequence"]
            == before["vehicle_state_out_of_sequence"] + replays
            and counters["vehicle_state_foreign"] == before["vehicle_state_foreign"] + strangers
        )

    wait_until(counted, 5.0, f"control to count {replays} replays and {strangers} strangers")
    counters = control[-1].counters
    assert counters["vehicle_state_owner_changes"] == 1
    assert not [event for event in failsafes if "implausible" in event.detail], failsafes
    lines = control_log.read_text().splitlines()
    assert len([line for line in lines if "vehicle states dropped: out_of_sequence" in line]) == 1
    foreign = [line for line in lines if "vehicle states dropped: foreign" in line]
    assert len(foreign) == 1 and STRANGER in foreign[0]
