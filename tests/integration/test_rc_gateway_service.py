"""The RC gateway as a process on a real router, fed by a virtual transmitter.

SBUS bytes go through a real pseudo-terminal (the test holds the master end, as the
simulator would); the ground stream goes over UDP on loopback; a bus subscriber checks the
``RcInput`` the gateway publishes.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import pytest

from landlib.mavlink_dialect import mavutil
from landlib.sbus import SbusFrame, encode_frame, sbus_frame_for
from runtime.bus import open_session
from runtime.config import BusConfig
from schemas import topics
from schemas.vehicle import RcInput
from services.rc_gateway.ground_stream import GroundRcPacket, encode_packet
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import (
    GroundStreamSender,
    StickStep,
    channels_for,
)
from tests.conftest import start_process, stop_process, wait_until

MAPPING = ChannelMapping()
TIMEOUT_S = 0.5
FRAME_PERIOD_S = 0.014


class Received:
    """Every ``RcInput`` on the bus with its arrival time (monotonic, s)."""

    def __init__(self, endpoint: str) -> None:
        self.messages: list[tuple[float, RcInput]] = []
        self._lock = threading.Lock()
        self._session = open_session(BusConfig(connect=(endpoint,)))
        self._subscriber = self._session.declare_subscriber(
            topics.RC_INPUT.key("car1"), self._on_sample
        )

    def _on_sample(self, sample: object) -> None:
        message = msgspec.json.decode(sample.payload.to_bytes(), type=RcInput)  # type: ignore[attr-defined]
        with self._lock:
            self.messages.append((time.monotonic(), message))

    def first_after(
        self, start_s: float, predicate: Callable[[RcInput], bool]
    ) -> tuple[float, RcInput] | None:
        with self._lock:
            for arrived_s, message in self.messages:
                if arrived_s >= start_s and predicate(message):
                    return arrived_s, message
        return None

    def since(self, start_s: float) -> list[RcInput]:
        with self._lock:
            return [message for arrived_s, message in self.messages if arrived_s >= start_s]

    def close(self) -> None:
        self._subscriber.undeclare()
        self._session.close()


def write_all(descriptor: int, data: bytes) -> None:
    """Write all of ``data`` (the test's pty is blocking: every frame arrives whole)."""
    view = memoryview(data)
    while view:
        view = view[os.write(descriptor, view) :]


class PtyTransmitter:
    """Writes SBUS frames of the current step to a pty master every 14 ms, in a thread;
    ``wrote_s`` is when a frame of the step last set was first written."""

    def __init__(self) -> None:
        self.master, self._follower = os.openpty()
        tty.setraw(self._follower)  # no line discipline: SBUS is binary
        self.path = os.ttyname(self._follower)
        self._lock = threading.Lock()
        self._frame: bytes | None = None
        self._is_new = False
        self.wrote_s = 0.0
        self.last_write_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def set(self, frame: bytes | None) -> float:
        """Send ``frame`` from now on (None: stop sending); return when it was set."""
        with self._lock:
            self._frame = frame
            self._is_new = True
        return time.monotonic()

    def first_write_s(self) -> float:
        """When the step last set was first written (waits for it)."""
        wait_until(lambda: not self._is_new, 5.0, "the step's first frame written")
        return self.wrote_s

    def inject(self, data: bytes) -> None:
        with self._lock:
            write_all(self.master, data)

    def _run(self) -> None:
        while not self._stop.wait(FRAME_PERIOD_S):
            with self._lock:
                if self._frame is None:
                    continue
                write_all(self.master, self._frame)
                self.last_write_s = time.monotonic()
                if self._is_new:
                    self.wrote_s, self._is_new = self.last_write_s, False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        os.close(self.master)
        os.close(self._follower)


def sbus_bytes(step: StickStep, is_failsafe: bool = False) -> bytes:
    return sbus_frame_for(channels_for(step, MAPPING), is_failsafe)


def start_gateway(endpoint: str, tmp_path: Path, *settings: str):  # type: ignore[no-untyped-def]
    arguments = ["--set", f"bus.connect=['{endpoint}']"]
    for setting in settings:
        arguments += ["--set", setting]
    return start_process("services.rc_gateway", *arguments, log_path=tmp_path / "rc_gateway.log")


@pytest.fixture
def received(router_endpoint: str) -> Iterator[Received]:
    subscriber = Received(router_endpoint)
    yield subscriber
    subscriber.close()


def test_sbus_on_a_pty_drives_rc_input_and_loss_follows_the_rules(
    router_endpoint: str, received: Received, tmp_path: Path
) -> None:
    transmitter = PtyTransmitter()
    gateway = start_gateway(
        router_endpoint, tmp_path, "input='sbus'", f"sbus.port='{transmitter.path}'"
    )
    log = tmp_path / "rc_gateway.log"
    try:
        # Nothing sent yet: published, but as loss.
        nothing = wait_until(
            lambda: received.first_after(0.0, lambda message: True), 30.0, "the first RcInput"
        )
        assert nothing[1].is_signal_ok is False and nothing[1].loss_reason == "no valid frame yet"

        drive = StickStep(at_s=0.0, steering=0.5, throttle=0.5, mode="manual", flight="ground")
        start_s = transmitter.set(sbus_bytes(drive))
        _, message = wait_until(
            lambda: received.first_after(start_s, lambda message: message.is_signal_ok),
            10.0,
            "a live RcInput",
        )
        assert (message.steering, message.roll, message.throttle, message.climb) == (
            0.5,
            0.5,
            0.5,
            0.5,
        )
        assert (message.mode_switch, message.flight_switch, message.is_kill) == (
            "manual",
            "ground",
            False,
        )
        assert message.source == "sbus"
        # 16 proportional channels through SBUS counts and back, then digital 17 and 18 off.
        assert message.channels_us == [1750, 1500, 1750, 1500, 2000, 1000, 1000] + [1500] * 9 + [
            988,
            988,
        ]

        # Flip the mode switch ten times: latency from the frame's write to the message.
        latencies = []
        for index in range(10):
            mode = "auto" if index % 2 == 0 else "manual"
            transmitter.set(sbus_bytes(StickStep(at_s=0.0, steering=0.5, mode=mode)))
            wrote_s = transmitter.first_write_s()
            arrived_s, _ = wait_until(
                lambda wrote_s=wrote_s, mode=mode: received.first_after(
                    wrote_s, lambda message: message.mode_switch == mode and message.is_signal_ok
                ),
                5.0,
                f"mode switch {mode}",
            )
            latencies.append(arrived_s - wrote_s)
        print(
            f"SBUS write -> RcInput latency: worst {max(latencies) * 1000:.1f} ms", file=sys.stderr
        )
        assert max(latencies) < 0.1

        # Garbage and a torn frame on the line: the stream resynchronises, values stay exact.
        transmitter.inject(b"\x0f\x00\x0f" * 5 + encode_frame(SbusFrame(channels=(992,) * 16))[:9])
        after_garbage_s = time.monotonic()
        wait_until(
            lambda: received.first_after(
                after_garbage_s + 0.1, lambda message: message.is_signal_ok
            ),
            5.0,
            "live input after garbage",
        )
        assert all(message.steering == 0.5 for message in received.since(after_garbage_s))

        # The receiver's failsafe flag: loss at once, sticks neutral.
        failsafe_s = transmitter.set(sbus_bytes(drive, is_failsafe=True))
        _, lost = wait_until(
            lambda: received.first_after(failsafe_s, lambda message: not message.is_signal_ok),
            5.0,
            "loss on the failsafe flag",
        )
        assert lost.loss_reason == "receiver failsafe flag"
        assert (lost.steering, lost.throttle, lost.mode_switch) == (0.0, 0.0, "manual")

        # Live again, then the transmitter stops: loss within the timeout.
        back_s = transmitter.set(sbus_bytes(drive))
        wait_until(
            lambda: received.first_after(back_s, lambda message: message.is_signal_ok),
            5.0,
            "live again",
        )
        transmitter.set(None)
        wait_until(lambda: time.monotonic() - transmitter.last_write_s > 0.05, 2.0, "silence")
        last_write_s = transmitter.last_write_s
        arrived_s, lost = wait_until(
            lambda: received.first_after(last_write_s, lambda message: not message.is_signal_ok),
            5.0,
            "loss on silence",
        )
        detection_s = arrived_s - last_write_s
        print(f"SBUS silence -> loss: {detection_s * 1000:.1f} ms", file=sys.stderr)
        assert lost.loss_reason == "no valid frame for 0.5 s"
        assert TIMEOUT_S - 0.02 <= detection_s <= TIMEOUT_S + 0.1
        assert all(
            message.is_signal_ok
            for message in received.since(last_write_s)
            if message is not lost and message.stamp_s < lost.stamp_s
        )
        assert (lost.steering, lost.throttle, lost.channels_us) == (0.0, 0.0, [])
    finally:
        assert stop_process(gateway) == 0, log.read_text()
        transmitter.close()
    text = log.read_text()
    assert 'RC lost reason="receiver failsafe flag"' in text
    assert 'RC lost reason="no valid frame for 0.5 s"' in text


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_ground_stream_over_udp_rejects_replayed_and_stale_packets(
    router_endpoint: str, received: Received, tmp_path: Path
) -> None:
    port = free_udp_port()
    gateway = start_gateway(
        router_endpoint, tmp_path, "input='ground_stream'", f"ground_stream.port={port}"
    )
    sender = GroundStreamSender(("127.0.0.1", port), time.monotonic)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wait_until(lambda: received.first_after(0.0, lambda message: True), 30.0, "RcInput")
        steer = channels_for(StickStep(at_s=0.0, steering=-0.5, mode="manual"), MAPPING)

        def live() -> object:
            sender.send(steer, False)
            return received.first_after(0.0, lambda message: message.is_signal_ok)

        _, message = wait_until(live, 10.0, "a live RcInput from the stream")
        assert (message.steering, message.mode_switch, message.source) == (
            -0.5,
            "manual",
            "ground_stream",
        )
        # A replay of an old sequence with other sticks, and a stale packet: never published.
        hard_left = channels_for(StickStep(at_s=0.0, steering=-1.0, mode="manual"), MAPPING)
        injected_s = time.monotonic()
        for _ in range(20):
            replay = GroundRcPacket(
                sender=sender.sender, sequence=1, stamp_s=time.monotonic(), channels_us=hard_left
            )
            stale = GroundRcPacket(
                sender=sender.sender,
                sequence=sender.sequence + 1000,
                stamp_s=time.monotonic() - 1.0,
                channels_us=hard_left,
            )
            attacker.sendto(encode_packet(replay), ("127.0.0.1", port))
            attacker.sendto(encode_packet(stale), ("127.0.0.1", port))
            sender.send(steer, False)
            time.sleep(0.02)
        wait_until(
            lambda: len(received.since(injected_s)) >= 10, 5.0, "RcInputs during the injection"
        )
        assert all(message.steering == -0.5 for message in received.since(injected_s))
        # The ground station says its joystick is gone: loss at once.
        failsafe_s = time.monotonic()
        sender.send(steer, True)
        _, lost = wait_until(
            lambda: received.first_after(failsafe_s, lambda message: not message.is_signal_ok),
            5.0,
            "loss on the stream's failsafe",
        )
        assert lost.loss_reason == "receiver failsafe flag"
    finally:
        attacker.close()
        sender.close()
        assert stop_process(gateway) == 0, (tmp_path / "rc_gateway.log").read_text()


def test_transmitter_command_plays_a_script_into_the_gateway(
    router_endpoint: str, received: Received, tmp_path: Path
) -> None:
    script = tmp_path / "script.toml"
    script.write_text(
        "[[steps]]\nat_s = 0.0\nsteering = 0.25\nmode = 'manual'\n"
        # Long enough for the gateway process to start under load.
        "[[steps]]\nat_s = 6.0\nis_silent = true\n"
    )
    transmitter = start_process(
        "services.rc_gateway.transmitter",
        "--script",
        str(script),
        "--sbus-pty",
        log_path=tmp_path / "transmitter.log",
    )
    gateway = None
    try:
        path = wait_until(
            lambda: (tmp_path / "transmitter.log").read_text().strip(), 20.0, "the pty path"
        )
        gateway = start_gateway(router_endpoint, tmp_path, f"sbus.port='{path}'")
        _, message = wait_until(
            lambda: received.first_after(0.0, lambda message: message.is_signal_ok),
            30.0,
            "a live RcInput from the script",
        )
        assert (message.steering, message.mode_switch) == (0.25, "manual")
        wait_until(
            lambda: received.first_after(
                0.0,
                lambda message: message.loss_reason == "no valid frame for 0.5 s",
            ),
            20.0,
            "loss once the script goes silent",
        )
        assert transmitter.wait(10.0) == 0
    finally:
        if gateway is not None:
            assert stop_process(gateway) == 0, (tmp_path / "rc_gateway.log").read_text()
        stop_process(transmitter)


def test_mavlink_rc_override_from_the_ground_station_over_udp(
    router_endpoint: str, received: Received, tmp_path: Path
) -> None:
    port = free_udp_port()
    gateway = start_gateway(
        router_endpoint, tmp_path, "input='mavlink'", f"mavlink.url='udpin:127.0.0.1:{port}'"
    )
    ground = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=7)
    pulses = channels_for(StickStep(at_s=0.0, steering=1.0, climb=0.5, mode="manual"), MAPPING)
    try:

        def live() -> object:
            # Another system's sticks are never taken, even interleaved with the real ones.
            stranger.mav.rc_channels_override_send(1, 1, *([1000] * 18))
            ground.mav.rc_channels_override_send(1, 1, *pulses)
            return received.first_after(0.0, lambda message: message.is_signal_ok)

        _, message = wait_until(live, 30.0, "a live RcInput from MAVLink")
        assert (message.steering, message.climb, message.mode_switch, message.source) == (
            1.0,
            0.5,
            "manual",
            "mavlink",
        )
        for _ in range(10):
            live()
            time.sleep(0.02)
        assert all(
            message.steering == 1.0 for message in received.since(0.0) if message.is_signal_ok
        )
    finally:
        ground.close()
        stranger.close()
        assert stop_process(gateway) == 0, (tmp_path / "rc_gateway.log").read_text()
