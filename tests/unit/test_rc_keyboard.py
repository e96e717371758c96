"""Keys as sticks: the ramps, holds and centring of ``KeyboardSticks`` (exact values, on
binary-exact timings), the switches, the key decoder, the bindings' errors, and the terminal
layer on a real pseudo-terminal."""

from __future__ import annotations

import os
import termios
import threading

import pytest

from runtime.config import ConfigError, build_config
from services.rc_gateway.keyboard import KeyBindings, KeyboardSticks, key_names
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.sticks import approach
from services.rc_gateway.terminal import play_keyboard
from services.rc_gateway.transmitter import StickStep, channels_for
from tests.conftest import wait_until

BINDINGS = KeyBindings(
    first_hold_s=0.5, repeat_hold_s=0.125, rise_per_s=2.0, centre_per_s=4.0, kill_confirm_s=1.0
)


def sticks() -> KeyboardSticks:
    return KeyboardSticks(BINDINGS)


def test_approach_rises_centres_and_crosses_the_centre() -> None:
    assert approach(0.0, 1.0, 0.25, 2.0, 4.0) == 0.5
    assert approach(0.5, 1.0, 1.0, 2.0, 4.0) == 1.0
    assert approach(0.5, 0.0, 0.0625, 2.0, 4.0) == 0.25
    assert approach(0.5, 0.0, 1.0, 2.0, 4.0) == 0.0
    # 0.5 back to the centre at 4/s (0.125 s), then 0.125 s on at 2/s.
    assert approach(0.5, -1.0, 0.25, 2.0, 4.0) == -0.25
    assert approach(-0.5, 0.0, 0.0625, 2.0, 4.0) == -0.25


def test_a_tap_ramps_holds_then_centres() -> None:
    keys = sticks()
    assert keys.press("d", 0.0) is None
    assert keys.values(0.25) == {"steering": 0.5}
    assert keys.values(0.5) == {"steering": 1.0}  # the hold ends at 0.5 s
    assert keys.values(0.625) == {"steering": 0.5}
    assert keys.values(0.75) == {"steering": 0.0}
    assert keys.step(1.0) == StickStep(at_s=0.0, throttle=0.0, steering=0.0)


def test_repeats_hold_the_key_for_the_short_hold() -> None:
    keys = sticks()
    for at_s in (0.0, 0.25, 0.3125):
        keys.press("d", at_s)
    # Held until 0.3125 + 0.125; 0.4375 s at 2/s is 0.875, then centring at 4/s.
    assert keys.values(0.4375) == {"steering": 0.875}
    assert keys.values(0.5) == {"steering": 0.625}


def test_the_other_key_centres_first_then_deflects() -> None:
    keys = sticks()
    keys.press("d", 0.0)
    assert keys.values(0.375) == {"steering": 0.75}
    keys.press("a", 0.375)  # a first press: held until 0.875
    # 0.75 to the centre at 4/s by 0.5625 s, then 0.3125 s at 2/s.
    assert keys.values(0.875) == {"steering": -0.625}
    assert keys.values(1.0) == {"steering": -0.125}


def test_brake_wins_over_throttle_on_the_ground() -> None:
    keys = sticks()
    keys.press("w", 0.0)
    assert keys.step(0.25) == StickStep(at_s=0.0, throttle=0.5, steering=0.0)
    keys.press("s", 0.25)
    step = keys.step(0.375)
    assert (step.throttle, step.brake) == (None, 0.25)
    assert channels_for(step, ChannelMapping())[2] == 1375


def test_switches_and_the_air_bindings() -> None:
    keys = sticks()
    assert keys.press("m", 0.0) == "toggle_mode"
    keys.press("d", 0.0)
    assert keys.step(0.25).mode == "manual"
    assert keys.press("f", 0.25) == "toggle_flight"
    # The flight switch centres every stick: "d" is not an air key, "w" is the climb now.
    keys.press("d", 0.25)
    keys.press("w", 0.25)
    keys.press("j", 0.25)
    assert keys.step(0.5) == StickStep(
        at_s=0.0, mode="manual", flight="air", roll=-0.5, pitch=0.0, yaw=0.0, climb=0.5
    )
    assert keys.press("x", 0.5) is None
    # A bindings file is laid over the defaults; "none" unbinds a default key.
    rebound = KeyboardSticks(build_config(KeyBindings, {"ground": {"d": "none", "e": "steering+"}}))
    rebound.press("d", 0.0)
    rebound.press("e", 0.0)
    assert rebound.values(0.125) == {"steering": 0.5}


def test_the_kill_switch_needs_its_confirm_key_in_time() -> None:
    keys = sticks()
    assert keys.press("y", 0.0) == "confirm"
    assert not keys.step(0.0).is_kill
    keys.press("space", 1.0)
    assert "press y" in keys.status(1.5)
    keys.press("y", 2.0)  # 1.0 s after: in time
    assert keys.step(2.0).is_kill
    keys.press("space", 3.0)
    keys.press("y", 4.0625)  # too late: stays on
    assert keys.step(4.0625).is_kill
    keys.press("space", 5.0)
    keys.press("m", 5.5)  # another command disarms
    keys.press("y", 5.75)
    assert keys.step(6.0).is_kill and keys.step(6.0).mode == "manual"


def test_lost_focus_centres_and_silences() -> None:
    keys = sticks()
    keys.press("d", 0.0)
    keys.press("focus-out", 0.25)
    assert keys.step(0.25) == StickStep(at_s=0.0, throttle=0.0, steering=0.0, is_silent=True)
    assert "not sending" in keys.status(0.25) and "lost focus" in keys.status(0.25)
    keys.press("focus-in", 0.5)
    assert not keys.step(0.5).is_silent
    assert keys.press("ctrl-c", 0.5) == "quit" and keys.press("q", 0.5) == "quit"


def test_key_names_of_what_a_terminal_sends() -> None:
    text = "w\x1b[Aq \x03\x1b[O\x1b[1;5Cx\r\x1b[I"
    assert key_names(text) == [
        "w", "up", "q", "space", "ctrl-c", "focus-out", "x", "enter", "focus-in"
    ]  # fmt: skip


def test_status_line() -> None:
    keys = sticks()
    keys.press("m", 0.0)
    keys.press("d", 0.0)
    assert keys.status(0.25) == "manual ground | throttle +0.00 brake +0.00 steering +0.50"


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ({"ground": {"ab": "throttle"}}, "'ab' is not a character"),
        ({"ground": {"p": "pitch+"}}, "'pitch\\+' is not a ground stick"),
        ({"air": {"p": "throttle"}}, "'throttle' is not an air stick"),
        ({"air": {"m": "yaw+"}}, "'m' is bound to a command and to a stick"),
        ({"commands": {"q": "none"}}, "no key quits"),
        ({"ground": {"w": "throttle+"}}, "throttle\\+"),
        ({"rise_per_s": 0.0}, "rise_per_s"),
        ({"ground_keys": {}}, "ground_keys"),
    ],
)
def test_bad_bindings_are_refused(document: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=message):
        build_config(KeyBindings, document)


def test_the_terminal_on_a_pseudo_terminal() -> None:
    """Raw mode while playing, keys to frames, quit, and the terminal restored."""
    leader, follower = os.openpty()
    before = termios.tcgetattr(follower)
    sent: list[list[int]] = []
    silenced = threading.Event()
    output = open(os.devnull, "w")
    keys = KeyboardSticks(KeyBindings(rise_per_s=1000.0))
    player = threading.Thread(
        target=play_keyboard,
        args=(keys, ChannelMapping(), lambda pulses, _: sent.append(pulses), silenced.set),
        kwargs={"descriptor": follower, "output": output},
    )
    try:
        player.start()
        wait_until(lambda: sent, 5.0, "a first frame")
        assert termios.tcgetattr(follower)[3] & termios.ECHO == 0
        os.write(leader, b"md")
        wait_until(lambda: sent[-1][0] == 2000 and sent[-1][4] == 2000, 5.0, "steering right")
        os.write(leader, b"q")
        player.join(5.0)
        assert not player.is_alive() and silenced.is_set()
        assert termios.tcgetattr(follower) == before
    finally:
        output.close()
        os.close(leader)
        os.close(follower)


def test_the_terminal_is_restored_when_sending_fails() -> None:
    leader, follower = os.openpty()
    before = termios.tcgetattr(follower)

    def send(pulses: list[int], is_failsafe: bool) -> None:
        raise OSError("the target went away")

    try:
        with open(os.devnull, "w") as output, pytest.raises(OSError, match="went away"):
            play_keyboard(
                sticks(), ChannelMapping(), send, None, descriptor=follower, output=output
            )
        assert termios.tcgetattr(follower) == before
    finally:
        os.close(leader)
        os.close(follower)
