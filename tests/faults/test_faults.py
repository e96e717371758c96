"""Issue 11's fault-injection suite: each fault, during an autonomous mission, on the whole
sim stack as ``deploy/up sim`` runs it (``tests/faults/stack.py``), repeated
``LANDAIR_FAULT_REPEATS`` times (default 2) and judged on the worst repeat.

After each fault, four checks, each its own test over the same recorded episodes:

- safe state: the first safe command the simulated VCU receives on its CAN wire (a stop
  frame, control's hold, or no command at all for its 100 ms timeout, after which it stops
  by itself) within 0.5 s of the injection;
- nothing moves until re-engaged: from the safe state until the operator's explicit
  "autonomous" request (``landair mode autonomous``), sent ``SETTLE_S`` after the fault
  cleared and every service is back, the VCU receives no move and the vehicle stands;
- a clear event: a ``FailsafeEvent`` of the fault's kind on ``control/failsafe`` (control's
  own death: the supervisor's log line; a stranger's commands: the VCU bridge's count of
  foreign commands);
- recovery: crashed services restarted by the supervisor, every service's heartbeat back,
  the re-engage granted and the vehicle driving again.

Checks that need work of other branches are strict xfails naming the branch (``PENDING``):
the integrator removes an entry when its branch is merged, and a check that starts passing
early fails the suite until then.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from runtime.deploy import ROOT
from schemas import topics
from schemas.planning import (
    CommittedTrajectory,
    Mission,
    MissionReply,
    Trajectory,
    TrajectorySample,
)
from tests.faults.stack import (
    FAULTS,
    MOVING_M_S,
    SAFE_STATE_BOUND_S,
    STOPPED_M_S,
    Episode,
    FaultStack,
    now,
    run_episode,
    summary,
    wait_for,
)

REPEATS = int(os.environ.get("LANDAIR_FAULT_REPEATS", "2"))

FAILSAFES = "control-failsafes"
RECOVERY = "decision-recovery"
EVENT_KINDS: dict[str, set[str]] = {
    "SIGKILL vcu_bridge": {"vcu_timeout"},
    "SIGKILL fcs_bridge": {"flight_controller_loss"},
    "SIGKILL perception": {"state_invalid", "service_loss"},
    "SIGKILL decision": {"service_loss"},
    "SIGKILL trajectory": {"service_loss"},
    "SIGSTOP sim 1 s": {"state_invalid", "vcu_timeout"},
    "SIGSTOP perception 1 s": {"state_invalid", "service_loss"},
    "SIGSTOP decision 1 s": {"service_loss"},
    "SIGSTOP trajectory 1 s": {"service_loss"},
    "SIGSTOP vcu_bridge 1 s": {"vcu_timeout"},
    "SIGSTOP fcs_bridge 1 s": {"flight_controller_loss"},
    "SIGSTOP control 1 s": {"loop_overrun"},
    "SIGKILL router": {"state_invalid", "vcu_timeout", "service_loss"},
    "CAN cable cut 1 s": {"vcu_timeout"},
    "CAN command CRC corrupted 1 s": {"vcu_fault", "vcu_timeout"},
    "MAVLink heartbeats stopped 1 s": {"flight_controller_loss"},
}
"""The failsafe kinds (any one) control raises for each fault it can observe."""

PENDING: dict[tuple[str, str], str] = {
    # Control keeps driving when a service it does not read every cycle is lost.
    **{
        (check, fault): f"needs the {kind} failsafe from {FAILSAFES}"
        for check in ("safe", "held")
        for fault, kind in [
            ("SIGKILL fcs_bridge", "flight_controller_loss"),
            ("SIGSTOP fcs_bridge 1 s", "flight_controller_loss"),
            ("MAVLink heartbeats stopped 1 s", "flight_controller_loss"),
            ("SIGKILL decision", "service_loss"),
            ("SIGSTOP decision 1 s", "service_loss"),
            ("SIGKILL trajectory", "service_loss"),
            ("SIGSTOP trajectory 1 s", "service_loss"),
        ]
    },
    # Control stays autonomous while the VCU is away, and drives off when it is back.
    **{
        ("held", fault): f"needs the vcu_timeout failsafe from {FAILSAFES}"
        for fault in (
            "SIGKILL vcu_bridge",
            "SIGSTOP vcu_bridge 1 s",
            "CAN cable cut 1 s",
            "CAN command CRC corrupted 1 s",
        )
    },
    **{
        ("event", fault): f"needs FailsafeEvent {sorted(kinds)} from {FAILSAFES}"
        for fault, kinds in EVENT_KINDS.items()
    },
    ("held", "SIGSTOP control 1 s"): f"needs the loop_overrun failsafe from {FAILSAFES}",
    ("recovered", "SIGKILL control"): (
        f"needs decision to re-commit the active leg to a restarted control, from {RECOVERY}"
    ),
}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultStack]:
    """The sim stack, started once for every fault of the module."""
    running = FaultStack(tmp_path_factory.mktemp("faults"))
    try:
        running.start()
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def campaign(stack: FaultStack) -> Iterator[dict[str, list[Episode]]]:
    """Episodes by fault, run on first use (the first check of a fault runs its repeats)."""
    episodes: dict[str, list[Episode]] = {}
    yield episodes
    print("\n" + summary([episode for runs in episodes.values() for episode in runs]))


def episodes_of(stack: FaultStack, campaign: dict[str, list[Episode]], fault: str) -> list[Episode]:
    """The fault's episodes, run on first use; a harness failure (the stack never got the
    vehicle driving) fails every check of the fault without running it again."""
    if fault not in campaign:
        campaign[fault] = []
        try:
            for repeat in range(REPEATS):
                campaign[fault].append(run_episode(stack, FAULTS[fault], repeat))
        except AssertionError as error:
            failures[fault] = f"{error}\n{stack.log_tail('control')}"
    if fault in failures:
        pytest.fail(f"the harness failed: {failures[fault]}")
    return campaign[fault]


failures: dict[str, str] = {}
"""Faults whose episodes could not be run, with why."""


RACY = {("held", "SIGSTOP control 1 s")}
"""Pending checks that pass now and then on main (not strict): after SIGCONT control's loop
may run before its queued input, see the state stale and hold, or after it and drive off
(finding 3, in most runs)."""


def cases(check: str) -> list[object]:
    """Every fault as a parameter, xfail where ``PENDING`` names the missing work (strict
    unless ``RACY``)."""
    return [
        pytest.param(
            name,
            marks=pytest.mark.xfail(
                reason=PENDING[(check, name)], strict=(check, name) not in RACY
            ),
        )
        if (check, name) in PENDING
        else name
        for name in FAULTS
    ]


def describe(episode: Episode, stack: FaultStack) -> str:
    return f"{episode.brief()}\ncontrol now: {stack.control_detail()!r}"


@pytest.mark.parametrize("fault", cases("safe"))
def test_the_vcu_is_safe_within_half_a_second(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert episode.safe_after_s is not None, describe(episode, stack)
        assert episode.safe_after_s <= SAFE_STATE_BOUND_S, describe(episode, stack)


@pytest.mark.parametrize("fault", cases("held"))
def test_nothing_moves_until_the_operator_reengages(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert episode.safe_after_s is not None, describe(episode, stack)
        assert episode.moves_before_reengage == [], describe(episode, stack)
        assert episode.speed_before_reengage_m_s <= STOPPED_M_S, describe(episode, stack)


@pytest.mark.parametrize("fault", cases("event"))
def test_the_fault_is_a_clear_event(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        if fault == "SIGKILL control":
            # Control cannot report its own death: the supervisor does.
            assert any(
                " service down " in line and 'service="control"' in line
                for line in episode.supervisor_lines
            ), describe(episode, stack)
        elif fault == "stranger commands during hold":
            assert episode.counters.get("vcu_bridge.commands_foreign", 0) > 0, describe(
                episode, stack
            )
        else:
            raised = {event.kind for event in episode.failsafes if event.state == "raised"}
            assert raised & EVENT_KINDS[fault], describe(episode, stack)


@pytest.mark.parametrize("fault", cases("recovered"))
def test_the_stack_recovers_and_drives_again(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert set(FAULTS[fault].restarts) <= set(episode.restarted), describe(episode, stack)
        assert episode.is_back, describe(episode, stack)
        assert episode.is_reengaged, describe(episode, stack)
        assert episode.is_driving_again, describe(episode, stack)


def test_the_suite_ran_every_fault(campaign: dict[str, list[Episode]], tmp_path: Path) -> None:
    """Last in the module: every fault was injected ``REPEATS`` times."""
    assert {fault: len(runs) for fault, runs in campaign.items()} == dict.fromkeys(FAULTS, REPEATS)


def toward_the_box(stack: FaultStack, plan_id: str) -> Trajectory:
    """A trajectory from the vehicle straight into the box at (60-75, 70-90), at 2 m/s."""
    x, y, _ = stack.seen.truth[-1][1].position_m
    heading = math.atan2(80.0 - y, 67.5 - x)
    samples = [
        TrajectorySample(
            t_s=float(step),
            position_m=(x + 2.0 * step * math.cos(heading), y + 2.0 * step * math.sin(heading), 0),
            velocity_m_s=(2.0 * math.cos(heading), 2.0 * math.sin(heading), 0.0),
            yaw_rad=heading,
            mode="drive",
        )
        for step in range(10)
    ]
    return Trajectory(plan_id=plan_id, samples=samples, stamp_s=0.0)


def ignored(stack: FaultStack) -> int:
    """Control's count of the commits it ignored."""
    status = stack.seen.status("control")
    assert status is not None
    return status.counters["trajectories_ignored"]


def test_a_strangers_trajectories_are_ignored(stack: FaultStack) -> None:
    """A stranger commits a made-up mission and forges the active mission's leg, both into
    the box: control asks decision, which never made them, ignores both and drives on."""
    assert stack.bus is not None
    commits = stack.bus.publisher(topics.DECISION_TRAJECTORY)
    for _ in range(REPEATS):
        stack.ensure_driving()
        following = stack.control_detail().split("; following mission ")[1]
        mission_id, _, leg = following.split()
        expected = ignored(stack) + 2
        commits.put(
            CommittedTrajectory(
                mission_id="made_up",
                leg_index=0,
                trajectory=toward_the_box(stack, "made_up.0"),
                stamp_s=0.0,
            )
        )
        commits.put(
            CommittedTrajectory(
                mission_id=mission_id,
                leg_index=int(leg),
                trajectory=toward_the_box(stack, f"{mission_id}.{leg}"),
                stamp_s=0.0,
            )
        )
        wait_for(
            lambda expected=expected: ignored(stack) == expected,  # type: ignore[misc]
            10.0,
            "control to ignore both commits",
        )
        mode = stack.seen.mode()
        assert mode is not None and mode.mode == "autonomous", mode
        assert stack.control_detail().endswith(f"; following mission {following}")
        assert stack.seen.speed_m_s() > MOVING_M_S


NO_PROGRESS_BOUND_S = 3.0
"""From the vehicle standing against an obstacle while control commands motion to the first
safe command (s): the no-progress failsafe's detection time plus the 0.5 s bound."""
BOX = {"type": "box", "min_m": [60.0, 70.0, 0.0], "max_m": [75.0, 90.0, 15.0]}


@pytest.mark.xfail(
    reason=f"needs the no_progress failsafe from {FAILSAFES} and the abort re-plan from {RECOVERY}",
    strict=True,
)
def test_a_trajectory_into_an_obstacle_is_aborted(stack: FaultStack) -> None:
    """Finding 2 as a stale map: a mission planned on river.json without its box (an inline
    world) is committed by decision through the box the simulator has. The vehicle hits it;
    control must stop commanding motion, raise no_progress and tell decision, which re-plans
    or fails the mission. Last in the module: the vehicle ends against the box."""
    assert stack.bus is not None
    world = msgspec.json.decode((ROOT / "worlds" / "river.json").read_bytes())
    world["obstacles"] = [item for item in world["obstacles"] if item != BOX]
    assert len(world["obstacles"]) == 2
    stack.ensure_driving()
    mission = Mission(
        mission_id="stale_map", waypoints_m=[(67.5, 55.5, 0.0), (67.5, 100.5, 0.0)], world=world
    )
    reply: MissionReply = stack.bus.request(topics.DECISION_MISSION, mission, timeout_s=60.0)
    assert reply.accepted, reply
    wait_for(
        lambda: "following mission stale_map leg 1" in stack.control_detail(),
        60.0,
        f"the leg into the box (control: {stack.control_detail()!r})",
    )
    failsafes_from = len(stack.seen.failsafes)

    def stuck() -> float | None:
        _, state = stack.seen.truth[-1]
        is_at_box = state.position_m[1] > 60.0 and abs(state.position_m[0] - 67.5) < 5.0
        if (
            is_at_box
            and stack.seen.speed_m_s() < STOPPED_M_S
            and stack.tap.moves(now() - 0.2, now())
        ):
            return now()
        return None

    try:
        stuck_s = wait_for(stuck, 30.0, "the vehicle standing against the box, commanded on")
        safe = wait_for(lambda: stack.tap.safe_time(stuck_s), NO_PROGRESS_BOUND_S, "a safe command")
        print(f"stuck against the box -> safe command after {safe[0] - stuck_s:.3f} s")
        kinds = {event.kind for _, event in stack.seen.failsafes[failsafes_from:]}
        assert "no_progress" in kinds, kinds
        wait_for(
            lambda: (
                stack.seen.missions
                and stack.seen.missions[-1][1].state != "driving"
                or "stale_map leg 1" not in stack.control_detail()
            ),
            10.0,
            "decision to re-plan or fail the leg",
        )
    finally:
        stack.request_mode("hold")
