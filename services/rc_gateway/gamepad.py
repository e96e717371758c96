"""A gamepad as the transmitter's sticks: the Linux joystick API (``/dev/input/jsN``) read with
the standard library, its axes and buttons mapped by config (``GamepadConfig``).

Why the joystick API and not a library: ``evdev`` (python-evdev) needs the kernel's event
devices (``/dev/input/eventN``, the uinput module to fake one) and a C extension, which CI
machines and containers lack; ``pygame``/``pygame-ce`` bring SDL and want an event loop of
their own; ``inputs`` has had no release since 2018. The joystick device is a stream of
8-byte ``struct js_event`` (``linux/joystick.h``): u32 ``time`` (ms), s16 ``value``, u8
``type`` (1 button, 2 axis, | 0x80 for the synthetic events that report the state at open),
u8 ``number``, native byte order; a FIFO carrying the same bytes stands in for it in tests.

The device reports changes only, so a stick stays where it was last reported (no timeouts
as for keys). A button press (not a synthetic one) runs its command; the kill switch needs
``kill`` then ``confirm`` as on the keyboard.
"""

from __future__ import annotations

import errno
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import msgspec

from runtime.config import Settings
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.sticks import (
    AIR_FUNCTIONS,
    GROUND_FUNCTIONS,
    Command,
    Switches,
    status_line,
    step_of,
)
from services.rc_gateway.transmitter import StickStep, play_live

JS_EVENT = struct.Struct("=IhBB")
"""``struct js_event``: time (ms), value, type, number; native order, no padding (8 bytes)."""
JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT = 0x01, 0x02, 0x80
AXIS_FULL = 32767
ONE_SIDED = ("throttle", "brake")


@dataclass(frozen=True)
class JsEvent:
    """One ``js_event``: ``time_ms`` (the driver's clock), ``value`` (axis −32767..32767,
    button 0/1), ``kind`` (``JS_EVENT_BUTTON`` or ``JS_EVENT_AXIS``), ``number``, and
    ``is_initial`` (a synthetic event reporting the state when the device was opened)."""

    time_ms: int
    value: int
    kind: int
    number: int
    is_initial: bool


def decode_events(buffer: bytearray) -> list[JsEvent]:
    """The whole events at the start of ``buffer``, removed from it (a partial one stays)."""
    count = len(buffer) // JS_EVENT.size
    events = []
    for index in range(count):
        time_ms, value, kind, number = JS_EVENT.unpack_from(buffer, index * JS_EVENT.size)
        events.append(
            JsEvent(time_ms, value, kind & ~JS_EVENT_INIT, number, bool(kind & JS_EVENT_INIT))
        )
    del buffer[: count * JS_EVENT.size]
    return events


def encode_event(event: JsEvent) -> bytes:
    """The 8 bytes of ``event`` as the driver writes them."""
    kind = event.kind | (JS_EVENT_INIT if event.is_initial else 0)
    return JS_EVENT.pack(event.time_ms, event.value, kind, event.number)


class GamepadAxis(Settings, frozen=True, kw_only=True):
    """One function's axis: its ``axis`` number; ``is_reversed`` negates it (most pads
    report a stick pushed up as negative); ``is_trigger``: an analogue trigger, at rest at
    −32767, read as 0..1 over its travel."""

    axis: Annotated[int, msgspec.Meta(ge=0, le=255)]
    is_reversed: bool = False
    is_trigger: bool = False


def _default_ground() -> dict[str, GamepadAxis]:
    return {
        "throttle": GamepadAxis(axis=5, is_trigger=True),
        "brake": GamepadAxis(axis=2, is_trigger=True),
        "steering": GamepadAxis(axis=0),
    }


def _default_air() -> dict[str, GamepadAxis]:
    return {
        "climb": GamepadAxis(axis=1, is_reversed=True),
        "yaw": GamepadAxis(axis=0),
        "roll": GamepadAxis(axis=3),
        "pitch": GamepadAxis(axis=4, is_reversed=True),
    }


def _default_buttons() -> dict[str, Command]:
    return {"3": "toggle_mode", "2": "toggle_flight", "6": "kill", "0": "confirm"}


class GamepadConfig(Settings, frozen=True, kw_only=True):
    """The gamepad's ``device``, its axes per function (``ground``, ``air``: used in that
    flight-switch position) and its buttons (number -> command). The defaults are the
    Linux ``xpad`` layout of Xbox pads: axes 0/1 left stick, 2 left trigger, 3/4 right
    stick, 5 right trigger; buttons 0 A, 2 X, 3 Y, 6 Back. ``reconnect_period_s`` (s)
    between attempts to reopen a device that went away."""

    device: str = "/dev/input/js0"
    ground: dict[str, GamepadAxis] = msgspec.field(default_factory=_default_ground)
    air: dict[str, GamepadAxis] = msgspec.field(default_factory=_default_air)
    buttons: dict[str, Command] = msgspec.field(default_factory=_default_buttons)
    kill_confirm_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 2.0
    reconnect_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5

    def __post_init__(self) -> None:
        for table, names in ((self.ground, GROUND_FUNCTIONS), (self.air, AIR_FUNCTIONS)):
            for name in table:
                if name not in names:
                    raise ValueError(f"{name!r} is not one of {list(names)}")
        for button in self.buttons:
            if not button.isdigit() or int(button) > 255:
                raise ValueError(f"button {button!r} is not a number 0..255")


class GamepadSticks:
    """Joystick events -> stick values and switches (pure; times in monotonic s)."""

    def __init__(self, config: GamepadConfig) -> None:
        self.config = config
        self.switches = Switches(kill_confirm_s=config.kill_confirm_s)
        self._axes: dict[int, int] = {}

    def apply(self, event: JsEvent, now_s: float) -> Command | None:
        """Take ``event`` at ``now_s`` (s); return the command of a button press."""
        if event.kind == JS_EVENT_AXIS:
            self._axes[event.number] = event.value
            return None
        if event.kind != JS_EVENT_BUTTON or event.value != 1 or event.is_initial:
            return None  # a release, or a button already down when the pad was opened
        command = self.config.buttons.get(str(event.number), "none")
        if command == "none":
            return None
        self.switches.apply(command, now_s)
        return command

    def forget_axes(self) -> None:
        """The device went away: its positions are unknown until it reports them again."""
        self._axes.clear()

    def values(self) -> dict[str, float]:
        """Each function of the current flight mode at its axis's position."""
        table = self.config.ground if self.switches.flight == "ground" else self.config.air
        return {name: self._value(name, axis) for name, axis in table.items()}

    def step(self, is_silent: bool = False) -> StickStep:
        """The frame to send."""
        return step_of(self.values(), self.switches, is_silent)

    def _value(self, name: str, axis: GamepadAxis) -> float:
        if axis.is_trigger:
            raw = self._axes.get(axis.axis, -AXIS_FULL)
            value = min(1.0, max(0.0, (raw + AXIS_FULL) / (2 * AXIS_FULL)))
        else:
            value = min(1.0, max(-1.0, self._axes.get(axis.axis, 0) / AXIS_FULL))
        value = -value if axis.is_reversed else value
        return max(0.0, value) if name in ONE_SIDED else value


def open_device(path: str) -> int:
    """Open the joystick device ``path`` (non-blocking); raise ``OSError`` saying what is
    wrong."""
    try:
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as error:
        is_absent = error.errno == errno.ENOENT
        hint = " (is the gamepad plugged in? ls /dev/input/js*)" if is_absent else ""
        raise OSError(f"cannot open the gamepad {path}: {error.strerror}{hint}") from None


class GamepadSource:
    """The gamepad device as a ``LiveSource``. When the device goes away (unplugged: an
    error or the end of the stream) the steps are silent (the gateway sees RC loss) and the
    device is reopened every ``reconnect_period_s``; the switches keep their positions."""

    def __init__(self, sticks: GamepadSticks, descriptor: int) -> None:
        self.sticks = sticks
        self._descriptor: int | None = descriptor
        self._buffer = bytearray()
        self._retry_s = float("-inf")
        self.losses = 0

    def fileno(self) -> int | None:
        """The device, reopened when its time has come; None while it is away."""
        if self._descriptor is None and time.monotonic() >= self._retry_s:
            self._retry_s = time.monotonic() + self.sticks.config.reconnect_period_s
            try:
                self._descriptor = open_device(self.sticks.config.device)
            except OSError:
                return None
        return self._descriptor

    def read(self, now_s: float) -> bool:
        """Take the events that arrived; False when a ``quit`` button was pressed."""
        assert self._descriptor is not None
        try:
            data = os.read(self._descriptor, 64 * JS_EVENT.size)
        except BlockingIOError:
            return True
        except OSError:
            data = b""
        if not data:
            self._lose(now_s)
            return True
        self._buffer += data
        commands = [self.sticks.apply(event, now_s) for event in decode_events(self._buffer)]
        return "quit" not in commands

    def step(self, now_s: float) -> StickStep:
        """The sticks' frame; silent while the device is away."""
        return self.sticks.step(is_silent=self._descriptor is None)

    def status(self, now_s: float) -> str:
        """The status line."""
        note = f"gamepad {self.sticks.config.device} lost" if self._descriptor is None else ""
        if self.sticks.switches.is_kill_armed(now_s):
            note = "kill switch: press the confirm button to flip"
        return status_line(self.step(now_s), note)

    def close(self) -> None:
        """Close the device."""
        if self._descriptor is not None:
            os.close(self._descriptor)
            self._descriptor = None

    def _lose(self, now_s: float) -> None:
        self.close()
        self._buffer.clear()
        self.sticks.forget_axes()
        self.losses += 1
        self._retry_s = now_s + self.sticks.config.reconnect_period_s


def play_gamepad(
    config: GamepadConfig,
    mapping: ChannelMapping,
    send: Callable[[list[int], bool], None],
    on_silent: Callable[[], None] | None,
    show: Callable[[str], None] | None = None,
) -> None:
    """Play the gamepad of ``config`` until a ``quit`` button or ``KeyboardInterrupt``;
    raise ``OSError`` when the device cannot be opened. When it ends the transmitter stops
    (``on_silent``: the simulator's remote off)."""
    source = GamepadSource(GamepadSticks(config), open_device(config.device))
    try:
        play_live(source, mapping, send, on_silent=on_silent, show=show)
    finally:
        source.close()
        if on_silent is not None:
            on_silent()
        if show is not None:
            show("gamepad closed: not sending\n")
