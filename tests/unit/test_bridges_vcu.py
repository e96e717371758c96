"""The VCU bridge core and the python-can transport on the virtual bus."""

from __future__ import annotations

import threading

import can
import e2e.p01
import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from landlib.can_e2e import CheckStatus, E2ECheckSettings
from landlib.vcu_dbc import COMMAND, MCU_STATUS, VCU_STATUS, FrameError, VcuDatabase
from runtime.config import ConfigError, load_config
from schemas.vehicle import GroundCommand
from services.bridges.can_transport import CanTransport, CanTransportConfig, open_bus
from services.bridges.vcu_bridge import VcuBridge, VcuBridgeSettings
from services.bridges.vcu_service import VcuServiceConfig
from tests.conftest import wait_until

DATABASE = VcuDatabase()


def _command(stamp_s: float, speed: float = 2.0) -> GroundCommand:
    return GroundCommand(stamp_s=stamp_s, target_speed_m_s=speed, steering_angle_rad=-0.25)


def _status_frames(
    counter_source: dict[str, object], speed: float = 1.5
) -> list[tuple[int, bytes]]:
    frames = []
    for name, signals in (
        (
            VCU_STATUS,
            {
                "Gear": "drive",
                "DriveEnabled": 1,
                "StopActive": 0,
                "VehicleSpeed": speed,
                "SteeringAngle": -0.2,
                "FaultCommandTimeout": 0,
                "FaultCommandE2E": 0,
                "FaultMcu": 0,
                "FaultSteering": 1,
            },
        ),
        (
            MCU_STATUS,
            {
                "MotorRpm": 380,
                "MotorCurrent": 12.5,
                "MotorTemperature": 55,
                "FaultOvercurrent": 0,
                "FaultOvertemperature": 1,
                "FaultUndervoltage": 0,
                "FaultEncoder": 0,
            },
        ),
        (
            "Steering_Status",
            {
                "SteeringAngleActual": -0.2,
                "SteeringAngleTarget": -0.25,
                "ServoCurrent": 1.0,
                "FaultServoOverload": 0,
                "FaultServoPosition": 0,
            },
        ),
    ):
        protector = counter_source.setdefault(name, DATABASE.protector(name))
        frames.append((DATABASE.frame_id(name), DATABASE.encode(name, signals, protector)))  # type: ignore[arg-type]
    return frames


def test_fresh_command_is_packed_through_the_dbc() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings(command_timeout_s=0.2))
    bridge.on_command(_command(10.0), now_s=10.0)
    frame_id, data = bridge.next_command_frame(now_s=10.1)
    decoded = DATABASE.decode(frame_id, data)
    assert decoded.name == COMMAND
    assert e2e.p01.e2e_p01_check(bytearray(data), DATABASE.data_id(COMMAND))
    assert decoded.signals["TargetSpeed"] == pytest.approx(2.0)
    assert decoded.signals["SteeringAngle"] == pytest.approx(-0.25)
    assert decoded.signals["StopRequest"] == 0
    assert not bridge.ground_state(10.1).is_stop_commanded


def test_no_command_or_stale_command_sends_the_stop_frame() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings(command_timeout_s=0.2))
    frame_id, data = bridge.next_command_frame(now_s=0.0)
    assert DATABASE.decode(frame_id, data).signals["StopRequest"] == 1
    bridge.on_command(_command(1.0), now_s=1.0)
    frame_id, data = bridge.next_command_frame(now_s=1.25)
    signals = DATABASE.decode(frame_id, data).signals
    assert signals["StopRequest"] == 1
    assert signals["TargetSpeed"] == 0.0
    assert signals["BrakeRequest"] == 100.0
    assert signals["DriveEnable"] == 0
    assert bridge.ground_state(1.25).is_stop_commanded
    assert bridge.counters["stop_frames"] == 2


def test_out_of_order_command_is_dropped() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    bridge.on_command(_command(5.0, speed=3.0), now_s=5.0)
    bridge.on_command(_command(4.0, speed=1.0), now_s=5.01)
    frame_id, data = bridge.next_command_frame(now_s=5.02)
    assert DATABASE.decode(frame_id, data).signals["TargetSpeed"] == pytest.approx(3.0)
    assert bridge.counters["commands_out_of_order"] == 1


def test_a_change_of_the_commands_mode_is_an_event_to_send_at_once() -> None:
    """Autonomous, autonomous, then manual (a takeover), manual, then hold: the takeover and
    the hold are events; the first command and repeats of a mode are not."""
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    sources = ["autonomous", "autonomous", "manual", "manual", "hold"]
    events = [
        bridge.on_command(msgspec.structs.replace(_command(float(n)), source=source), float(n))
        for n, source in enumerate(sources)
    ]
    assert events == [False, False, True, False, True]
    assert bridge.counters["mode_change_frames"] == 2
    stale = msgspec.structs.replace(_command(0.5), source="autonomous")
    assert bridge.on_command(stale, 5.0) is False, "an out-of-order command is no event"


def test_status_frames_become_ground_state_with_faults() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    protectors: dict[str, object] = {}
    for frame_id, data in _status_frames(protectors, speed=0.5):
        assert bridge.on_frame(frame_id, data, now_s=1.98) is CheckStatus.INITIAL
    # The first frame of each message only sets the E2E counter reference.
    assert bridge.ground_state(1.99).speed_m_s == 0.0
    for frame_id, data in _status_frames(protectors):
        assert bridge.on_frame(frame_id, data, now_s=2.0) is CheckStatus.OK
    state = bridge.ground_state(2.01)
    assert state.speed_m_s == pytest.approx(1.5)
    assert state.motor_rpm == 380
    assert state.motor_current_a == pytest.approx(12.5)
    assert state.motor_temperature_c == 55
    assert set(state.fault_codes) == {"vcu_steering_fault", "mcu_overtemperature"}
    stale = bridge.ground_state(2.5)
    assert "vcu_status_timeout" in stale.fault_codes
    assert stale.speed_m_s == 0.0


def test_repeated_status_frame_is_rejected_and_counted() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    frames = _status_frames({})
    bridge.on_frame(*frames[0], now_s=0.0)
    bridge.on_frame(*frames[0], now_s=0.02)
    assert bridge.counters["e2e_repeated"] == 1
    assert "vcu_status_e2e_error" in bridge.fault_codes(0.05)
    assert "vcu_status_e2e_error" not in bridge.fault_codes(1.1)


def test_status_frames_protected_by_the_package_become_ground_state() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    # The package as the VCU's E2E library: it increments the counter and writes the CRC.
    buffers = [(frame_id, bytearray(data)) for frame_id, data in _status_frames({})]
    for now_s in (0.0, 0.02):
        for frame_id, buffer in buffers:
            data_id = DATABASE.data_id(str(DATABASE.name_of(frame_id)))
            e2e.p01.e2e_p01_protect(buffer, data_id, increment_counter=True)
            bridge.on_frame(frame_id, bytes(buffer), now_s)
    counters = bridge.counters
    assert (counters["e2e_initial"], counters["e2e_ok"], counters["status_frames"]) == (3, 3, 3)
    state = bridge.ground_state(0.03)
    assert state.speed_m_s == pytest.approx(1.5)
    assert state.motor_rpm == 380
    assert set(state.fault_codes) == {"vcu_steering_fault", "mcu_overtemperature"}


def test_frames_in_sync_after_a_sequence_error_are_not_used() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    protectors: dict[str, object] = {}
    vcu_status = DATABASE.frame_id(VCU_STATUS)

    def send(now_s: float, speed: float) -> CheckStatus | None:
        frame_id, data = _status_frames(protectors, speed=speed)[0]
        assert frame_id == vcu_status
        return bridge.on_frame(frame_id, data, now_s)

    assert [send(0.00, 0.5), send(0.02, 0.5)] == [CheckStatus.INITIAL, CheckStatus.OK]
    for _ in range(5):
        _status_frames(protectors)  # five frames lost: beyond the accepted jump
    assert send(0.04, 3.0) is CheckStatus.WRONG_SEQUENCE
    assert [send(0.06, 3.0), send(0.08, 3.0)] == [CheckStatus.SYNC, CheckStatus.SYNC]
    assert bridge.ground_state(0.09).speed_m_s == pytest.approx(0.5)
    assert "vcu_status_e2e_error" in bridge.ground_state(0.09).fault_codes
    assert send(0.10, 3.0) is CheckStatus.OK
    assert bridge.ground_state(0.11).speed_m_s == pytest.approx(3.0)


def test_receive_cycles_without_a_frame_are_counted_as_no_new_data() -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    protectors: dict[str, object] = {}
    for now_s in (0.0, 0.02):
        for frame_id, data in _status_frames(protectors):
            bridge.on_frame(frame_id, data, now_s)
    assert {key for key in bridge.counters if key.startswith("e2e_")} == {
        f"e2e_{status.value}" for status in CheckStatus
    }
    assert bridge.counters["e2e_no_new_data"] == 0
    state = bridge.ground_state(0.1)  # cycles due at 0.04, 0.06, 0.08 brought nothing
    assert bridge.counters["e2e_no_new_data"] == 3 * 3
    assert state.speed_m_s == pytest.approx(1.5)  # not stale yet: 5 periods


@settings(max_examples=300, deadline=None)
@given(frame_id=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_random_frames_never_raise(frame_id: int, data: bytes) -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    bridge.on_frame(frame_id, data, now_s=0.0)
    bridge.ground_state(0.0)
    counted = sum(bridge.counters.values())
    assert counted >= 1  # every frame lands in exactly one counter


@settings(max_examples=200, deadline=None)
@given(position=st.integers(0, 7), flip=st.integers(1, 255))
def test_damaged_status_frames_are_counted_and_good_ones_still_pass(
    position: int, flip: int
) -> None:
    bridge = VcuBridge(DATABASE, VcuBridgeSettings())
    protectors: dict[str, object] = {}
    frame_id, data = _status_frames(protectors)[0]
    damaged = bytearray(data)
    damaged[position] ^= flip
    assert bridge.on_frame(frame_id, bytes(damaged), now_s=0.0) is CheckStatus.WRONG_CRC
    assert bridge.counters["status_frames"] == 0
    for now_s, status in ((0.02, CheckStatus.INITIAL), (0.04, CheckStatus.OK)):
        frame_id, good = _status_frames(protectors)[0]
        assert bridge.on_frame(frame_id, good, now_s=now_s) is status
    assert bridge.counters["status_frames"] == 1
    assert bridge.counters["e2e_wrong_crc"] == 1


def test_decode_errors_name_the_problem() -> None:
    with pytest.raises(FrameError, match="unknown CAN id 0x7FF"):
        DATABASE.decode(0x7FF, bytes(8))
    with pytest.raises(FrameError, match="3 data bytes"):
        DATABASE.decode(DATABASE.frame_id(COMMAND), bytes(3))


def test_transport_on_the_virtual_bus_delivers_and_reports_send_failures() -> None:
    channel = f"unit-{threading.get_ident()}"
    config = CanTransportConfig(interface="virtual", channel=channel)
    far_end = can.Bus(interface="virtual", channel=channel)
    received: list[tuple[int, bytes]] = []
    transport = CanTransport(open_bus(config), lambda i, d, t: received.append((i, d)), lambda: 0.0)
    try:
        far_end.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))
        far_end.send(can.Message(arbitration_id=0x200, is_error_frame=True))
        wait_until(lambda: received and transport.counters["error_frames"], 2.0, "frames")
        assert received == [(0x200, bytes(8))]
        assert "CAN error frame on the bus" in transport.faults()
        assert transport.send(0x100, bytes(8))
        assert far_end.recv(timeout=1.0) is not None
    finally:
        transport.close()
        far_end.shutdown()
    # A shut-down bus refuses to send: a counted fault, not an exception.
    assert not transport.send(0x100, bytes(8))
    assert transport.counters["send_errors"] == 1
    assert any("CAN send failed" in fault for fault in transport.faults())


def test_open_bus_rejects_an_empty_channel() -> None:
    with pytest.raises(ValueError, match="must not be empty"):
        open_bus(CanTransportConfig(interface="virtual", channel=""))


def test_service_config_takes_the_e2e_table_and_refuses_bad_keys() -> None:
    config = load_config(VcuServiceConfig, None, ["e2e.sync_counter_init=3"])
    assert config.e2e == E2ECheckSettings(sync_counter_init=3)
    with pytest.raises(ConfigError, match="unknown field `max_delta_counter`"):
        load_config(VcuServiceConfig, None, ["max_delta_counter=2"])
    with pytest.raises(
        ConfigError, match=r"Expected `int` >= 1 - at `\$.e2e.max_delta_counter_init`"
    ):
        load_config(VcuServiceConfig, None, ["e2e.max_delta_counter_init=0"])
