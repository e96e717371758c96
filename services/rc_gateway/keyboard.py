"""Keys as transmitter sticks: ``KeyboardSticks`` turns key presses (and the time) into stick
values per function and the switches, with ramps and self-centring; the key bindings are
data (``KeyBindings``, a TOML table). Pure: the terminal is ``terminal.py``'s.

A terminal reports key presses only, never releases, and repeats a held key (after a delay
of 250..660 ms, then every 30..40 ms, per the terminal's settings). So a key counts as held
for ``first_hold_s`` after its first press (longer than the repeat delay, so the stick does
not drop back before the repeats come) and ``repeat_hold_s`` after each repeat (a press
within the hold: longer than the repeat interval); then it is released and its stick
centres. While held, the stick moves toward full deflection at ``rise_per_s`` and, when the
stick is on the other side, first back to the centre at ``centre_per_s``.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from runtime.config import Settings
from services.rc_gateway.sticks import Command, Switches, approach, status_line, step_of
from services.rc_gateway.transmitter import StickStep

Push = Literal[
    "throttle",
    "brake",
    "steering+",
    "steering-",
    "roll+",
    "roll-",
    "pitch+",
    "pitch-",
    "yaw+",
    "yaw-",
    "climb+",
    "climb-",
    "none",
]
"""A key's stick: the function and the direction it deflects it (throttle and brake: up);
"none" unbinds a default key (a bindings file is laid over the defaults)."""
GROUND_PUSHES = ("throttle", "brake", "steering+", "steering-", "none")
AIR_PUSHES = ("roll+", "roll-", "pitch+", "pitch-", "yaw+", "yaw-", "climb+", "climb-", "none")
NAMED_KEYS = {" ": "space", "\r": "enter", "\t": "tab", "\x7f": "backspace"}
ESCAPES = {"[A": "up", "[B": "down", "[C": "right", "[D": "left"}
FOCUS_IN, FOCUS_OUT = "focus-in", "focus-out"
"""What a terminal with focus reporting (``ESC [ ? 1004 h``) sends as ``ESC [ I``/``ESC [ O``."""
CTRL_C = "ctrl-c"
"""Always quits, whatever the bindings (raw mode turns Ctrl-C into a byte)."""
Rate = Annotated[float, msgspec.Meta(gt=0.0)]
Hold = Annotated[float, msgspec.Meta(gt=0.0, le=5.0)]


def _default_ground() -> dict[str, Push]:
    return {"w": "throttle", "s": "brake", "a": "steering-", "d": "steering+"}


def _default_air() -> dict[str, Push]:
    return {
        "w": "climb+",
        "s": "climb-",
        "i": "pitch+",
        "k": "pitch-",
        "j": "roll-",
        "l": "roll+",
        "u": "yaw-",
        "o": "yaw+",
    }


def _default_commands() -> dict[str, Command]:
    return {
        "m": "toggle_mode",
        "f": "toggle_flight",
        "space": "kill",
        "y": "confirm",
        "q": "quit",
    }


class KeyBindings(Settings, frozen=True, kw_only=True):
    """Which key does what (``ground`` and ``air``: sticks, used in that flight-switch
    position; ``commands``: in both), and the timing (s, 1/s) of the module docstring. Keys
    are single characters (case matters) or ``space``, ``enter``, ``tab``, ``backspace``,
    ``up``, ``down``, ``left``, ``right``."""

    ground: dict[str, Push] = msgspec.field(default_factory=_default_ground)
    air: dict[str, Push] = msgspec.field(default_factory=_default_air)
    commands: dict[str, Command] = msgspec.field(default_factory=_default_commands)
    first_hold_s: Hold = 0.7
    repeat_hold_s: Hold = 0.12
    rise_per_s: Rate = 4.0
    centre_per_s: Rate = 8.0
    kill_confirm_s: Hold = 2.0

    def __post_init__(self) -> None:
        known = {*NAMED_KEYS.values(), *ESCAPES.values()}
        for table in (self.ground, self.air, self.commands):
            for key in table:
                if not (len(key) == 1 and key.isprintable() and key != " ") and key not in known:
                    raise ValueError(f"key {key!r} is not a character nor one of {sorted(known)}")
        for key, push in self.ground.items():
            if push not in GROUND_PUSHES:
                raise ValueError(f"ground key {key!r}: {push!r} is not a ground stick")
        for key, push in self.air.items():
            if push not in AIR_PUSHES:
                raise ValueError(f"air key {key!r}: {push!r} is not an air stick")
        sticks = {
            key for table in (self.ground, self.air) for key, v in table.items() if v != "none"
        }
        for key, command in self.commands.items():
            if command != "none" and key in sticks:
                raise ValueError(f"key {key!r} is bound to a command and to a stick")
        if "quit" not in self.commands.values():
            raise ValueError("no key quits (bind one to 'quit'; ctrl-c also quits)")


def key_names(text: str) -> list[str]:
    """The keys in what the terminal sent: characters, the names of ``NAMED_KEYS``, arrows,
    focus reports, ``ctrl-c``; an unknown escape sequence is dropped whole."""
    keys: list[str] = []
    index = 0
    while index < len(text):
        character = text[index]
        if character == "\x1b" and text[index + 1 : index + 2] == "[":
            # CSI: parameters then one final byte in @..~.
            end = index + 2
            while end < len(text) and not "@" <= text[end] <= "~":
                end += 1
            sequence = text[index + 1 : end + 1]
            focus = {"[I": FOCUS_IN, "[O": FOCUS_OUT}.get(sequence)
            name = ESCAPES.get(sequence) or focus
            if name:
                keys.append(name)
            index = end + 1
            continue
        if character == "\x03":
            keys.append(CTRL_C)
        elif character in NAMED_KEYS:
            keys.append(NAMED_KEYS[character])
        elif character.isprintable():
            keys.append(character)
        index += 1
    return keys


class _Axis:
    """One function's stick: its value, where it is pushed, and until when (s)."""

    def __init__(self) -> None:
        self.value = 0.0
        self.target = 0.0
        self.held_until_s = float("-inf")
        self.updated_s = float("-inf")


class KeyboardSticks:
    """Key presses and the time -> stick values and switches (see the module docstring).

    ``press`` each key as it arrives, ``step`` for the frame to send. Toggling the flight
    switch centres every stick at once: the same key moves another function there. A
    ``focus-out`` centres them too and makes the steps silent (the transmitter sends
    nothing, so the gateway sees RC loss) until ``focus-in``."""

    def __init__(self, bindings: KeyBindings) -> None:
        self.bindings = bindings
        self.switches = Switches(kill_confirm_s=bindings.kill_confirm_s)
        self.is_focused = True
        self._axes: dict[str, _Axis] = {}

    def press(self, key: str, now_s: float) -> Command | None:
        """Act on ``key`` pressed at ``now_s`` (s); return its command (``quit`` is the
        caller's), None for a stick key or an unbound one."""
        if key == CTRL_C:
            return "quit"
        if key in (FOCUS_IN, FOCUS_OUT):
            self.is_focused = key == FOCUS_IN
            self._centre()
            return None
        command = self.bindings.commands.get(key, "none")
        if command != "none":
            flight = self.switches.flight
            self.switches.apply(command, now_s)
            if self.switches.flight != flight:
                self._centre()
            return command
        table = self.bindings.ground if self.switches.flight == "ground" else self.bindings.air
        push = table.get(key, "none")
        if push == "none":
            return None
        name = push.rstrip("+-")
        direction = -1.0 if push.endswith("-") else 1.0
        axis = self._axis(name, now_s)
        is_repeat = axis.target == direction and now_s < axis.held_until_s
        hold_s = self.bindings.repeat_hold_s if is_repeat else self.bindings.first_hold_s
        axis.target = direction
        axis.held_until_s = now_s + hold_s
        return None

    def values(self, now_s: float) -> dict[str, float]:
        """Each moved function's stick value at ``now_s`` (s)."""
        return {name: self._axis(name, now_s).value for name in self._axes}

    def step(self, now_s: float) -> StickStep:
        """The frame to send at ``now_s`` (s)."""
        return step_of(self.values(now_s), self.switches, is_silent=not self.is_focused)

    def status(self, now_s: float) -> str:
        """The one-line display at ``now_s`` (s)."""
        note = ""
        if self.switches.is_kill_armed(now_s):
            confirm = [k for k, c in self.bindings.commands.items() if c == "confirm"]
            note = f"kill switch: press {confirm[0] if confirm else '(no confirm key)'} to flip"
        elif not self.is_focused:
            note = "terminal lost focus"
        return status_line(self.step(now_s), note)

    def _axis(self, name: str, now_s: float) -> _Axis:
        """``name``'s axis brought to ``now_s``: pushed until its hold ends, then centring."""
        axis = self._axes.setdefault(name, _Axis())
        bindings = self.bindings
        if axis.updated_s < now_s and axis.updated_s != float("-inf"):
            held_s = max(0.0, min(now_s, axis.held_until_s) - axis.updated_s)
            axis.value = approach(
                axis.value, axis.target, held_s, bindings.rise_per_s, bindings.centre_per_s
            )
            if now_s >= axis.held_until_s:
                axis.value = approach(
                    axis.value,
                    0.0,
                    now_s - max(axis.updated_s, axis.held_until_s),
                    bindings.rise_per_s,
                    bindings.centre_per_s,
                )
                axis.target = 0.0
        axis.updated_s = max(axis.updated_s, now_s)
        return axis

    def _centre(self) -> None:
        self._axes.clear()
