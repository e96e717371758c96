"""The flight controller's own sensors over MAVLink 2 on UDP loopback: the simulated autopilot
sends the simulator's IMU, magnetometer and barometer as HIGHRES_IMU and its GPS fixes as
GPS_RAW_INT (pymavlink's encoders), the FCS bridge's link parses them (pymavlink's parser)
and its relay turns them back into the bus's sensor messages, equal to what the simulator
drew (to MAVLink's float32). Its own estimate (ODOMETRY) arrives with its covariance."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from landlib.mavlink_dialect import mavlink
from runtime.config import load_vehicle
from schemas.sensors import (
    BarometerReading,
    FlightControllerEstimate,
    GpsFix,
    ImuBatch,
    MagnetometerReading,
)
from schemas.world import decode_world
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.fcs_estimate import EstimateRelay
from services.bridges.fcs_sensors import SensorMessage, SensorRelay
from services.bridges.mavlink_link import MavlinkLink
from services.sim.copter import AutopilotSettings
from services.sim.sensors import SensorOutput
from services.sim.simulation import Simulation, SimulatorSettings
from tests.conftest import wait_until

FLAT = decode_world(b'{"name":"flat","size_m":[80,80,30],"resolution_m":1.0}')


def test_the_autopilots_sensors_arrive_as_the_simulator_drew_them() -> None:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0),
        mavlink_url="udpin:127.0.0.1:0",
        autopilot=AutopilotSettings(ekf_ready_delay_s=0.5),
    )
    simulation = Simulation(settings, load_vehicle(), FLAT)
    relayed: list[SensorMessage] = []
    lock = threading.Lock()

    def sink(message: SensorMessage) -> None:
        with lock:
            relayed.append(message)

    relay = SensorRelay(sink, 1.0 / settings.sensors.imu.rate_hz)
    link = MavlinkLink(simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings(), sensors=relay)
    bridge.start()
    drawn = SensorOutput()
    try:
        bridge.request_telemetry()  # HIGHRES_IMU among the rest; the autopilot learns our port
        wait_until(lambda: simulation.autopilot.client_count, 5.0, "the autopilot hearing us")
        wait_until(
            lambda: simulation.autopilot._is_imu_streamed,  # noqa: SLF001
            5.0,
            "the HIGHRES_IMU request",
        )
        # 3 s of simulation in steps, the sensors released every 10 ms as the service does.
        for _ in range(int(3.0 * settings.physics_rate_hz)):
            simulation.step()
            with simulation.lock:
                released = simulation.sensors.take_due(simulation.clock.now_s())
                simulation.autopilot.take_sensors(released)
            if released.imu is not None:
                drawn.imu = ImuBatch(
                    stamp_s=released.imu.stamp_s,
                    sample_period_s=released.imu.sample_period_s,
                    samples=[*(drawn.imu.samples if drawn.imu else []), *released.imu.samples],
                )
            drawn.gps += released.gps
            drawn.magnetometer += released.magnetometer
            drawn.barometer += released.barometer
        assert drawn.imu is not None
        expected_samples = len(drawn.imu.samples)

        def relayed_samples() -> int:
            with lock:
                return sum(len(m.samples) for m in relayed if isinstance(m, ImuBatch))

        # The last odd sample waits for its batch's second.
        wait_until(lambda: relayed_samples() >= expected_samples - 1, 10.0, "every IMU sample")
    finally:
        bridge.close()
        link.close()
        simulation.close()
    with lock:
        samples = [s for m in relayed if isinstance(m, ImuBatch) for s in m.samples]
        fields = [m for m in relayed if isinstance(m, MagnetometerReading)]
        pressures = [m for m in relayed if isinstance(m, BarometerReading)]
        fixes = [m for m in relayed if isinstance(m, GpsFix)]
    truth_samples = {round(s.stamp_s * 1e6): s for s in drawn.imu.samples}
    assert len(samples) >= expected_samples - 1 and samples
    for sample in samples:
        drawn_sample = truth_samples[round(sample.stamp_s * 1e6)]
        assert sample.acceleration_m_s2 == pytest.approx(drawn_sample.acceleration_m_s2, abs=1e-5)
        assert sample.angular_rate_rad_s == pytest.approx(drawn_sample.angular_rate_rad_s, abs=1e-6)
    # Each field and pressure rides on the first IMU sample at or after it (5 ms apart).
    assert len(fields) == len(drawn.magnetometer) and len(pressures) == len(drawn.barometer)
    for got, want in zip(fields, drawn.magnetometer, strict=True):
        assert got.field_ut == pytest.approx(want.field_ut, abs=1e-3)
        assert -1e-6 <= got.stamp_s - want.stamp_s < 0.005 + 1e-6  # µs on the wire
    for got_pressure, want_pressure in zip(pressures, drawn.barometer, strict=True):
        assert got_pressure.pressure_pa == pytest.approx(want_pressure.pressure_pa, abs=0.05)
        assert got_pressure.altitude_m == pytest.approx(want_pressure.altitude_m, abs=1e-3)
    # GPS_RAW_INT at 10 Hz carries the newest fix once the autopilot's EKF is ready (0.5 s).
    assert fixes, "no GPS fix relayed"
    by_stamp = {round(fix.stamp_s * 1e6): fix for fix in drawn.gps}
    for fix in fixes:
        want_fix = by_stamp[round(fix.stamp_s * 1e6)]
        assert fix.latitude_deg == pytest.approx(want_fix.latitude_deg, abs=2e-7)
        assert fix.longitude_deg == pytest.approx(want_fix.longitude_deg, abs=2e-7)
        assert fix.altitude_m == pytest.approx(want_fix.altitude_m, abs=2e-3)
        assert fix.velocity_m_s[:2] == pytest.approx(want_fix.velocity_m_s[:2], abs=0.01)
        assert fix.horizontal_accuracy_m == pytest.approx(want_fix.horizontal_accuracy_m, abs=1e-3)
        assert not fix.has_vertical_velocity
    assert len({fix.stamp_s for fix in fixes}) == len(fixes), "a fix relayed twice"
    assert relay.counters["sensor_values_dropped"] == 0


def test_the_autopilots_estimate_arrives_with_its_covariance_and_is_not_the_truth() -> None:
    settings = SimulatorSettings(
        start_m=(20.0, 20.0),
        mavlink_url="udpin:127.0.0.1:0",
        autopilot=AutopilotSettings(ekf_ready_delay_s=0.5),
    )
    simulation = Simulation(settings, load_vehicle(), FLAT)
    relayed: list[FlightControllerEstimate] = []
    lock = threading.Lock()

    def sink(message: FlightControllerEstimate) -> None:
        with lock:
            relayed.append(message)

    link = MavlinkLink(simulation.autopilot.connection_url)
    bridge = FcsBridge(link, FcsBridgeSettings(), estimates=EstimateRelay(sink))
    bridge.start()
    truth: dict[int, tuple[float, float, float]] = {}
    try:
        bridge.request_telemetry()  # ODOMETRY among the rest; the autopilot learns our port
        wait_until(lambda: simulation.autopilot.client_count, 5.0, "the autopilot hearing us")
        wait_until(
            lambda: mavlink.MAVLINK_MSG_ID_ODOMETRY in simulation.autopilot._intervals_s,  # noqa: SLF001
            5.0,
            "the ODOMETRY request",
        )
        for _ in range(int(3.0 * settings.physics_rate_hz)):
            simulation.step()
            state = simulation.physics.state
            truth[round(simulation.clock.now_s() * 1e6)] = tuple(state.position_m)  # type: ignore[assignment]
        wait_until(lambda: len(relayed) >= 20, 5.0, "the estimates at 10 Hz")
    finally:
        bridge.close()
        link.close()
        simulation.close()
    errors = settings.autopilot.estimate
    variance = np.array(
        [errors.horizontal_drift_m**2 + errors.horizontal_noise_m**2] * 2
        + [errors.vertical_drift_m**2 + errors.vertical_noise_m**2]
    )
    with lock:
        estimates = list(relayed)
    offsets = []
    for estimate in estimates:
        # Its covariance is the one the autopilot reports, to MAVLink's float32.
        assert estimate.position_covariance_m2 == pytest.approx(
            np.diag(variance).ravel().tolist(), rel=1e-6
        )
        offset = np.array(estimate.position_m) - truth[round(estimate.stamp_s * 1e6)]
        assert np.all(np.abs(offset) < 5.0 * np.sqrt(variance))
        offsets.append(offset)
    # Not the truth: the autopilot's own drift, steady over 3 s (60 s time constant).
    assert float(np.min(np.linalg.norm(offsets, axis=1))) > 0.01
