"""``landair rc --keyboard`` over real transports: the command on a pseudo-terminal (the
test writes the keys to the master end, as a terminal would, a held key as its repeats),
the router, the simulator (its remote's receiver writing SBUS to a pty) and the RC gateway
as processes. The test checks the ``RcInput`` the gateway publishes: the switches flip, the
sticks reach full deflection and centre after release, and when the command ends the
transmitter stops (the simulator's remote off: RC loss), also when it is SIGKILLed (the
simulator's transmitter timeout). Another test sends the ground
UDP stream straight to the gateway (the vehicle's path) and kills the command with SIGTERM;
a third plays ``--gamepad`` from a FIFO the test writes in the kernel's ``js_event`` layout
(unplugged: RC loss).
"""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from runtime.bus import Bus
from runtime.config import BusConfig
from runtime.logging import EventLogger
from schemas import topics
from schemas.vehicle import RcInput
from services.rc_gateway.gamepad import JS_EVENT_AXIS, JS_EVENT_BUTTON
from tests.conftest import ROOT, start_process, start_simulated_service, stop_process, wait_until

REPEAT_S = 0.04
"""A held key's repeat interval, as a terminal's autorepeat (25 Hz)."""
CENTRE_S = 0.12 + 1.0 / 8.0
"""Least time from a held key's last repeat to its stick at the centre: the repeat hold
(0.12 s) then full deflection at the centring rate (8/s), the defaults."""


class Keys:
    """The master end of the command's terminal: single keys, and keys held down."""

    def __init__(self, leader: int) -> None:
        self.leader = leader
        self.held = b""
        self.lock = threading.Lock()
        self.last_s = 0.0
        self.repeats = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._repeat, daemon=True)
        self._thread.start()

    def press(self, keys: bytes) -> None:
        os.write(self.leader, keys)

    def hold(self, keys: bytes) -> None:
        """Hold ``keys`` (b"" releases them: no write after this returns)."""
        with self.lock:
            self.held = keys

    def _repeat(self) -> None:
        while not self._stop.wait(REPEAT_S):
            with self.lock:
                if self.held:
                    os.write(self.leader, self.held)
                    self.last_s = time.monotonic()
                    self.repeats += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@contextmanager
def keyboard_command(
    tmp_path: Path, *target: str
) -> Iterator[tuple[subprocess.Popen[bytes], Keys, Callable[[], bool]]]:
    """``landair rc --keyboard TARGET`` with its stdin on a pty; yields the process, the keys
    and whether the terminal's settings are as before the command."""
    leader, follower = os.openpty()
    before = termios.tcgetattr(follower)
    with open(tmp_path / "rc.log", "ab") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "landair.cli", "rc", "--keyboard", *target],
            cwd=ROOT,
            stdin=follower,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    keys = Keys(leader)
    try:
        yield process, keys, lambda: termios.tcgetattr(follower) == before
    finally:
        keys.close()
        stop_process(process)
        os.close(leader)
        os.close(follower)


class Inputs:
    """Every ``RcInput`` with its arrival time (monotonic s)."""

    def __init__(self, bus: Bus) -> None:
        self.messages: list[tuple[float, RcInput]] = []
        self.lock = threading.Lock()
        bus.subscribe(topics.RC_INPUT, self._keep)

    def _keep(self, message: RcInput) -> None:
        with self.lock:
            self.messages.append((time.monotonic(), message))

    def last(self) -> RcInput | None:
        with self.lock:
            return self.messages[-1][1] if self.messages else None

    def wait(self, what: str, timeout_s: float = 5.0, **expected: object) -> RcInput:
        """The next ``RcInput`` whose fields equal ``expected``."""

        def matches() -> RcInput | None:
            last = self.last()
            if last and all(getattr(last, name) == value for name, value in expected.items()):
                return last
            return None

        return wait_until(matches, timeout_s, f"{what}: {expected}, last {self.last()}")  # type: ignore[return-value]


def test_keys_drive_the_simulated_remote(router_endpoint: str, tmp_path: Path) -> None:
    processes = [
        start_simulated_service(
            "services.sim", router_endpoint, tmp_path, "--config", "deploy/profiles/sim/sim.toml"
        ),
        start_simulated_service(
            "services.rc_gateway",
            router_endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/rc_gateway.toml",
        ),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            inputs = Inputs(bus)
            inputs.wait("the simulated remote heard", 30.0, is_signal_ok=True, source="sbus")
            with keyboard_command(
                tmp_path,
                "--simulator",
                "--endpoint",
                router_endpoint,
                "--set",
                "keyboard.rise_per_s=1000.0",
            ) as (command, keys, is_restored):
                wait_until(
                    lambda: "auto ground" in (tmp_path / "rc.log").read_text(), 10.0, "the status"
                )
                assert not is_restored()  # raw mode
                pressed_s = time.monotonic()
                keys.press(b"m")
                inputs.wait("the mode switch", mode_switch="manual", steering=0.0, throttle=0.0)
                with inputs.lock:
                    switched_s = next(
                        arrived
                        for arrived, message in inputs.messages
                        if arrived > pressed_s and message.mode_switch == "manual"
                    )
                # The number in docs/rc_gateway.md: key -> the gateway's RcInput at a subscriber.
                print(f"key m -> RcInput manual: {(switched_s - pressed_s) * 1e3:.1f} ms")
                keys.hold(b"dw")
                held = inputs.wait(
                    "full right and throttle", mode_switch="manual", steering=1.0, throttle=1.0
                )
                assert (held.brake, held.flight_switch, held.is_kill) == (0.0, "ground", False)
                repeats = keys.repeats
                wait_until(lambda: keys.repeats >= repeats + 3, 2.0, "three more repeats")
                keys.hold(b"")
                last_repeat_s = keys.last_s
                inputs.wait("the sticks centred", steering=0.0, throttle=0.0, mode_switch="manual")
                with inputs.lock:
                    # The first centred message after the last one still deflected after the
                    # release (those before it were on their way when the keys were written).
                    released_s = max(
                        arrived
                        for arrived, message in inputs.messages
                        if arrived > last_repeat_s and message.steering != 0.0
                    )
                    centred_s = next(
                        arrived
                        for arrived, message in inputs.messages
                        if arrived > released_s and message.steering == 0.0
                    )
                    centring = [
                        message.steering
                        for arrived, message in inputs.messages
                        if last_repeat_s < arrived < centred_s
                    ]
                assert centred_s - last_repeat_s >= CENTRE_S
                # Self-centring is a ramp (8/s over 50 Hz publishing), not a jump.
                assert any(0.0 < steering < 1.0 for steering in centring), centring
                keys.press(b"s")
                inputs.wait("the brake", brake=1.0, throttle=0.0)
                keys.press(b"f")
                inputs.wait("the flight switch", flight_switch="air", brake=0.0)
                keys.hold(b"wl")
                inputs.wait("climb and roll right", climb=1.0, roll=1.0, flight_switch="air")
                keys.hold(b"")
                keys.press(b" y")
                inputs.wait("the kill switch", is_kill=True, climb=0.0, roll=0.0)
                keys.press(b"q")
                assert command.wait(10.0) == 0, (tmp_path / "rc.log").read_text()
                assert is_restored()
                lost = inputs.wait("RC loss", is_signal_ok=False)
                assert lost.loss_reason == "receiver failsafe flag"
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    assert codes == [0, 0], [path.read_text()[-2000:] for path in tmp_path.glob("*.log")]


def test_a_killed_command_switches_the_simulated_remote_off(
    router_endpoint: str, tmp_path: Path
) -> None:
    """``landair rc --keyboard --simulator`` SIGKILLed (it cannot switch the remote off
    itself): the simulator's transmitter timeout (1 s without ``sim/transmitter``) switches
    the remote off, and the gateway reports RC loss; the manual switch is not held for ever."""
    processes = [
        start_simulated_service(
            "services.sim", router_endpoint, tmp_path, "--config", "deploy/profiles/sim/sim.toml"
        ),
        start_simulated_service(
            "services.rc_gateway",
            router_endpoint,
            tmp_path,
            "--config",
            "deploy/profiles/sim/rc_gateway.toml",
        ),
    ]
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            inputs = Inputs(bus)
            inputs.wait("the simulated remote heard", 30.0, is_signal_ok=True, source="sbus")
            with keyboard_command(tmp_path, "--simulator", "--endpoint", router_endpoint) as (
                command,
                keys,
                _,
            ):
                wait_until(
                    lambda: "auto ground" in (tmp_path / "rc.log").read_text(), 10.0, "the status"
                )
                keys.press(b"m")
                inputs.wait("the mode switch", mode_switch="manual", is_signal_ok=True)
                killed_s = time.monotonic()
                os.killpg(command.pid, signal.SIGKILL)
                lost = inputs.wait("RC loss", 5.0, is_signal_ok=False)
                with inputs.lock:
                    lost_s = next(
                        arrived
                        for arrived, message in inputs.messages
                        if arrived > killed_s and not message.is_signal_ok
                    )
                assert lost.loss_reason == "receiver failsafe flag"
                # The number in docs/rc_gateway.md: SIGKILL -> the gateway's RcInput with loss.
                print(f"SIGKILL of the driver -> RcInput loss: {(lost_s - killed_s) * 1e3:.1f} ms")
                # The timeout (1 s) after the last message (at most a frame before the kill),
                # plus a frame of the receiver and the gateway's publishing, on a loaded machine.
                assert 1.0 - 0.05 <= lost_s - killed_s <= 1.0 + 0.5
    finally:
        codes = [stop_process(process) for process in reversed(processes)]
    assert codes == [0, 0], [path.read_text()[-2000:] for path in tmp_path.glob("*.log")]


def start_stream_gateway(
    router_endpoint: str, tmp_path: Path
) -> tuple[subprocess.Popen[bytes], int]:
    """The gateway on the ground stream (the vehicle's beyond-line-of-sight input)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = int(probe.getsockname()[1])
    gateway = start_process(
        "services.rc_gateway",
        "--set",
        f"bus.connect=['{router_endpoint}']",
        "--set",
        "input='ground_stream'",
        "--set",
        f"ground_stream.port={port}",
        log_path=tmp_path / "rc_gateway.log",
    )
    return gateway, port


def test_keys_as_the_ground_stream_and_a_killed_command(
    router_endpoint: str, tmp_path: Path
) -> None:
    gateway, port = start_stream_gateway(router_endpoint, tmp_path)
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            inputs = Inputs(bus)
            inputs.wait("the gateway", 30.0, is_signal_ok=False)
            with keyboard_command(tmp_path, "--udp", f"127.0.0.1:{port}") as (
                command,
                keys,
                is_restored,
            ):
                inputs.wait("the stream", 10.0, is_signal_ok=True, source="ground_stream")
                keys.press(b"m")
                keys.hold(b"a")
                inputs.wait("full left", mode_switch="manual", steering=-1.0)
                command.send_signal(signal.SIGTERM)
                assert command.wait(10.0) == 0, (tmp_path / "rc.log").read_text()
                lost = inputs.wait("RC loss", is_signal_ok=False)
                assert lost.loss_reason == "no valid frame for 0.5 s"
                assert is_restored()
    finally:
        assert stop_process(gateway) == 0, (tmp_path / "rc_gateway.log").read_text()[-2000:]


def test_a_gamepad_as_the_ground_stream(router_endpoint: str, tmp_path: Path) -> None:
    gateway, port = start_stream_gateway(router_endpoint, tmp_path)
    device = tmp_path / "js0"
    os.mkfifo(device)
    writer = os.open(device, os.O_RDWR)  # the pad plugged in before the command starts
    command = start_process(
        "landair.cli",
        "rc",
        "--gamepad",
        str(device),
        "--udp",
        f"127.0.0.1:{port}",
        log_path=tmp_path / "rc.log",
    )
    try:
        with Bus.open(
            BusConfig(connect=(router_endpoint,)), "car1", EventLogger("test"), True
        ) as bus:
            inputs = Inputs(bus)
            inputs.wait("the stream", 30.0, is_signal_ok=True, source="ground_stream")
            # Left stick full right (axis 0), right trigger half (axis 5), Y pressed (3).
            events = [
                (0, 32767, JS_EVENT_AXIS, 0),
                (0, 0, JS_EVENT_AXIS, 5),
                (0, 1, JS_EVENT_BUTTON, 3),
            ]
            os.write(writer, b"".join(struct.pack("=IhBB", *event) for event in events))
            pad = inputs.wait("the pad's sticks", mode_switch="manual", steering=1.0)
            assert (pad.throttle, pad.brake) == (0.5, 0.0)
            # Unplugged, the device node goes too (udev removes /dev/input/jsN): a FIFO left
            # in place would be reopened after the reconnect period, and a FIFO opened with no
            # writer is never readable, so the source would send centred sticks again.
            os.close(writer)
            writer = -1
            device.unlink()
            lost = inputs.wait("RC loss on the pad unplugged", is_signal_ok=False)
            assert lost.loss_reason == "no valid frame for 0.5 s"
    finally:
        if writer >= 0:
            os.close(writer)
        assert stop_process(command) == 0, (tmp_path / "rc.log").read_text()[-2000:]
        assert stop_process(gateway) == 0, (tmp_path / "rc_gateway.log").read_text()[-2000:]
