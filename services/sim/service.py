"""The simulator's bus shell: steps the simulation and publishes clock, truth and sensors.

Topics are published at their registry rates in real time; stamps are simulation time, so
with ``speed_up`` > 1 a subscriber sees more simulated seconds per message. The IMU, GPS,
magnetometer, barometer and the object detector are sampled in the physics loop at their own
rates (simulation time) and published at the next tick after their release (IMU samples in
one batch); the ultrasonic ranges and the camera's detections are taken when they are
published. The camera's picture (``sim/camera_image``) is rendered and encoded on a thread of
its own at its own rate (real time), from the pose read under the simulation's lock: the
physics loop and the 100 Hz publishing never wait for a picture.
"""

from __future__ import annotations

import math
import threading
import time

import msgspec

from runtime.bus import Publisher
from runtime.command_authority import SequencedPublisher, new_sender_id
from runtime.config import ServiceConfig
from runtime.service import ServiceContext
from schemas import topics
from schemas.base import Message
from schemas.interfaces import INTERFACES
from schemas.sensors import CameraImage
from schemas.status import ClockTick
from schemas.vehicle import MotorFaultInjection, SimulatorReport
from services.sim.camera_view import encode, render
from services.sim.simulation import RunningSimulation, Simulation, SimulatorError, SimulatorSettings

PUBLISH_RATE_HZ = 100.0


class SimServiceConfig(ServiceConfig, frozen=True, kw_only=True):
    """``simulator``: world, start, transports, plant deviation and autopilot settings; the
    vehicle is the description every service reads (``vehicle_file``)."""

    simulator: SimulatorSettings = msgspec.field(default_factory=SimulatorSettings)


def main(context: ServiceContext[SimServiceConfig]) -> None:
    """Open the simulated vehicle's interfaces and publish until stopped."""
    settings = context.config.simulator
    if not context.config.is_simulation:
        context.log.error("the simulator publishes simulation-only topics: set is_simulation=true")
        raise SystemExit(2)
    try:
        simulation = Simulation(settings, context.vehicle)
    except SimulatorError as error:
        context.log.error("cannot start the simulator", detail=str(error))
        raise SystemExit(2) from None
    running = RunningSimulation(simulation)
    bus = context.bus
    # The true state in sequence, as every state control may take (state_source).
    sender = new_sender_id("sim")
    publishers: dict[topics.Topic, Publisher | SequencedPublisher] = {
        topic: SequencedPublisher(bus.publisher(topic), sender)
        if topic is topics.SIM_TRUTH
        else bus.publisher(topic)
        for topic in INTERFACES["sim"].publishes
    }
    receiver = simulation.rc_receiver
    if receiver is not None:
        bus.subscribe(
            topics.SIM_TRANSMITTER, lambda message: receiver.control(message, time.monotonic())
        )

    def on_motor_fault(fault: MotorFaultInjection) -> None:
        try:
            with simulation.lock:
                simulation.escs.inject(fault.motor, fault.kind)
        except ValueError as error:
            context.log.warning("motor fault refused", detail=str(error))
            return
        context.log.warning("motor fault injected", motor=fault.motor, kind=fault.kind)

    bus.subscribe(topics.SIM_MOTOR_FAULT, on_motor_fault)
    context.log.info(
        "simulator up",
        world=simulation.world.name,
        can_interface=simulation.can_interface,
        can_channel=simulation.can_channel,
        mavlink_url=simulation.autopilot.connection_url,
        rc_sbus_port=receiver.path if receiver is not None else "",
    )
    tick = 0
    sensors = simulation.sensors

    def due(topic: topics.Topic) -> bool:
        every = max(1, round(PUBLISH_RATE_HZ / topic.rate_hz))
        return tick % every == 0

    def step() -> None:
        nonlocal tick
        now = simulation.clock.now_s()
        messages: list[tuple[topics.Topic, Message]] = [
            (topics.SIM_CLOCK, ClockTick(stamp_s=now, speed_factor=settings.speed_up))
        ]
        if due(topics.SIM_TRUTH):
            messages.append((topics.SIM_TRUTH, simulation.truth()))
        with simulation.lock:
            state = simulation.physics.state
            released = sensors.take_due(now)
            # The same readings are the flight controller's own sensors on MAVLink.
            simulation.autopilot.take_sensors(released)
            if released.imu is not None:
                messages.append((topics.SIM_IMU, released.imu))
            messages += [(topics.SIM_GPS, fix) for fix in released.gps]
            messages += [(topics.SIM_MAGNETOMETER, field) for field in released.magnetometer]
            messages += [(topics.SIM_BAROMETER, reading) for reading in released.barometer]
            scans = simulation.object_detector.take_due()
            messages += [(topics.SIM_OBJECTS, scan) for scan in scans]
            if due(topics.SIM_ULTRASONIC):
                messages.append((topics.SIM_ULTRASONIC, sensors.ultrasonic(now, state)))
            if settings.sensors.vision.is_enabled and due(topics.SIM_VISION):
                messages.append((topics.SIM_VISION, simulation.camera.detect(now, state)))
            if due(topics.SIM_AIRSPEED):
                messages.append((topics.SIM_AIRSPEED, sensors.airspeed(now, state)))
            if due(topics.SIM_REPORT):
                can_counters = simulation.can_endpoint.counters
                report = SimulatorReport(
                    stamp_s=now,
                    can_interface=simulation.can_interface,  # type: ignore[arg-type]
                    can_channel=simulation.can_channel,
                    mavlink_url=simulation.autopilot.connection_url,
                    speed_up=settings.speed_up,
                    collision_count=state.collision_count,
                    geofence_breach_count=state.geofence_breach_count,
                    recent_events=list(state.events[-10:]),
                    can_overflow_count=can_counters["overflow"],
                    rc_sbus_port=receiver.path if receiver is not None else "",
                )
                messages.append((topics.SIM_REPORT, report))
                counters = {f"can_{name}": count for name, count in can_counters.items()}
                counters |= picture_counts
                counters |= {
                    f"mavlink_signing_{name}": count
                    for name, count in simulation.autopilot.signing_counters.items()
                }
                if receiver is not None:
                    counters |= receiver.counters
                if state.collision_count or state.geofence_breach_count:
                    context.set_status(
                        "degraded",
                        f"{state.collision_count} collisions, "
                        f"{state.geofence_breach_count} geofence breaches",
                        [f"collision: {event}" for event in state.events[-5:]],
                        counters,
                    )
                else:
                    context.set_status("ok", counters=counters)
        for topic, message in messages:
            publishers[topic].put(message)
        tick += 1

    camera = settings.camera_view
    picture_counts = {"camera_images": 0, "camera_render_failures": 0}

    def publish_pictures() -> None:
        period_s = 1.0 / camera.rate_hz
        while not context.stop_event.wait(period_s):
            position_m, yaw_rad = simulation.pose()
            stamp_s = simulation.clock.now_s()
            try:
                data = encode(render(simulation.world, camera, position_m, yaw_rad), camera)
            except (ValueError, OSError) as error:  # the encoder's refusal: logged, counted
                picture_counts["camera_render_failures"] += 1
                context.log.error("camera picture failed", detail=str(error))
                continue
            publishers[topics.SIM_CAMERA_IMAGE].put(
                CameraImage(
                    stamp_s=stamp_s,
                    encoding=camera.encoding,
                    width_px=camera.width_px,
                    height_px=camera.height_px,
                    position_m=position_m,
                    yaw_rad=math.remainder(yaw_rad, 2.0 * math.pi),
                    field_of_view_rad=camera.field_of_view_rad,
                    data=data,
                )
            )
            picture_counts["camera_images"] += 1

    pictures = threading.Thread(target=publish_pictures, name="sim-camera", daemon=True)
    if camera.is_enabled:
        pictures.start()
    try:
        context.rate_loop(PUBLISH_RATE_HZ, step)
    finally:
        if pictures.is_alive():
            pictures.join(timeout=5.0)
        running.close()
