"""Issue 11's fault-injection suite: each fault, during an autonomous mission, on the whole
sim stack as ``deploy/up sim`` runs it (``tests/faults/stack.py``), repeated
``LANDAIR_FAULT_REPEATS`` times (default 1, see ``REPEATS``) and judged on the worst repeat.

After each fault, four checks, each its own test over the same recorded episodes:

- safe state: the first safe command the simulated VCU receives on its CAN wire (a stop
  frame, control's hold, or no command at all for its 100 ms timeout, after which it stops
  by itself) within 0.5 s of the injection (0.6 s for the RC gateway's faults, whose loss
  takes the RC's own 0.5 s timeout to see: ``RC_LOSS_BOUND_S``);
- nothing moves until re-engaged: from the safe state until the operator's explicit
  "autonomous" request (``landair mode autonomous``), sent ``SETTLE_S`` after the fault
  cleared and every service is back, the VCU receives no move and the vehicle stands;
- a clear event: a ``FailsafeEvent`` of the fault's kind on ``control/failsafe`` (control's
  own death: the supervisor's log line; a stranger's commands: the VCU bridge's count of
  foreign commands; the ground station's: the supervisor's ``service_loss``, and control's
  ``gcs_link_loss`` when the link was silent longer than its timeout);
- recovery: crashed services restarted by the supervisor, every service's heartbeat back,
  the re-engage granted and the vehicle driving again (the ground station: its link
  heartbeat, page and ``gcs/mission`` answering again).

After a fault that ``CONTINUES`` (the flight controller's loss on the ground, a short freeze
of decision or trajectory) the vehicle must drive on instead of stopping. Checks that fail on
main for want of a feature are strict xfails saying which (``PENDING``): a check that starts
passing fails the suite until its entry is removed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from schemas import topics
from schemas.planning import (
    CommittedTrajectory,
    Trajectory,
    TrajectorySample,
)
from tests.faults.stack import (
    FAULTS,
    GCS_ACTION,
    GCS_TIMEOUT_S,
    GROUND_STATION_BACK,
    MOVING_M_S,
    STOPPED_M_S,
    Episode,
    FaultStack,
    run_repeats,
    summary,
    wait_for,
)

REPEATS = int(os.environ.get("LANDAIR_FAULT_REPEATS", "1"))
"""Each fault once by default (about 2 minutes); ``LANDAIR_FAULT_REPEATS=2`` (about 3 minutes)
goes round the loop's corners, where each leg starts at the vehicle's heading, and is the
acceptance run of docs/failsafes.md. Once, for now, because the grown stack on two cores
makes some episodes flaky (a stale state or VCU status past its timeout in a re-engage:
session 12's closing note), and every repeat is one more chance of that."""

CONTINUES = {
    "SIGKILL fcs_bridge",
    "SIGSTOP fcs_bridge 1 s",
    "MAVLink heartbeats stopped 5 s",
    "SIGKILL decision",
    "SIGKILL trajectory",
    "SIGSTOP decision 1 s",
    "SIGSTOP trajectory 1 s",
    "SIGKILL gcs",
    "SIGSTOP gcs",
}
"""Faults after which the vehicle drives on (docs/failsafes.md): on the ground driving does
not need the flight controller (``flight_controller_loss`` continues), and losing decision or
trajectory (killed and restarted by the supervisor, or frozen 1 s) leaves the committed leg,
which control already confirmed, as it was: the supervisor's ``service_loss`` says so, with
action "continue". Nor does the ground station's loss: its ``gcs_link_loss`` (once heard)
acts per ``failsafes.gcs_action``, which drives on either way: "continue" (the sim profile's,
the default, as ArduPilot's ``FS_GCS_ENABL`` 0) or "return" (a plan back to the start, as
battery low's). Every other fault stops it; the RC gateway's too: the sim profile
requires the RC (``gate.is_rc_required``), so its silence is ``rc_loss``, whose action on
the ground is hold (a controlled stop), latched, in autonomous as in manual."""
EVENT_KINDS: dict[str, set[str]] = {
    "SIGKILL perception": {"state_invalid"},
    "SIGKILL decision": {"service_loss"},
    "SIGKILL trajectory": {"service_loss"},
    "SIGKILL vcu_bridge": {"vcu_timeout", "vcu_fault"},
    # The supervisor's restart can beat control's 1.5 s timeout: then its service_loss is
    # the event (as for decision and trajectory).
    "SIGKILL fcs_bridge": {"flight_controller_loss", "service_loss"},
    "SIGSTOP perception 1 s": {"state_invalid"},
    "SIGSTOP vcu_bridge 1 s": {"vcu_timeout", "vcu_fault"},
    "SIGSTOP control 1 s": {"loop_overrun"},
    "SIGKILL router": {"state_invalid", "vcu_timeout"},
    "CAN cable cut 1 s": {"vcu_timeout", "vcu_fault"},
    "CAN command CRC corrupted 1 s": {"vcu_fault", "vcu_timeout"},
    "MAVLink heartbeats stopped 5 s": {"flight_controller_loss"},
    # The sim profile requires the RC (deploy/profiles/sim/control.toml): its silence for
    # gate.rc_timeout_s (0.5 s) is RC loss, in autonomous too (docs/failsafes.md).
    "SIGKILL rc_gateway": {"rc_loss"},
    "SIGSTOP rc_gateway 1 s": {"rc_loss"},
    # The supervisor reports the exit or the freeze; control the link loss when the link was
    # silent for its timeout (checked below).
    "SIGKILL gcs": {"service_loss"},
    "SIGSTOP gcs": {"service_loss"},
}
"""The failsafe kinds (any one) raised on ``control/failsafe`` (``service_loss``: on
``supervisor/failsafe``) for each fault that outlasts a failsafe's timeout (a 1 s freeze of
the FCS bridge, decision or trajectory does not)."""
LINK_MARGIN_S = 0.5
"""A ground-station link silent this much longer (s) than control's ``gcs_timeout_s`` (as the
test heard it) must have raised ``gcs_link_loss``: control's 50 Hz cycle, the bus, the two
receivers' different arrival times, and margin for the loaded machine."""
PENDING: dict[tuple[str, str], str] = {}
"""Checks that fail on main for want of a feature, as strict xfails."""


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
            campaign[fault].extend(run_repeats(stack, FAULTS[fault], REPEATS))
        except AssertionError as error:
            failures[fault] = f"{error}\n{stack.log_tail('control')}"
    if fault in failures:
        pytest.fail(f"the harness failed: {failures[fault]}")
    return campaign[fault]


failures: dict[str, str] = {}
"""Faults whose episodes could not be run, with why."""


def cases(check: str, faults: object = FAULTS) -> list[object]:
    """``faults`` as parameters, strict xfail where ``PENDING`` names the missing work."""
    return [
        pytest.param(name, marks=pytest.mark.xfail(reason=PENDING[(check, name)], strict=True))
        if (check, name) in PENDING
        else name
        for name in FAULTS
        if name in faults  # type: ignore[operator]
    ]


STOPS = [name for name in FAULTS if name not in CONTINUES]


def describe(episode: Episode, stack: FaultStack) -> str:
    return f"{episode.brief()}\ncontrol now: {stack.control_detail()!r}"


@pytest.mark.parametrize("fault", cases("safe", STOPS))
def test_the_vcu_is_safe_within_half_a_second(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert episode.safe_after_s is not None, describe(episode, stack)
        assert episode.safe_after_s <= FAULTS[fault].safe_bound_s, describe(episode, stack)


@pytest.mark.parametrize("fault", cases("continues", CONTINUES))
def test_the_vehicle_drives_on_through_a_fault_that_continues(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert episode.safe_after_s is None, describe(episode, stack)
        # Through the ground station's loss: its link loss never holds (a stall of the
        # loaded machine may raise another failsafe meanwhile, as in any episode: not this
        # fault's doing, and recorded in ``left_autonomous``).
        assert "gcs_link_loss" not in episode.left_autonomous, describe(episode, stack)
        link_losses = [event for event in episode.failsafes if event.kind == "gcs_link_loss"]
        assert all(event.action == GCS_ACTION for event in link_losses), describe(episode, stack)


@pytest.mark.parametrize("fault", cases("held", STOPS))
def test_nothing_moves_until_the_operator_reengages(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert episode.safe_after_s is not None, describe(episode, stack)
        assert episode.moves_before_reengage == [], describe(episode, stack)
        assert episode.speed_before_reengage_m_s <= STOPPED_M_S, describe(episode, stack)


@pytest.mark.parametrize(
    "fault", cases("event", {*EVENT_KINDS, "SIGKILL control", "stranger commands during hold"})
)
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
            if fault == "SIGKILL router":
                # Control's events wait for a router, but reach only the subscribers that
                # have reconnected by then (docs/failsafes.md): the mode status (10 Hz) lists
                # the latched kinds too.
                raised |= episode.mode_failsafes
            assert raised & EVENT_KINDS[fault], describe(episode, stack)
            silence_s = episode.gcs_link_silence_s
            if silence_s is not None and silence_s > GCS_TIMEOUT_S + LINK_MARGIN_S:
                assert "gcs_link_loss" in raised, describe(episode, stack)


@pytest.mark.parametrize("fault", cases("recovered"))
def test_the_stack_recovers_and_drives_again(
    stack: FaultStack, campaign: dict[str, list[Episode]], fault: str
) -> None:
    for episode in episodes_of(stack, campaign, fault):
        assert set(FAULTS[fault].restarts) <= set(episode.restarted), describe(episode, stack)
        assert episode.is_back, describe(episode, stack)
        assert episode.is_reengaged, describe(episode, stack)
        assert episode.is_driving_again, describe(episode, stack)
        if "gcs" in FAULTS[fault].restarts:
            assert episode.ground_station == GROUND_STATION_BACK, describe(episode, stack)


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
