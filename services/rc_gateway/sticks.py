"""What a live transmitter (keys or a gamepad) holds between frames: the stick values per
function and the three switches, turned into the ``StickStep`` a script would give, so live
input reaches the gateway through the same ``channels_for`` path as a script.

Pure: time is passed in (monotonic s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import msgspec

from services.rc_gateway.transmitter import StickStep

Command = Literal["toggle_mode", "toggle_flight", "kill", "confirm", "quit", "none"]
"""What a key or a button does besides moving a stick ("none": unbound). ``kill`` arms the
kill switch's toggle and ``confirm`` (within the confirm window) flips it: one stray key
never kills the motors (nor re-arms them)."""

GROUND_FUNCTIONS = ("throttle", "brake", "steering")
AIR_FUNCTIONS = ("roll", "pitch", "yaw", "climb")


def approach(
    value: float, target: float, duration_s: float, rise_per_s: float, centre_per_s: float
) -> float:
    """``value`` after moving for ``duration_s`` (s) toward ``target`` (−1, 0 or 1): toward
    the centre at ``centre_per_s`` (1/s) until 0 when the target is 0 or on the other side,
    away from it at ``rise_per_s``; never past the target."""
    if duration_s <= 0.0 or value == target:
        return value
    if value != 0.0 and (target == 0.0 or (target > 0.0) != (value > 0.0)):
        to_centre_s = abs(value) / centre_per_s
        if duration_s < to_centre_s or target == 0.0:
            step = min(abs(value), centre_per_s * duration_s)
            return value - step if value > 0.0 else value + step
        duration_s -= to_centre_s
        value = 0.0
    step = min(abs(target - value), rise_per_s * duration_s)
    return value + step if target > value else value - step


@dataclass
class Switches:
    """The transmitter's three switches as commands flip them; all start down (auto, ground,
    kill off), as the simulator's remote starts."""

    kill_confirm_s: float
    """How long (s) after ``kill`` a ``confirm`` flips the kill switch."""
    mode: Literal["auto", "manual"] = "auto"
    flight: Literal["ground", "air"] = "ground"
    is_kill: bool = False
    kill_armed_until_s: float = field(default=float("-inf"))

    def apply(self, command: Command, now_s: float) -> None:
        """Act on one command at ``now_s`` (s); ``quit`` is the caller's."""
        if command == "toggle_mode":
            self.mode = "manual" if self.mode == "auto" else "auto"
        elif command == "toggle_flight":
            self.flight = "air" if self.flight == "ground" else "ground"
        elif command == "kill":
            self.kill_armed_until_s = now_s + self.kill_confirm_s
            return
        elif command == "confirm" and now_s <= self.kill_armed_until_s:
            self.is_kill = not self.is_kill
        self.kill_armed_until_s = float("-inf")

    def is_kill_armed(self, now_s: float) -> bool:
        """True while a ``confirm`` would flip the kill switch."""
        return now_s <= self.kill_armed_until_s


def step_of(values: dict[str, float], switches: Switches, is_silent: bool = False) -> StickStep:
    """The ``StickStep`` of stick ``values`` per function and ``switches``: only the
    functions of the current flight mode (the other mode's share the same sticks), and on the
    ground the brake wins over the throttle (they share the left stick on the default
    mapping, and both pressed is a stop)."""
    switched = StickStep(
        at_s=0.0,
        mode=switches.mode,
        flight=switches.flight,
        is_kill=switches.is_kill,
        is_silent=is_silent,
    )
    if switches.flight == "air":
        air = {name: values.get(name, 0.0) for name in AIR_FUNCTIONS}
        return msgspec.structs.replace(switched, **air)
    brake = values.get("brake", 0.0)
    return msgspec.structs.replace(
        switched,
        throttle=None if brake > 0.0 else values.get("throttle", 0.0),
        brake=brake if brake > 0.0 else None,
        steering=values.get("steering", 0.0),
    )


def status_line(step: StickStep, note: str = "") -> str:
    """One line for the terminal: switches, the current mode's sticks, and ``note``."""
    names = GROUND_FUNCTIONS if step.flight == "ground" else AIR_FUNCTIONS
    sticks = " ".join(f"{name} {getattr(step, name) or 0.0:+.2f}" for name in names)
    kill = " KILL" if step.is_kill else ""
    sending = " (not sending)" if step.is_silent else ""
    return f"{step.mode} {step.flight}{kill} | {sticks}{sending}{' | ' + note if note else ''}"
