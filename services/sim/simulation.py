"""The simulator without the bus: world, physics, VCU on CAN, autopilot on MAVLink, sensors.

``Simulation`` owns every resource it opens (the pty or vcan endpoint, the MAVLink socket,
their threads) and ``close`` releases them. ``run`` steps it in real time times
``speed_up``, driving a simulation clock (the runtime's ``SimulationClock``) that other
services and tests can follow.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Literal

import msgspec

from landlib.geodesy import DEFAULT_ORIGIN_GEODETIC, GeodesyError, check_origin
from landlib.mavlink_signing import SigningError, SigningGuard, SigningSettings
from landlib.vcu_dbc import VcuDatabase
from landlib.world import Grid, ground_keep_outs, rasterise
from runtime.clock import SimulationClock
from schemas.base import Positive
from schemas.vehicle import VehicleState
from schemas.vehicle_description import VehicleDescription
from schemas.world import World, WorldError, decode_world
from services.sim.autopilot_estimate import AutopilotEstimate
from services.sim.camera_view import CameraViewSettings
from services.sim.can_endpoint import CanEndpoint, SlcanPtyDevice, SocketCanEndpoint, vcan_exists
from services.sim.copter import AutopilotSettings, SimulatedCopter
from services.sim.escs import EscBank, EscSettings
from services.sim.mavlink_autopilot import MavlinkAutopilot
from services.sim.objects import ObjectDetector
from services.sim.physics import Physics, PlantDeviation
from services.sim.rc_receiver import RcReceiverSettings, SimulatedRcReceiver
from services.sim.sensors import SensorSettings, SensorSuite
from services.sim.vcu_device import SimulatedVcu
from services.sim.vision import SimulatedCamera


class SimulatorError(RuntimeError):
    """The simulator cannot start: the message says why (bad world, bad start, busy port)."""


class SimulatorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``can_transport``: "auto" uses socketcan ``can_channel`` when it exists, else slcan on a
    pty; ``mavlink_url``: the autopilot's loopback endpoint (port 0 = ephemeral);
    ``mavlink_signing``: the autopilot's MAVLink 2 signing (``landlib.mavlink_signing``: key
    file, whether unsigned frames are refused, link id);
    ``physics_rate_hz``: steps per simulated second; ``speed_up``: simulated per real second;
    ``plant``: how the simulated vehicle deviates from the vehicle description on purpose;
    ``rc``: the simulated land-air remote and its SBUS receiver; ``sensors``: the simulated
    sensors' rates and errors (``services/sim/sensors.py``); ``camera_view``: the forward
    camera's picture for the ground station (``services/sim/camera_view.py``); ``escs``: the
    rotors' ESCs, motors and battery pack, with injected motor faults
    (``services/sim/escs.py``).
    The vehicle itself is the description (``deploy/vehicle.toml``), given to ``Simulation``."""

    world_path: str = "worlds/river.json"
    start_m: tuple[float, float] = (5.0, 5.0)
    start_yaw_rad: float = 0.0
    can_transport: Literal["auto", "slcan", "socketcan"] = "auto"
    can_channel: str = "vcan0"
    mavlink_url: str = "udpin:127.0.0.1:0"
    mavlink_signing: SigningSettings = msgspec.field(default_factory=SigningSettings)
    physics_rate_hz: Positive = 100.0
    speed_up: Positive = 1.0
    plant: PlantDeviation = msgspec.field(default_factory=PlantDeviation)
    autopilot: AutopilotSettings = msgspec.field(default_factory=AutopilotSettings)
    sensors: SensorSettings = msgspec.field(default_factory=SensorSettings)
    rc: RcReceiverSettings = msgspec.field(default_factory=RcReceiverSettings)
    camera_view: CameraViewSettings = msgspec.field(default_factory=CameraViewSettings)
    escs: EscSettings = msgspec.field(default_factory=EscSettings)


def load_world(path: str | Path) -> World:
    """Read and validate a world file; ``SimulatorError`` names the file and the problem."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise SimulatorError(f"cannot read world file {path}: {error.strerror}") from None
    try:
        return decode_world(data)
    except WorldError as error:
        raise SimulatorError(f"cannot load world {path}: {error}") from None


class Simulation:
    """One simulated ``vehicle`` in one world, reachable over CAN and MAVLink.

    The collision check inflates the world's obstacles by the vehicle's
    ``inflation_radius_m`` (half its width), as the planners do.
    """

    def __init__(
        self,
        settings: SimulatorSettings,
        vehicle: VehicleDescription,
        world: World | None = None,
    ) -> None:
        if not settings.physics_rate_hz > 0 or not settings.speed_up > 0:
            raise SimulatorError("physics_rate_hz and speed_up must be positive")
        self.settings = settings
        self.world = world if world is not None else load_world(settings.world_path)
        self.vehicle = vehicle
        self.grid: Grid = rasterise(self.world, vehicle.inflation_radius_m)
        self.clock = SimulationClock(0.0)
        self.lock = threading.Lock()
        try:
            self.physics = Physics(
                vehicle, settings.plant, self.grid, settings.start_m, settings.start_yaw_rad,
                ground_keep_outs(self.world, vehicle.inflation_radius_m),
            )
        except ValueError as error:
            raise SimulatorError(str(error)) from None
        origin = self.world.origin_geodetic or DEFAULT_ORIGIN_GEODETIC
        try:
            check_origin(origin)
        except GeodesyError as error:
            raise SimulatorError(f"world {self.world.name!r}: {error}") from None
        self.sensors = SensorSuite(settings.sensors, self.grid, origin)
        self.camera = SimulatedCamera(settings.sensors.vision, self.world, settings.sensors.seed)
        self.object_detector = ObjectDetector(
            settings.sensors.objects, self.world, settings.sensors.seed
        )
        self.copter = SimulatedCopter(settings.autopilot, self.physics, boot_s=0.0)
        try:
            self.escs = EscBank(settings.escs, vehicle)
        except ValueError as error:
            raise SimulatorError(str(error)) from None
        self.vcu = SimulatedVcu(VcuDatabase(), vehicle)
        self.can_endpoint: CanEndpoint
        use_vcan = settings.can_transport == "socketcan" or (
            settings.can_transport == "auto" and vcan_exists(settings.can_channel)
        )
        if use_vcan:
            endpoint = SocketCanEndpoint(settings.can_channel, self.vcu.on_frame)
            self.can_interface, self.can_channel = "socketcan", settings.can_channel
        else:
            pty = SlcanPtyDevice(self.vcu.on_frame)
            self.can_interface, self.can_channel = "slcan", pty.path
            endpoint = pty  # type: ignore[assignment]
        self.can_endpoint = endpoint
        self.vcu.attach(endpoint)
        try:
            signing = SigningGuard.from_settings(settings.mavlink_signing)
        except SigningError as error:
            endpoint.close()
            raise SimulatorError(f"autopilot MAVLink signing: {error}") from None
        try:
            self.autopilot = MavlinkAutopilot(
                self.copter,
                self.sensors,
                self.escs,
                AutopilotEstimate(settings.autopilot.estimate, settings.sensors.seed),
                settings.mavlink_url,
                self.clock.now_s,
                origin,
                self.lock,
                signing,
            )
        except (OSError, ValueError) as error:
            endpoint.close()
            raise SimulatorError(f"cannot open the autopilot endpoint: {error}") from None
        try:
            self.rc_receiver = SimulatedRcReceiver(settings.rc) if settings.rc.is_enabled else None
        except OSError as error:
            self.autopilot.close()
            endpoint.close()
            raise SimulatorError(f"cannot open the RC receiver's pty: {error}") from None
        self._steering_target_rad = 0.0

    def step(self) -> None:
        """Advance one physics step (1 / ``physics_rate_hz`` simulated seconds)."""
        dt = 1.0 / self.settings.physics_rate_hz
        with self.lock:
            now = self.clock.now_s() + dt
            self.clock.advance_to(now)
            command = self.vcu.ground_input(now)
            self._steering_target_rad = command.steering_angle_rad
            if not self.copter.step(now, dt) and not self.physics.state.is_airborne:
                self.physics.step_ground(
                    dt,
                    command.target_speed_m_s,
                    command.steering_angle_rad,
                    command.brake_fraction,
                    command.is_drive_enabled,
                )
            state = self.physics.state
            self.escs.step(
                now,
                dt,
                state.rotor_thrust_n,
                state.power_w,
                self.physics.plant.weight_n,
                self.physics.battery_fraction,
            )
            self.physics.rotor_authority = self.escs.working_fraction
            self.vcu.tick(now, state, self._steering_target_rad)
            self.sensors.sample(now, dt, self.physics.state)
            self.object_detector.sample(now, self.physics.state.position_m)
            self.autopilot.tick()
            if self.rc_receiver is not None:
                self.rc_receiver.tick(now, time.monotonic())

    def run(self, stop: threading.Event) -> None:
        """Step in real time x ``speed_up`` until ``stop`` is set."""
        period = 1.0 / (self.settings.physics_rate_hz * self.settings.speed_up)
        deadline = time.monotonic()
        while not stop.is_set():
            self.step()
            deadline += period
            remaining = deadline - time.monotonic()
            if remaining > 0:
                stop.wait(remaining)
            elif remaining < -0.5:
                deadline = time.monotonic()  # far behind (a slow machine): do not burst

    def pose(self) -> tuple[tuple[float, float, float], float]:
        """The vehicle's position (m) and heading (rad, ENU) now."""
        with self.lock:
            state = self.physics.state
            return _triple(state.position_m), float(state.yaw_rad)

    def truth(self) -> VehicleState:
        """The ground-truth state (simulation time stamp)."""
        with self.lock:
            state = self.physics.state
            return VehicleState(
                stamp_s=self.clock.now_s(),
                position_m=_triple(state.position_m),
                velocity_m_s=_triple(state.velocity_m_s),
                roll_rad=state.roll_rad,
                pitch_rad=state.pitch_rad,
                yaw_rad=state.yaw_rad,
                yaw_rate_rad_s=max(-50.0, min(50.0, state.yaw_rate_rad_s)),
                steering_angle_rad=state.steering_angle_rad,
                mode="fly" if state.is_airborne or self.copter.is_armed else "drive",
                is_airborne=state.is_airborne,
                battery_fraction=self.physics.battery_fraction,
                energy_used_j=state.energy_used_j,
                source="simulation_truth",
            )

    def close(self) -> None:
        """Close the MAVLink endpoint, the CAN endpoint and the RC receiver's pty."""
        self.autopilot.close()
        self.can_endpoint.close()
        if self.rc_receiver is not None:
            self.rc_receiver.close()


def _triple(vector: object) -> tuple[float, float, float]:
    values = list(vector)  # type: ignore[call-overload]
    return (float(values[0]), float(values[1]), float(values[2]))


class RunningSimulation:
    """A ``Simulation`` stepping on its own thread (tests, self-tests, the service)."""

    def __init__(self, simulation: Simulation) -> None:
        self.simulation = simulation
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=simulation.run, args=(self._stop,), name="sim-loop", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        """Stop the loop, then close the simulation."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.simulation.close()
