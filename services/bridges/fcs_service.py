"""The FCS bridge's bus shell: setpoints and flight commands in, MAVLink out, state out.

``python -m services.bridges.fcs_service --config FILE``. The pilot's sticks in the air
(``control/flight_sticks``) go out as RC override the moment they are taken, on the bus's
thread, so that they reach the autopilot within control's cycle. Discrete commands (arm, take-off,
land, ...) block on the autopilot, so the executor (``fcs_commands``) runs them on its worker
thread, with their deadlines and safety commands first, while the main loop keeps heartbeats
and setpoints flowing. Only the owner's setpoints and commands reach the bridge (the
commander control announces on ``control/mode``), each topic with its own
``command_authority`` (the holds-win rule for setpoints only: the executor ranks
safety commands itself); the others are counted (``setpoints_<drop>``, ``flight_commands_<drop>``
in the status) and logged once per episode. With ``signing`` (MAVLink 2 signing), a required
key that is missing, unreadable or malformed stops the bridge before it opens the link (exit
2); the frames refused as unsigned, signed with another key or replayed are counted in the
status (``signing_unsigned_refused``, ``signing_bad_signatures``, ``signing_replays``, with
``signing_signed_accepted`` and ``signing_unsigned_accepted``). With ``alignment``, the
states of one perception publisher (in sequence, as control takes them) keep the offset
between perception's frame and the autopilot's, which control's position targets are moved
by (``frame_alignment``); its counters and the offset are in the status.
"""

from __future__ import annotations

import threading
from typing import Annotated, Any

import msgspec

from landlib.mavlink_signing import (
    REFUSAL_COUNTERS,
    SigningError,
    SigningGuard,
    SigningSettings,
)
from runtime.command_authority import (
    DROPS,
    AuthoritySettings,
    CommandAuthority,
    SequencedPublisher,
    Verdict,
    log_verdict,
    new_sender_id,
)
from runtime.config import ServiceConfig
from runtime.service import ServiceContext, run_service
from runtime.simulator_discovery import wait_for_simulator
from schemas import topics
from schemas.base import Positive
from schemas.vehicle import FlightCommand, FlightSetpoint, FlightSticks, ModeStatus, VehicleState
from services.bridges.actuator_health import ActuatorHealthSettings, ActuatorMonitor
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.fcs_commands import FlightCommandExecutor
from services.bridges.fcs_estimate import EstimateRelay
from services.bridges.fcs_sensors import SensorRelay
from services.bridges.frame_alignment import AlignmentSettings, FrameAlignment
from services.bridges.mavlink_link import COMPANION_COMPONENT_ID, MavlinkLink

LOOP_RATE_HZ = 20.0
MavlinkId = Annotated[int, msgspec.Meta(ge=1, le=255)]


class FcsServiceConfig(ServiceConfig, frozen=True, kw_only=True):
    """``url``: the MAVLink connection (``udpout:``/``udpin:``/``tcp:``/serial device);
    ``system_id``: the vehicle's MAVLink system id (the autopilot's SYSID_THISMAV), which the
    bridge shares as the vehicle's companion computer, with ``component_id`` 191
    (MAV_COMP_ID_ONBOARD_COMPUTER); ``from_simulator``: take the URL from the simulator;
    ``relay_sensors``: ask the autopilot for its IMU, magnetometer and barometer (HIGHRES_IMU
    at ``sensor_rate_hz``) and relay them with its GPS fixes on ``bridges/imu`` ...: what
    perception fuses on the vehicle; ``actuators``: the limits of the ESC and motor verdicts
    published on ``bridges/actuators`` (one record per rotor of the vehicle description);
    ``relay_estimate``: ask the autopilot for its estimate with its covariance (ODOMETRY at
    the telemetry rate) and relay it on ``bridges/flight_estimate`` (an autopilot that does
    not stream it, as ArduPilot, leaves the topic silent); ``signing``: MAVLink 2 signing of
    the link (``landlib.mavlink_signing``: the key file, whether it is required, the link id);
    ``alignment``: control's position targets moved into the autopilot's frame by the offset
    between its estimate and perception's (``frame_alignment``).
    """

    url: str = "udpout:127.0.0.1:14550"
    system_id: MavlinkId = 1
    component_id: MavlinkId = COMPANION_COMPONENT_ID
    fcs: FcsBridgeSettings = msgspec.field(default_factory=FcsBridgeSettings)
    from_simulator: bool = False
    simulator_timeout_s: Positive = 30.0
    authority: AuthoritySettings = msgspec.field(default_factory=AuthoritySettings)
    relay_sensors: bool = False
    sensor_rate_hz: Annotated[float, msgspec.Meta(ge=50.0, le=1000.0)] = 200.0
    actuators: ActuatorHealthSettings = msgspec.field(default_factory=ActuatorHealthSettings)
    relay_estimate: bool = True
    signing: SigningSettings = msgspec.field(default_factory=SigningSettings)
    alignment: AlignmentSettings = msgspec.field(default_factory=AlignmentSettings)


def main(context: ServiceContext[FcsServiceConfig]) -> None:
    """Connect, bridge until stopped, close the link."""
    config = context.config
    try:
        signing = SigningGuard.from_settings(config.signing)
    except SigningError as error:
        context.log.error("cannot set up MAVLink signing", detail=str(error))
        raise SystemExit(2) from None
    url = config.url
    if config.from_simulator:
        report = wait_for_simulator(context, config.simulator_timeout_s)
        if report is None:
            context.log.error("no simulator report: cannot find the autopilot")
            raise SystemExit(1)
        url = report.mavlink_url
    clock = context.clock
    try:
        link = MavlinkLink(url, config.system_id, config.component_id, signing)
    except Exception as error:  # pymavlink raises OSError, ValueError, SerialException ...
        context.log.error("cannot open MAVLink", url=url, detail=str(error))
        raise SystemExit(1) from None
    if signing is not None:
        context.log.info(
            "MAVLink signing on",
            link_id=config.signing.link_id,
            unsigned="refused" if config.signing.required else "accepted and counted",
        )
    sensors = None
    if config.relay_sensors:
        sensor_publishers: dict[type, Any] = {
            topic.message_type: context.bus.publisher(topic)
            for topic in (
                topics.BRIDGE_IMU,
                topics.BRIDGE_GPS,
                topics.BRIDGE_MAGNETOMETER,
                topics.BRIDGE_BAROMETER,
            )
        }
        sensors = SensorRelay(
            lambda message: sensor_publishers[type(message)].put(message),
            1.0 / config.sensor_rate_hz,
        )
    actuators = ActuatorMonitor(config.actuators, context.vehicle.air.rotor_count)
    estimates = None
    if config.relay_estimate:
        estimate_publisher = context.bus.publisher(topics.BRIDGE_FLIGHT_ESTIMATE)
        estimates = EstimateRelay(estimate_publisher.put, config.fcs.origin_m)
    alignment = FrameAlignment(config.alignment) if config.alignment.is_enabled else None
    bridge = FcsBridge(
        link,
        config.fcs,
        clock.now_s,
        lambda text: context.log.info(text),
        sensors,
        actuators,
        estimates,
        alignment,
    )
    bridge.start()
    executor = FlightCommandExecutor(bridge, clock.now_s, lambda text: context.log.info(text))
    executor.start()

    setpoint_authority = CommandAuthority(config.authority)
    command_authority = CommandAuthority(
        msgspec.structs.replace(config.authority, hold_priority_s=0.0)
    )
    sticks_authority = CommandAuthority(config.authority)
    # Perception's stamps are its sensors' clock: their age is not judged here, only who
    # publishes and in what order.
    state_authority = CommandAuthority(
        AuthoritySettings(max_age_s=None, hold_priority_s=0.0), noun="state"
    )
    lock = threading.Lock()

    def admit(
        authority: CommandAuthority,
        what: str,
        command: FlightCommand | FlightSetpoint | FlightSticks,
    ) -> tuple[Verdict, float]:
        with lock:
            now_s = clock.now_s()
            verdict = authority.admit(
                command.sender, command.sequence, command.stamp_s, command.source == "hold", now_s
            )
        log_verdict(context.log, verdict, command.sender, what.replace("_", " "))
        if not verdict.is_taken:
            context.bus.count(f"{what}s_{verdict.outcome}")
        return verdict, now_s

    def on_command(command: FlightCommand) -> None:
        verdict, now_s = admit(command_authority, "flight_command", command)
        if verdict.is_taken:
            executor.submit(command, now_s)

    def on_setpoint(setpoint: FlightSetpoint) -> None:
        verdict, now_s = admit(setpoint_authority, "setpoint", setpoint)
        if verdict.is_taken and not bridge.set_setpoint(setpoint, now_s):
            context.bus.count("setpoints_ignored")

    def on_sticks(sticks: FlightSticks) -> None:
        verdict, now_s = admit(sticks_authority, "stick", sticks)
        if verdict.is_taken and not bridge.fly_sticks(sticks, now_s):
            context.bus.count("sticks_ignored")

    def on_state(state: VehicleState) -> None:
        if state.estimate is not None and state.estimate.health == "invalid":
            return
        with lock:
            now_s = clock.now_s()
            verdict = state_authority.admit(
                state.sender, state.sequence, state.stamp_s, False, now_s
            )
        if verdict.is_taken:
            bridge.observe_estimate(state.position_m, now_s)
        else:
            context.bus.count(f"states_{verdict.outcome}")

    sender = new_sender_id("fcs_bridge")
    publisher = SequencedPublisher(context.bus.publisher(topics.BRIDGE_FLIGHT_STATE), sender)
    actuator_publisher = SequencedPublisher(context.bus.publisher(topics.BRIDGE_ACTUATORS), sender)
    for what in ("setpoint", "flight_command", "stick"):
        for outcome in DROPS:
            context.bus.count(f"{what}s_{outcome}", 0)  # in the status from the start

    def on_mode(mode: ModeStatus) -> None:
        with lock:
            now_s = clock.now_s()
            for authority in (setpoint_authority, command_authority, sticks_authority):
                authority.announce(mode.sender, now_s)

    context.bus.subscribe(topics.CONTROL_MODE, on_mode)
    context.bus.subscribe(topics.CONTROL_FLIGHT_COMMAND, on_command)
    context.bus.subscribe(topics.CONTROL_FLIGHT_SETPOINT, on_setpoint)
    context.bus.subscribe(topics.CONTROL_FLIGHT_STICKS, on_sticks)
    if alignment is not None:
        context.bus.subscribe(topics.PERCEPTION_STATE, on_state)
    every = max(1, round(LOOP_RATE_HZ / topics.BRIDGE_FLIGHT_STATE.rate_hz))
    tick = 0

    def step() -> None:
        nonlocal tick
        now = clock.now_s()
        bridge.tick(now)
        tick += 1
        if tick % every:
            return
        report = executor.report()
        state = msgspec.structs.replace(
            bridge.flight_state(now),
            command_id=report.command_id,
            command_action=report.action,
            command_result=report.result,
            command_reason=report.reason,
        )
        publisher.put(state)
        health = bridge.actuator_health(now)
        if health is not None:
            actuator_publisher.put(health)
        context.bus.record_highest("esc_groups_in", actuators.counters["esc_groups_in"])
        for name, count in link.signing_counters.items():
            context.bus.record_highest(f"signing_{name}", count)
        for relay in (sensors, estimates, alignment):
            if relay is not None:
                for name, count in list(relay.counters.items()):
                    context.bus.record_highest(name, count)
        if not bridge.is_receiving:
            context.set_status("fault", "MAVLink receive thread stopped")
        elif not executor.is_working:
            context.set_status("fault", "flight command worker stopped")
        elif not state.is_connected:
            signing_counters = link.signing_counters
            refused = sum(signing_counters.get(name, 0) for name in REFUSAL_COUNTERS)
            context.set_status(
                "degraded",
                f"no heartbeat from the autopilot at {url}"
                + (f" (frames refused by MAVLink signing: {refused})" if refused else ""),
            )
        elif sensors is not None and not sensors.counters["imu_samples"]:
            context.set_status("degraded", "no IMU samples from the autopilot (HIGHRES_IMU)")
        elif state.is_manual_takeover:
            context.set_status("degraded", state.last_event)
        elif health is not None and health.faulty:
            faults = [f"{motor.name}: {motor.reason}" for motor in health.motors if motor.reason]
            context.set_status("degraded", f"motor faults: {', '.join(health.faulty)}", faults)
        else:
            offset = (
                ", frame offset ({:.2f}, {:.2f}, {:.2f}) m".format(*bridge.frame_offset_m)
                if alignment is not None
                else ""
            )
            context.set_status("ok", f"{state.flight_mode}, {state.command_reason}{offset}")

    try:
        context.rate_loop(LOOP_RATE_HZ, step)
    finally:
        executor.close()
        bridge.close()
        link.close()


if __name__ == "__main__":
    raise SystemExit(run_service("fcs_bridge", FcsServiceConfig, main))
