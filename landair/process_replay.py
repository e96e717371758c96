"""Process replay (as openpilot's): control's loop fed a recording's inputs, its outputs
compared with the recorded ones.

Control's cycle (``services.control.service.ControlLoop`` on ``Inputs``, the objects the
service drives) runs here without the bus: each recorded input message goes into ``Inputs``
as the service's callbacks put it there, at its arrival on control's clock, and the loop is
stepped at each recorded cycle (the stamps of control's ``control/ground_command``, which it
publishes every cycle) on a ``SimulationClock`` set to that stamp. What the loop publishes
is compared, cycle by cycle, twice:

- with what control published in the recorded run (``live``): every number within its
  field's tolerance (``TOLERANCES``), every other field exactly, and most messages of every
  output exact. Which vehicle state a live cycle used is a race the recording cannot settle
  (a state arriving within a millisecond of the cycle), so this comparison has a tolerance;
- with what this replay published when the reference was recorded (``reference``, stored
  in the file beside the run, on channels ``REFERENCE_PREFIX`` + key): the replay is
  deterministic, so every number within ``DEFAULT_TOLERANCE`` and everything else exactly.
  This is the comparison that catches any change of control's behaviour, as openpilot's
  reference logs do.

Arrival times: the recorder stamps each message with its wall clock on arrival (``log_time``)
and control stamps its outputs with its own clock (``stamp_s``); both subscribe to the same
router on one machine, so a message reached control when it reached the recorder, and the
offset between the two clocks is where control's outputs arrive soonest after their stamps
(the smallest ``log_time - stamp_s`` of its ground commands, a fraction of a millisecond
above the true offset).

Not replayed: ``decision/committed`` (control's check of a commit): a commit from decision's
recorded stream counts as confirmed, as decision confirms its own; the recording's commits
by strangers would be followed here. The check's round trip is not in the recording either:
a commit is followed from the first cycle after it arrived. Measurements and how to
re-record the reference: docs/architecture.md, "Process replay".
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import re
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec

from runtime.clock import SimulationClock
from runtime.config import load_config, load_vehicle
from runtime.logging import EventLogger
from runtime.recording import (
    McapRecorder,
    RecordedMessage,
    RecordedTopic,
    RecordingError,
    read_metadata,
    read_recording,
    recorded_topics,
)
from schemas import topics
from schemas.interfaces import INTERFACES
from schemas.planning import CommittedTrajectory, MissionStatus, PlanRequest
from schemas.topics import Topic
from schemas.vehicle_description import VehicleDescription
from schemas.world import decode_world
from services.control.config import ControlConfig
from services.control.service import ControlLoop, Inputs
from services.decision.service import DecisionServiceConfig, PlanHandler

CONTROL_OUTPUTS = INTERFACES["control"].publishes
"""What control publishes (``decision/task`` too: its terminate, re-plan and land requests)."""

UNCOMPARED_FIELDS = frozenset({"sender", "sequence", "planning_time_s"})
"""Fields that differ by design: control draws its sender id at random at every start, its
sequence numbers count from its start, which is before the recording's, and a plan's
planning time is the machine's."""

SHIFTED_FIELDS = UNCOMPARED_FIELDS | {"stamp_s", "deadline_s"}
"""What a message shifted by a cycle differs in by design: its cycle's time."""
SHIFT_WINDOW_S = 0.1
"""How far (s) a shifted message's match may be: the next or previous message of its topic
(a cycle at 50 Hz, a message at 20 Hz)."""

TOLERANCES: Mapping[str, float] = {
    "control/ground_command:target_speed_m_s": 0.15,
    "control/ground_command:steering_angle_rad": 0.03,
    "control/ground_command:brake_fraction": 0.2,
    "control/flight_setpoint:position_m": 0.5,
    "control/flight_setpoint:velocity_m_s": 0.15,
    "control/flight_setpoint:yaw_rad": 0.01,
    "control/progress:distance_to_go_m": 0.5,
    "control/progress:eta_s": 0.1,
}
"""The largest deviation (in the field's unit) a replayed number may have from the live
run's, by ``topic:field``: the ground commands, the air setpoints (which lead the vehicle's
projection on the path, and hold its heading when slow) and the progress follow the vehicle
state control used, and which state a live cycle used is a race the recording cannot settle
(about twice the largest deviation of eight recordings: docs/architecture.md, "Process
replay"). Every other number within ``DEFAULT_TOLERANCE``; every other field exactly."""
DEFAULT_TOLERANCE = 1e-6
"""Numbers that follow the trajectory and the clock alone (flight commands, stamps,
deadlines), and every number against the reference replay: equal up to the JSON's 17 digits
and the arithmetic of another machine."""
MIN_EXACT_SHARE = 0.5
"""The share of each output topic's messages the replay must reproduce exactly against the
live run: a race touches a cycle here and there, and the MPC, the rate limiters and the held
values carry its effect on for a few cycles (76 to 95 % exact in six recordings); far fewer
means the replay no longer drives the loop as the service does."""

REFERENCE_PREFIX = "process_replay/"
"""The reference replay's outputs are stored on channels of this prefix and the key."""
METADATA = "landair.process_replay"
"""The metadata record of a process replay's recording: ``vehicle_id``, ``control_config``
(a JSON list of the TOML files control ran with, relative to the project's root),
``control_overrides`` (a JSON list of its ``--set`` overrides) and ``commit`` (the project's
commit the reference replay ran on)."""
DECISION_METADATA = "landair.process_replay.decision"
"""The metadata record of decision's part: ``decision_config`` (a JSON list of the TOML files
decision ran with, relative to the project's root) and ``world_file`` (the built-in map
perception served, relative to the root; its version 0: nothing sensed added)
(the plan queries sent to the live decision during the run and its answers are on the
channels ``PLAN_REQUEST_KEY`` and ``PLAN_RESULT_KEY``)."""
REPLAY_IMPROVEMENT_TIME_S = 5.0
"""The anytime improvement's budget in a replay of decision's plans (s; the sim profile's is
0.05 s, by the wall clock): how far an improvement gets within its budget is the machine's
speed and load, so the replay lets every improvement run to its end, as the live ones did
(a live plan whose improvement was cut short shows as a mismatch when the reference is
recorded, and is recorded again)."""
PLAN_REQUEST_KEY = REFERENCE_PREFIX + "decision/plan_request"
PLAN_RESULT_KEY = REFERENCE_PREFIX + "decision/plan_result"
"""The channels of decision's plan queries in a recording: each request, and decision's
answer to it (the same sequence number)."""
ROOT = Path(__file__).resolve().parents[1]
INDEX = re.compile(r"\[\d+\]")
"""A list index in a field's path: one tolerance serves every element."""

Outputs = dict[float, list[tuple[str, Any]]]
"""Per cycle (control's clock, s), the messages published in it: (key, decoded JSON)."""


@dataclass(frozen=True)
class Mismatch:
    """One output field outside the tolerance (or of another value, or missing) in a cycle
    (control's clock, s)."""

    cycle_s: float
    topic: str
    path: str
    expected: Any
    replayed: Any


@dataclass
class TopicOutcome:
    """One topic's messages of one cycle against the expected ones: messages compared, those
    exact, the largest deviation of every numeric field (``topic:field``), the mismatches, and
    every numeric field's deviation (``topic:path``, what the next cycle's carries on)."""

    messages: int = 0
    exact_messages: int = 0
    deviations: dict[str, float] = field(default_factory=dict)
    mismatches: list[Mismatch] = field(default_factory=list)
    offsets: dict[str, float] = field(default_factory=dict)


@dataclass
class Comparison:
    """The replay against expected outputs: per output topic the messages compared and those
    the replay reproduced exactly (every other field equal, and every number's deviation the
    same as in the topic's previous message within ``DEFAULT_TOLERANCE``: an offset a race
    left, carried on unchanged by a rate limiter or a held value, is no new difference), the
    largest deviation of every numeric field (``topic:field`` -> value), the messages that
    matched the expected ones of the cycle before or after instead (shifted: a race moved a
    threshold's crossing, a transition, by a cycle) and the mismatches (outside the
    tolerances)."""

    min_exact_share: float
    messages: dict[str, int] = field(default_factory=dict)
    exact_messages: dict[str, int] = field(default_factory=dict)
    shifted_messages: dict[str, int] = field(default_factory=dict)
    deviations: dict[str, float] = field(default_factory=dict)
    mismatches: list[Mismatch] = field(default_factory=list)
    carried_offsets: dict[str, float] = field(default_factory=dict, repr=False)
    """Every numeric field's deviation in its topic's previous message (``topic:path``)."""

    def add(self, topic: str, outcome: TopicOutcome) -> None:
        """Count one cycle's outcome of ``topic`` in."""
        self.messages[topic] = self.messages.get(topic, 0) + outcome.messages
        self.exact_messages[topic] = self.exact_messages.get(topic, 0) + outcome.exact_messages
        for label, deviation in outcome.deviations.items():
            self.deviations[label] = max(self.deviations.get(label, 0.0), deviation)
        self.mismatches += outcome.mismatches
        self.carried_offsets.update(outcome.offsets)

    def exact_share(self, topic: str) -> float:
        """The share of ``topic``'s compared messages that were exact (1 when none were)."""
        count = self.messages.get(topic, 0)
        return self.exact_messages.get(topic, 0) / count if count else 1.0

    @property
    def is_match(self) -> bool:
        """Messages compared, every one within its tolerance, and at least
        ``min_exact_share`` of every output topic's messages exact."""
        return (
            bool(self.messages)
            and not self.mismatches
            and all(self.exact_share(topic) >= self.min_exact_share for topic in self.messages)
        )


@dataclass(frozen=True)
class ProcessReplay:
    """A replay of control: cycles stepped and compared, and its outputs against the live
    run's (``live``) and the reference replay's (``reference``, None: the file holds none);
    and of decision's plans against its answers in the run (``plans``, None: none)."""

    cycles: int
    compared_cycles: int
    live: Comparison
    reference: Comparison | None
    plans: Comparison | None

    @property
    def is_match(self) -> bool:
        """Every comparison there is matches."""
        return all(
            comparison is None or comparison.is_match
            for comparison in (self.live, self.reference, self.plans)
        )


@dataclass
class ControlRun:
    """Control's loop stepped on a recording: cycles stepped, the compared cycles (control's
    clock, s, in order), the outputs of the live run, of this replay and of the reference
    replay stored in the file, and the offset of the recorder's clock from control's (ns)."""

    cycles: int = 0
    compared_s: list[float] = field(default_factory=list)
    live: Outputs = field(default_factory=lambda: defaultdict(list))
    replayed: Outputs = field(default_factory=lambda: defaultdict(list))
    reference: Outputs = field(default_factory=lambda: defaultdict(list))
    offset_ns: int = 0


class _Publisher:
    def __init__(self, topic: Topic, sink: list[tuple[Topic, Any]]) -> None:
        self._topic, self._sink = topic, sink

    def put(self, message: Any) -> None:
        self._sink.append((self._topic, message))


class _Bus:
    """What the loop publishes, kept in order instead of sent."""

    def __init__(self) -> None:
        self.published: list[tuple[Topic, Any]] = []

    def publisher(self, topic: Topic) -> _Publisher:
        return _Publisher(topic, self.published)


class _Context:
    """The parts of ``ServiceContext`` the loop uses: its bus, clock, log, vehicle, status."""

    def __init__(self, config: ControlConfig, vehicle: VehicleDescription) -> None:
        self.config = config
        self.vehicle = vehicle
        self.bus = _Bus()
        self.clock = SimulationClock()
        self.log = EventLogger("control-replay", "error")

    def set_status(self, *_arguments: Any, **_keywords: Any) -> None:
        """The status is no output the replay compares."""


def _state_topic(config: ControlConfig) -> Topic:
    """Where control takes the vehicle state from (``state_source``)."""
    return (
        topics.SIM_TRUTH if config.state_source == "simulation_truth" else topics.PERCEPTION_STATE
    )


def _feeds(inputs: Inputs, config: ControlConfig) -> dict[Topic, Callable[[Any, float], object]]:
    """Where each input topic's message goes, as the service's callbacks put it (arrival
    time on control's clock, s)."""

    def commit(message: CommittedTrajectory, now_s: float) -> None:
        inputs.take_commit(message, message, "", inputs.commit_generation(), now_s)

    def mission_status(message: MissionStatus, _now_s: float) -> None:
        inputs.take_mission_status(message)

    return {
        _state_topic(config): lambda message, now_s: inputs.take_state(
            "vehicle_state", message, now_s
        ),
        topics.BRIDGE_GROUND_STATE: lambda m, now_s: inputs.take_state("ground_state", m, now_s),
        topics.BRIDGE_FLIGHT_STATE: lambda m, now_s: inputs.take_state("flight_state", m, now_s),
        topics.BRIDGE_ACTUATORS: lambda m, now_s: inputs.take_state("actuator_health", m, now_s),
        topics.RC_INPUT: lambda message, now_s: inputs.take_rc(message, now_s),
        topics.GCS_HEARTBEAT: lambda message, now_s: inputs.keep(inputs.gcs, message, now_s),
        topics.DECISION_TRAJECTORY: commit,
        topics.DECISION_MISSION_STATUS: mission_status,
        topics.CONTROL_MODE_REQUEST: lambda message, _now_s: inputs.request(message),
    }


def control_topics(config: ControlConfig) -> list[Topic]:
    """Every topic control's replay reads: its inputs and its outputs."""
    return [*_feeds(Inputs(config.gate, config.failsafes), config), *CONTROL_OUTPUTS]


def run_control(
    messages: Iterable[RecordedMessage], config: ControlConfig, vehicle: VehicleDescription
) -> ControlRun:
    """Step control's loop on the inputs of ``messages`` (a recording of
    ``config.vehicle_id``) at the live loop's recorded cycles, keeping what it publishes.

    The loop steps from the first recorded cycle at which every state feed control needs
    (vehicle state, ground state, RC where it is required) has been heard: before that the
    live loop had history the recording does not hold. The comparison starts from the cycle
    after the one that decides the operator's first request, which resets the rest of that
    history (failsafes latched while the stack came up, cleared by the request; the mode
    status's 10 Hz schedule)."""
    vehicle_id = config.vehicle_id
    context = _Context(config, vehicle)
    inputs = Inputs(config.gate, config.failsafes)
    feeds = {
        topic.key(vehicle_id): (feed, msgspec.json.Decoder(topic.message_type).decode)
        for topic, feed in _feeds(inputs, config).items()
    }
    outputs = {topic.key(vehicle_id) for topic in CONTROL_OUTPUTS}
    ground_key = topics.CONTROL_GROUND_COMMAND.key(vehicle_id)
    run = ControlRun()
    recorded_inputs: list[tuple[int, str, bytes]] = []
    offset_ns: int | None = None
    for message in messages:
        if message.key in feeds:
            recorded_inputs.append((message.log_time_ns, message.key, message.payload))
            continue
        is_reference = message.key.startswith(REFERENCE_PREFIX)
        key = message.key.removeprefix(REFERENCE_PREFIX)
        if key not in outputs:
            continue
        decoded = msgspec.json.decode(message.payload)
        (run.reference if is_reference else run.live)[decoded["stamp_s"]].append((key, decoded))
        if key == ground_key and not is_reference:
            lag_ns = message.log_time_ns - round(decoded["stamp_s"] * 1e9)
            offset_ns = lag_ns if offset_ns is None else min(offset_ns, lag_ns)
    if offset_ns is None:
        return run
    run.offset_ns = offset_ns
    loop = ControlLoop(config, context)  # type: ignore[arg-type]
    needed = {_state_topic(config).key(vehicle_id), topics.BRIDGE_GROUND_STATE.key(vehicle_id)}
    if config.gate.is_rc_required:
        needed.add(topics.RC_INPUT.key(vehicle_id))
    heard: set[str] = set()
    request_key = topics.CONTROL_MODE_REQUEST.key(vehicle_id)
    next_input = 0
    is_stepping = is_requested = is_comparing = False
    for cycle_s in sorted(run.live):
        if not any(key == ground_key for key, _ in run.live[cycle_s]):
            continue  # not a cycle: an output of a cycle whose ground command was lost
        while next_input < len(recorded_inputs):
            log_time_ns, key, payload = recorded_inputs[next_input]
            arrival_s = (log_time_ns - offset_ns) / 1e9
            if arrival_s > cycle_s:
                break
            next_input += 1
            feed, decode = feeds[key]
            context.clock.advance_to(arrival_s)
            feed(decode(payload), arrival_s)
            heard.add(key)
            is_requested = is_requested or (is_stepping and key == request_key)
        is_stepping = is_stepping or needed <= heard
        if not is_stepping:
            continue
        context.clock.advance_to(cycle_s)
        context.bus.published.clear()
        loop.step(inputs)
        run.cycles += 1
        for topic, message in context.bus.published:
            if topic is topics.DECISION_TASK:
                # Control hears its own task commands on the bus, as every subscriber does.
                inputs.take_task(message)
            if is_comparing:
                encoded = msgspec.json.encode(message)
                run.replayed[cycle_s].append((topic.key(vehicle_id), msgspec.json.decode(encoded)))
        if is_comparing:
            run.compared_s.append(cycle_s)
        is_comparing = is_requested
    return run


def compare(
    run: ControlRun,
    expected: Outputs,
    tolerances: Mapping[str, float],
    min_exact_share: float,
    is_shift_allowed: bool,
) -> Comparison:
    """The replayed outputs of ``run``'s compared cycles against ``expected``, topic by topic;
    ``is_shift_allowed``: a topic's messages that match, but for their stamps, the topic's
    expected messages just before or after instead (within ``SHIFT_WINDOW_S``) are no
    mismatch (a race with the live loop moves a transition by a cycle)."""
    comparison = Comparison(min_exact_share)
    expected_cycles: dict[str, list[float]] = defaultdict(list)
    for cycle_s in sorted(expected):
        for name in _by_topic(expected[cycle_s]):
            expected_cycles[name].append(cycle_s)
    for cycle_s in run.compared_s:
        expected_by_topic = _by_topic(expected.get(cycle_s, []))
        replayed_by_topic = _by_topic(run.replayed[cycle_s])
        for name in sorted(expected_by_topic.keys() | replayed_by_topic.keys()):
            replayed = replayed_by_topic.get(name, [])
            outcome = _compare_topic(
                cycle_s,
                name,
                expected_by_topic.get(name, []),
                replayed,
                tolerances,
                comparison.carried_offsets,
            )
            if (
                outcome.mismatches
                and is_shift_allowed
                and replayed
                and any(
                    not _compare_topic(
                        cycle_s,
                        name,
                        _by_topic(expected[neighbour_s])[name],
                        replayed,
                        tolerances,
                        comparison.carried_offsets,
                        SHIFTED_FIELDS,
                    ).mismatches
                    for neighbour_s in _neighbours(expected_cycles[name], cycle_s)
                )
            ):
                comparison.messages[name] = comparison.messages.get(name, 0) + len(replayed)
                shifted = comparison.shifted_messages.get(name, 0)
                comparison.shifted_messages[name] = shifted + len(replayed)
                continue
            comparison.add(name, outcome)
    return comparison


def _neighbours(cycles_s: list[float], cycle_s: float) -> list[float]:
    """The cycles of ``cycles_s`` (sorted) just before and just after ``cycle_s``, within
    ``SHIFT_WINDOW_S``."""
    index = bisect.bisect_left(cycles_s, cycle_s)
    after = index + 1 if index < len(cycles_s) and cycles_s[index] == cycle_s else index
    candidates = [cycles_s[index - 1]] if index > 0 else []
    candidates += [cycles_s[after]] if after < len(cycles_s) else []
    return [each for each in candidates if abs(each - cycle_s) <= SHIFT_WINDOW_S]


def _by_topic(messages: list[tuple[str, Any]]) -> dict[str, list[Any]]:
    """The messages by topic name (the key without ``landair/<vehicle>/``), in order."""
    by_topic: dict[str, list[Any]] = defaultdict(list)
    for key, message in messages:
        by_topic[key.split("/", 2)[2]].append(message)
    return by_topic


def _differences(
    recorded: Any, replayed: Any, path: str, ignored: frozenset[str]
) -> Iterable[tuple[str, float | None]]:
    """Each numeric leaf's deviation (``.field[index]`` path, replayed less recorded), and
    (path, None) for a leaf or shape that differs otherwise."""
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        for key in sorted(recorded.keys() | replayed.keys()):
            if key in ignored:
                continue
            if key not in recorded or key not in replayed:
                yield f"{path}.{key}", None
                continue
            yield from _differences(recorded[key], replayed[key], f"{path}.{key}", ignored)
    elif isinstance(recorded, list) and isinstance(replayed, list):
        if len(recorded) != len(replayed):
            yield f"{path}[]", None
            return
        for index, (left, right) in enumerate(zip(recorded, replayed, strict=True)):
            yield from _differences(left, right, f"{path}[{index}]", ignored)
    elif _is_number(recorded) and _is_number(replayed):
        yield path, float(replayed) - float(recorded)
    elif recorded != replayed:
        yield path, None


def _is_number(value: Any) -> bool:
    return isinstance(value, float | int) and not isinstance(value, bool)


def _compare_topic(
    cycle_s: float,
    name: str,
    expected: list[Any],
    replayed: list[Any],
    tolerances: Mapping[str, float],
    carried_offsets: Mapping[str, float],
    ignored: frozenset[str] = UNCOMPARED_FIELDS,
) -> TopicOutcome:
    """One topic's messages of one cycle against the expected ones, in order (the deviations
    of the topic's previous messages ``carried_offsets``, by ``topic:path``), but for the
    ``ignored`` fields."""
    outcome = TopicOutcome(messages=max(len(expected), len(replayed)))
    if len(expected) != len(replayed):
        outcome.mismatches.append(Mismatch(cycle_s, name, "count", len(expected), len(replayed)))
        return outcome
    for left, right in zip(expected, replayed, strict=True):
        is_exact = True
        for path, deviation in _differences(left, right, "", ignored):
            label = f"{name}:{INDEX.sub('', path).lstrip('.')}"
            limit = tolerances.get(label, DEFAULT_TOLERANCE)
            if deviation is None or not abs(deviation) <= limit:
                outcome.mismatches.append(
                    Mismatch(cycle_s, name, path, _at(left, path), _at(right, path))
                )
            if deviation is None:
                is_exact = False
                continue
            outcome.deviations[label] = max(outcome.deviations.get(label, 0.0), abs(deviation))
            carried = carried_offsets.get(f"{name}:{path}", 0.0)
            is_exact = is_exact and abs(deviation - carried) <= DEFAULT_TOLERANCE
            outcome.offsets[f"{name}:{path}"] = deviation
        outcome.exact_messages += is_exact
    return outcome


def _at(message: Any, path: str) -> Any:
    """The value at ``path`` (``.key[index]...``) of a decoded message, None if absent."""
    value = message
    for part in path.replace("[", ".[").split("."):
        if not part:
            continue
        if part.startswith("["):
            index = part[1:-1]
            if not index or not isinstance(value, list) or int(index) >= len(value):
                return None
            value = value[int(index)]
        elif isinstance(value, dict) and part in value:
            value = value[part]
        else:
            return None
    return value


def _control_config(metadata: Mapping[str, str], overrides: Sequence[str]) -> ControlConfig:
    return load_config(
        ControlConfig,
        [ROOT / path for path in json.loads(metadata["control_config"])],
        [*json.loads(metadata["control_overrides"]), *overrides],
    )


def write_replay_recording(
    source: IO[bytes],
    output: IO[bytes],
    control_configs: Sequence[str],
    commit: str,
    window_ns: tuple[int, int] | None = None,
    decision: Mapping[str, str] | None = None,
    plans: Sequence[RecordedPlan] = (),
) -> dict[str, int]:
    """Write the part of the recording ``source`` that control's replay reads (its inputs and
    outputs, logged within ``window_ns``: first and last log time, ns; None: all) to
    ``output``, with the reference: the outputs of control's replay on it now (``commit``:
    the project's commit), and the configs control ran with (``control_configs``: TOML files
    relative to the project's root) in the ``METADATA`` record, and decision's ``plans``
    (with ``decision``, the ``DECISION_METADATA`` record; None: no plans); the messages
    written per key."""
    metadata = {"control_config": json.dumps(list(control_configs)), "control_overrides": "[]"}
    config = _control_config(metadata, ())
    keys = {topic.key(config.vehicle_id) for topic in control_topics(config)}
    first_ns, last_ns = window_ns or (0, 2**63)
    messages = [
        message
        for message in read_recording(source)
        if message.key in keys and first_ns <= message.log_time_ns <= last_ns
    ]
    run = run_control(messages, config, load_vehicle(config.vehicle_file))
    channels = [channel for channel in recorded_topics(config.vehicle_id) if channel.key in keys]
    outputs = {topic.key(config.vehicle_id) for topic in CONTROL_OUTPUTS}
    channels += [
        dataclasses.replace(channel, key=REFERENCE_PREFIX + channel.key)
        for channel in channels
        if channel.key in outputs
    ]
    recorder = McapRecorder(output, channels + plan_channels())
    recorder.add_metadata(METADATA, metadata | {"vehicle_id": config.vehicle_id, "commit": commit})
    if decision is not None:
        recorder.add_metadata(DECISION_METADATA, dict(decision))
        for plan in plans:
            recorder.record(PLAN_REQUEST_KEY, plan.request, plan.log_time_ns)
            recorder.record(PLAN_RESULT_KEY, plan.result, plan.log_time_ns)
    for message in messages:
        recorder.record(message.key, message.payload, message.log_time_ns)
    for cycle_s in run.compared_s:
        log_time_ns = round(cycle_s * 1e9) + run.offset_ns
        for key, decoded in run.replayed[cycle_s]:
            recorder.record(REFERENCE_PREFIX + key, msgspec.json.encode(decoded), log_time_ns)
    recorder.close()
    return recorder.counts


@dataclass(frozen=True)
class RecordedPlan:
    """A plan query sent to the live decision during a run (logged at ``log_time_ns``, the
    recorder's clock, ns), and decision's answer (both as JSON)."""

    log_time_ns: int
    request: bytes
    result: bytes


def plan_channels() -> list[RecordedTopic]:
    """The channels of the recorded plan queries and answers."""
    query = topics.DECISION_PLAN
    channels = []
    for key, message_type in (
        (PLAN_REQUEST_KEY, query.request_type),
        (PLAN_RESULT_KEY, query.reply_type),
    ):
        schema = json.dumps(msgspec.json.schema(message_type), indent=2, sort_keys=True)
        encoding = f"application/json;{message_type.__name__}/v{query.version}"
        channels.append(RecordedTopic(key, message_type.__name__, schema, encoding, True))
    return channels


def replay_plans(
    metadata: Mapping[str, str], plans: Iterable[RecordedPlan], overrides: Sequence[str] = ()
) -> Comparison:
    """Decision's recorded plan queries answered again, as decision's ``PlanHandler`` answers
    them, on the recorded map (``metadata``: the ``DECISION_METADATA`` record), with
    decision's configs and ``overrides`` on top (and ``REPLAY_IMPROVEMENT_TIME_S``), against
    its answers in the run: every number within ``DEFAULT_TOLERANCE``, every other field
    exactly."""
    config = load_config(
        DecisionServiceConfig,
        [ROOT / path for path in json.loads(metadata["decision_config"])],
        [f"decision.search.improvement_time_s={REPLAY_IMPROVEMENT_TIME_S}", *overrides],
    )
    vehicle = load_vehicle(config.vehicle_file)
    world = decode_world((ROOT / metadata["world_file"]).read_bytes())
    handler = PlanHandler(world, config.decision, vehicle, config.max_inline_world_cells)
    comparison = Comparison(1.0)
    name = PLAN_RESULT_KEY.removeprefix(REFERENCE_PREFIX)
    try:
        for plan in plans:
            answer = handler(msgspec.json.decode(plan.request, type=PlanRequest))
            result = answer.result() if isinstance(answer, Future) else answer
            replayed = msgspec.json.decode(msgspec.json.encode(result))
            expected = msgspec.json.decode(plan.result)
            # Each plan stands alone: no offset carried from the one before.
            outcome = _compare_topic(plan.log_time_ns / 1e9, name, [expected], [replayed], {}, {})
            comparison.add(name, outcome)
    finally:
        handler.inline_worker.shutdown(wait=False)
    return comparison


def recorded_plans(messages: Iterable[RecordedMessage]) -> list[RecordedPlan]:
    """The plan queries of a recording with their answers, in order."""
    requests = [message for message in messages if message.key == PLAN_REQUEST_KEY]
    results = [message for message in messages if message.key == PLAN_RESULT_KEY]
    return [
        RecordedPlan(request.log_time_ns, request.payload, result.payload)
        for request, result in zip(requests, results, strict=True)
    ]


def replay_recording(
    stream: IO[bytes], overrides: Sequence[str] = (), decision_overrides: Sequence[str] = ()
) -> ProcessReplay:
    """Replay control on a recording ``write_replay_recording`` wrote, with the configs in
    its metadata and ``overrides`` on top (a test's changed gain), against the live run and
    the reference, and decision's plan queries in it (``decision_overrides`` on decision's
    configs); ``RecordingError`` for a file that is none."""
    metadata = read_metadata(stream, METADATA)
    if metadata is None:
        raise RecordingError(f"no {METADATA} metadata: not written for a process replay")
    stream.seek(0)
    decision_metadata = read_metadata(stream, DECISION_METADATA)
    stream.seek(0)
    config = _control_config(metadata, overrides)
    messages = list(read_recording(stream))
    run = run_control(messages, config, load_vehicle(config.vehicle_file))
    return ProcessReplay(
        cycles=run.cycles,
        compared_cycles=len(run.compared_s),
        live=compare(run, run.live, TOLERANCES, MIN_EXACT_SHARE, is_shift_allowed=True),
        reference=(
            compare(run, run.reference, {}, 1.0, is_shift_allowed=False) if run.reference else None
        ),
        plans=(
            replay_plans(decision_metadata, recorded_plans(messages), decision_overrides)
            if decision_metadata is not None
            else None
        ),
    )


def format_comparison(
    comparison: Comparison, title: str, tolerances: Mapping[str, float], shown: int = 10
) -> str:
    """One comparison as text: its verdict, the exact share of every output topic, the
    largest deviation of every numeric field beside its tolerance, the first ``shown``
    mismatches."""
    verdict = "match" if comparison.is_match else "MISMATCH"
    lines = [
        f"{title}: {len(comparison.mismatches)} outside the tolerance: {verdict}",
        f"  {'output':<32} {'messages':>9} {'exact':>8} {'shifted':>8}  (exact: at least "
        f"{comparison.min_exact_share:.0%})",
    ]
    for topic in sorted(comparison.messages):
        share = comparison.exact_share(topic)
        shifted = comparison.shifted_messages.get(topic, 0)
        lines.append(f"  {topic:<32} {comparison.messages[topic]:>9} {share:>8.1%} {shifted:>8}")
    lines.append(f"  {'output:field':<48} {'max deviation':>14} {'tolerance':>10}")
    for label in sorted(comparison.deviations):
        limit = tolerances.get(label, DEFAULT_TOLERANCE)
        lines.append(f"  {label:<48} {comparison.deviations[label]:>14.3g} {limit:>10.3g}")
    for mismatch in comparison.mismatches[:shown]:
        lines.append(
            f"  at {mismatch.cycle_s:.3f} s {mismatch.topic} {mismatch.path}: "
            f"expected {mismatch.expected!r}, replayed {mismatch.replayed!r}"
        )
    if len(comparison.mismatches) > shown:
        lines.append(f"  ... {len(comparison.mismatches) - shown} more")
    return "\n".join(lines)


def format_replay(replay: ProcessReplay) -> str:
    """A replay as text: cycles, then both comparisons."""
    parts = [
        f"control replayed: {replay.cycles} cycles, {replay.compared_cycles} compared: "
        + ("match" if replay.is_match else "MISMATCH"),
        format_comparison(replay.live, "against the live run", TOLERANCES),
    ]
    if replay.reference is None:
        parts.append("against the reference replay: none in the file")
    else:
        parts.append(format_comparison(replay.reference, "against the reference replay", {}))
    if replay.plans is None:
        parts.append("decision's plans: none in the file")
    else:
        parts.append(format_comparison(replay.plans, "decision's plans against the run's", {}))
    return "\n".join(parts)
