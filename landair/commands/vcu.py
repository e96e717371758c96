"""``landair vcu selftest``: bench bring-up of the VCU link with the VCU bridge's own code.

Enables the drive, drives forward at 1 m/s for 2 s, steers left and right, stops, lets the
commands lapse so the bridge sends its stop frame, and prints the status frames read back.
Passes when status comes back valid, the vehicle moved and stopped, and the steering
followed. Works against the simulator (slcan on its pty, or vcan0) or a real VCU.
"""

from __future__ import annotations

import argparse
import threading
import time

from landlib.can_e2e import CheckStatus
from landlib.vcu_dbc import MCU_STATUS, STEERING_STATUS, VCU_STATUS, VcuDatabase
from schemas.vehicle import GroundCommand
from services.bridges.can_transport import CanTransport, CanTransportConfig, open_bus
from services.bridges.vcu_bridge import VcuBridge, VcuBridgeSettings


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``vcu selftest``."""
    parser = subparsers.add_parser("vcu", help="VCU (CAN) bench tools")
    commands = parser.add_subparsers(dest="vcu_command", required=True, metavar="COMMAND")
    selftest = commands.add_parser("selftest", help="drive, steer and stop; print the status")
    selftest.add_argument("--interface", choices=("socketcan", "slcan", "virtual"), required=True)
    selftest.add_argument("--channel", required=True, help="can0, vcan0, /dev/ttyACM0, a pty")
    selftest.add_argument("--bitrate", type=int, default=None, help="bit/s (default: the DBC's)")
    selftest.set_defaults(handler=run_selftest)


class _Driver:
    """Sends the bridge's command frame at the DBC rate on its own thread while it lives."""

    def __init__(self, bridge: VcuBridge, transport: CanTransport, lock: threading.Lock) -> None:
        self._bridge, self._transport, self._lock = bridge, transport, lock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="vcu-selftest", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        period = self._bridge.command_period_s
        deadline = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                frame_id, data = self._bridge.next_command_frame(time.monotonic())
            self._transport.send(frame_id, data)
            deadline += period
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def _print_status(bridge: VcuBridge, lock: threading.Lock, phase: str) -> None:
    with lock:
        state = bridge.ground_state(time.monotonic())
        frames = {
            name: bridge.status_signals(name) for name in (VCU_STATUS, MCU_STATUS, STEERING_STATUS)
        }
    print(
        f"  [{phase}] speed {state.speed_m_s:+.2f} m/s,"
        f" steering {state.steering_angle_rad:+.3f} rad,"
        f" gear {state.gear}, drive {'on' if state.is_drive_enabled else 'off'},"
        f" motor {state.motor_rpm:.0f} rpm {state.motor_current_a:.1f} A"
        f" {state.motor_temperature_c:.0f} °C, stop commanded {state.is_stop_commanded},"
        f" faults {state.fault_codes or 'none'}"
    )
    for name, signals in frames.items():
        print(f"      {name}: {signals}")


def run_selftest(arguments: argparse.Namespace) -> int:
    """Run the sequence; exit 0 when every check passed, 1 when one failed, 2 on no bus."""
    database = VcuDatabase()
    config = CanTransportConfig(
        interface=arguments.interface,
        channel=arguments.channel,
        bitrate=arguments.bitrate or database.bitrate,
    )
    bridge = VcuBridge(database, VcuBridgeSettings())
    lock = threading.Lock()

    def on_frame(frame_id: int, data: bytes, now_s: float) -> None:
        with lock:
            bridge.on_frame(frame_id, data, now_s)

    try:
        bus = open_bus(config)
    except Exception as error:  # python-can raises many types for a missing device
        print(f"vcu selftest: cannot open {config.interface} {config.channel}: {error}")
        return 2
    transport = CanTransport(bus, on_frame, time.monotonic)
    driver = _Driver(bridge, transport, lock)
    failures: list[str] = []
    started = time.monotonic()

    def hold(phase: str, seconds: float, speed: float, steering: float, brake: float = 0.0) -> None:
        print(f"{time.monotonic() - started:5.2f} s  {phase}")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            command = GroundCommand(
                stamp_s=now,
                target_speed_m_s=speed,
                steering_angle_rad=steering,
                brake_fraction=brake,
                source="manual",
            )
            with lock:
                bridge.on_command(command, now)
            time.sleep(0.02)
        _print_status(bridge, lock, phase)

    def state() -> tuple[float, float, bool, list[str]]:
        with lock:
            ground = bridge.ground_state(time.monotonic())
        return (
            ground.speed_m_s,
            ground.steering_angle_rad,
            ground.is_stop_commanded,
            ground.fault_codes,
        )

    try:
        hold("enable", 0.5, 0.0, 0.0)
        if "vcu_status_timeout" in state()[3]:
            failures.append("no valid VCU_Status frames")
        hold("forward 1 m/s for 2 s", 2.0, 1.0, 0.0)
        if state()[0] < 0.5:
            failures.append(f"speed read back {state()[0]:.2f} m/s, expected about 1")
        hold("steer left", 1.0, 1.0, 0.3)
        if state()[1] < 0.15:
            failures.append(f"steering read back {state()[1]:.3f} rad, expected left (> 0)")
        hold("steer right", 1.5, 1.0, -0.3)
        if state()[1] > -0.15:
            failures.append(f"steering read back {state()[1]:.3f} rad, expected right (< 0)")
        hold("stop", 1.0, 0.0, 0.0, brake=1.0)
        print(
            f"{time.monotonic() - started:5.2f} s  commands lapse:"
            " the bridge must send its stop frame"
        )
        time.sleep(0.5)
        _print_status(bridge, lock, "stop frame")
        speed, _, is_stop, faults = state()
        if abs(speed) > 0.05:
            failures.append(f"vehicle still moving at {speed:.2f} m/s after stop")
        if not is_stop:
            failures.append("the bridge did not switch to its stop frame")
        with lock:
            counters = dict(bridge.counters)
        transport_faults = transport.faults()
        print(f"bridge counters: {counters}")
        print(f"transport counters: {transport.counters}, faults: {transport_faults or 'none'}")
        e2e_errors = sum(
            counters[f"e2e_{status.value}"] for status in CheckStatus if status.is_error
        )
        if e2e_errors:
            failures.append(f"{e2e_errors} status frames failed their E2E check")
        if transport_faults:
            failures.append(f"transport faults: {transport_faults}")
    finally:
        driver.close()
        transport.close()
    for failure in failures:
        print(f"FAIL: {failure}")
    print("vcu selftest: " + ("PASS" if not failures else "FAIL"))
    return 0 if not failures else 1
