"""The gamepad: ``js_event`` decoding on the kernel's layout, axes and buttons to sticks and
switches (exact values), the config's errors, and the device read through a FIFO that the
test writes with the real 8-byte layout (unplugged: RC loss, then reconnected)."""

from __future__ import annotations

import os
import struct
import threading
from pathlib import Path

import pytest

from runtime.config import ConfigError, build_config
from services.rc_gateway.gamepad import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    GamepadConfig,
    GamepadSticks,
    JsEvent,
    decode_events,
    encode_event,
    open_device,
    play_gamepad,
)
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep
from tests.conftest import wait_until


def axis(number: int, value: int, is_initial: bool = False) -> JsEvent:
    return JsEvent(0, value, JS_EVENT_AXIS, number, is_initial)


def button(number: int, value: int = 1, is_initial: bool = False) -> JsEvent:
    return JsEvent(0, value, JS_EVENT_BUTTON, number, is_initial)


def test_js_event_layout_and_partial_events() -> None:
    # struct js_event { __u32 time; __s16 value; __u8 type; __u8 number; }, little-endian here.
    raw = bytes([0x10, 0x27, 0, 0, 0x01, 0x80, 0x82, 3, 0xE8, 0x03, 0, 0, 1, 0, 1, 7])
    assert raw[:8] == struct.pack("<IhBB", 10000, -32767, 0x82, 3)
    buffer = bytearray(raw[:11])
    assert decode_events(buffer) == [JsEvent(10000, -32767, JS_EVENT_AXIS, 3, True)]
    assert buffer == bytearray(raw[8:11])
    buffer += raw[11:]
    assert decode_events(buffer) == [JsEvent(1000, 1, JS_EVENT_BUTTON, 7, False)]
    assert buffer == bytearray()
    assert encode_event(JsEvent(10000, -32767, JS_EVENT_AXIS, 3, True)) == raw[:8]


def test_axes_to_sticks_on_the_ground_and_in_the_air() -> None:
    pad = GamepadSticks(GamepadConfig())
    # Nothing reported yet: sticks centred, triggers released.
    assert pad.values() == {"throttle": 0.0, "brake": 0.0, "steering": 0.0}
    for event in (axis(0, 16384), axis(5, 0), axis(2, -32767), axis(1, -32767), axis(4, 32767)):
        pad.apply(event, 0.0)
    assert pad.values() == {"throttle": 0.5, "brake": 0.0, "steering": 16384 / 32767}
    pad.apply(axis(0, -32768), 0.0)  # one count past full: clipped
    assert pad.values()["steering"] == -1.0
    pad.apply(axis(2, 32767), 0.0)  # full brake wins over the throttle
    assert pad.step() == StickStep(at_s=0.0, brake=1.0, steering=-1.0)
    assert pad.apply(button(2), 1.0) == "toggle_flight"
    # Up on a pad is negative: reversed into climb and pitch up.
    assert pad.values() == {"climb": 1.0, "yaw": -1.0, "roll": 0.0, "pitch": -1.0}


def test_buttons_flip_switches_on_presses_only() -> None:
    pad = GamepadSticks(GamepadConfig())
    assert pad.apply(button(3, is_initial=True), 0.0) is None  # down when opened
    assert pad.apply(button(3, value=0), 0.0) is None  # a release
    assert pad.apply(button(3), 0.0) == "toggle_mode"
    assert pad.step().mode == "manual"
    assert pad.apply(button(0), 0.0) == "confirm"
    assert not pad.step().is_kill
    assert pad.apply(button(6), 1.0) == "kill"
    pad.apply(button(0), 2.5)
    assert pad.step().is_kill
    assert pad.apply(button(11), 3.0) is None


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ({"ground": {"pitch": {"axis": 1}}}, "'pitch' is not one of"),
        ({"buttons": {"A": "kill"}}, "button 'A' is not a number"),
        ({"air": {"roll": {"axis": 300}}}, "axis"),
        ({"buttons": {"1": "explode"}}, "explode"),
        ({"devices": "/dev/input/js1"}, "devices"),
    ],
)
def test_bad_gamepad_config_is_refused(document: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=message):
        build_config(GamepadConfig, document)


def test_an_absent_device_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(OSError, match=r"cannot open the gamepad .*js9: No such file.*plugged in"):
        open_device(str(tmp_path / "js9"))


def test_a_device_on_a_fifo_unplugged_and_reconnected(tmp_path: Path) -> None:
    """Events in the kernel's layout through a FIFO, split across writes; the writer closing
    is the pad unplugged (silent frames: RC loss), reopening it the pad back."""
    path = tmp_path / "js0"
    os.mkfifo(path)
    # Read-write: opening never blocks, and the FIFO has a writer before the reader comes.
    writer = os.open(path, os.O_RDWR)
    sent: list[list[int]] = []
    silences: list[int] = []
    lock = threading.Lock()

    def send(pulses: list[int], is_failsafe: bool) -> None:
        with lock:
            sent.append(pulses)

    def silence() -> None:
        with lock:
            silences.append(len(sent))

    quit_button = {"buttons": {"9": "quit", "3": "toggle_mode"}}
    config = build_config(
        GamepadConfig, {**quit_button, "device": str(path), "reconnect_period_s": 0.05}
    )
    player = threading.Thread(target=play_gamepad, args=(config, ChannelMapping(), send, silence))
    player.start()
    try:
        data = encode_event(axis(0, -32767, True)) + encode_event(button(3))
        os.write(writer, data[:5])
        os.write(writer, data[5:])
        wait_until(
            lambda: sent and sent[-1][0] == 1000 and sent[-1][4] == 2000, 5.0, "left, manual"
        )
        os.close(writer)  # unplugged: the FIFO ends
        wait_until(lambda: len(silences) >= 3, 5.0, "silent frames")
        with lock:
            frames = len(sent)
        writer = os.open(path, os.O_RDWR)  # plugged in again; the driver reports the state
        os.write(writer, encode_event(axis(0, 32767, True)))
        wait_until(lambda: len(sent) > frames and sent[-1][0] == 2000, 5.0, "right, reconnected")
        assert sent[-1][4] == 2000  # the mode switch kept its position
        os.write(writer, encode_event(button(9)))
        player.join(5.0)
        assert not player.is_alive()
    finally:
        os.close(writer)
        player.join(5.0)
