"""``landair rc --keyboard``: the terminal around ``KeyboardSticks`` (thin: raw mode, reading
keys, the status line).

The terminal is put in raw mode (no echo, no line buffering; Ctrl-C arrives as a byte and
quits) with focus reporting on, and restored however the command ends: by ``quit``, Ctrl-C,
SIGTERM or SIGHUP (``transmitter.run`` turns those into ``KeyboardInterrupt``), the end of
input, or an error. When the keys stop (the command ends, or the terminal reports lost
focus) the transmitter stops sending: the gateway sees RC loss after its timeout, and the
simulator's remote is switched off (``silence``).
"""

from __future__ import annotations

import os
import sys
import termios
import tty
from collections.abc import Callable
from typing import TextIO

from services.rc_gateway.keyboard import KeyboardSticks, key_names
from services.rc_gateway.mapping import ChannelMapping
from services.rc_gateway.transmitter import StickStep, play_live

STDIN = 0
"""The descriptor of standard input (whatever ``sys.stdin`` was replaced by)."""
FOCUS_REPORTS_ON, FOCUS_REPORTS_OFF = "\x1b[?1004h", "\x1b[?1004l"


class RawTerminal:
    """``descriptor`` (a terminal) in raw mode with focus reports on, until ``close``."""

    def __init__(self, descriptor: int, output: TextIO) -> None:
        try:
            self._saved = termios.tcgetattr(descriptor)
        except termios.error:
            raise OSError("--keyboard needs a terminal on stdin") from None
        self._descriptor = descriptor
        self._output = output
        tty.setraw(descriptor, termios.TCSANOW)
        output.write(FOCUS_REPORTS_ON)
        output.flush()

    def close(self) -> None:
        """Restore the terminal as it was."""
        self._output.write(FOCUS_REPORTS_OFF + "\r\n")
        self._output.flush()
        termios.tcsetattr(self._descriptor, termios.TCSADRAIN, self._saved)

    def __enter__(self) -> RawTerminal:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class KeyboardSource:
    """The keys on ``descriptor`` as a ``LiveSource``. An escape sequence split across two
    reads is taken as its characters (unbound, so ignored): terminals write one whole."""

    def __init__(self, descriptor: int, sticks: KeyboardSticks) -> None:
        self._descriptor = descriptor
        self.sticks = sticks

    def fileno(self) -> int | None:
        """The terminal."""
        return self._descriptor

    def read(self, now_s: float) -> bool:
        """Press the keys that arrived; False on quit or the end of input."""
        data = os.read(self._descriptor, 1024)
        if not data:
            return False
        keys = key_names(data.decode("utf-8", "replace"))
        return all(self.sticks.press(key, now_s) != "quit" for key in keys)

    def step(self, now_s: float) -> StickStep:
        """The sticks' frame."""
        return self.sticks.step(now_s)

    def status(self, now_s: float) -> str:
        """The status line."""
        return self.sticks.status(now_s)


def play_keyboard(
    sticks: KeyboardSticks,
    mapping: ChannelMapping,
    send: Callable[[list[int], bool], None],
    on_silent: Callable[[], None] | None,
    descriptor: int | None = None,
    output: TextIO | None = None,
) -> None:
    """Play the keys of the terminal ``descriptor`` (default stdin) until quit; the status
    line on ``output`` (default stdout). Raise ``OSError`` when it is not a terminal."""
    descriptor = STDIN if descriptor is None else descriptor
    output = sys.stdout if output is None else output

    with RawTerminal(descriptor, output):
        output.write(f"rc keyboard: {help_line(sticks)}\r\n")
        try:
            play_live(
                KeyboardSource(descriptor, sticks),
                mapping,
                send,
                on_silent=on_silent,
                show=status_writer(output),
            )
        finally:
            if on_silent is not None:
                on_silent()


def status_writer(output: TextIO) -> Callable[[str], None]:
    """Shows a status line on ``output`` over the previous one (carriage return, the line,
    erase to its end)."""

    def show(line: str) -> None:
        output.write(f"\r{line}\x1b[K")
        output.flush()

    return show


def help_line(sticks: KeyboardSticks) -> str:
    """The bindings in one line."""
    bindings = sticks.bindings
    parts = [
        "ground " + " ".join(f"{key}={push}" for key, push in bindings.ground.items()),
        "air " + " ".join(f"{key}={push}" for key, push in bindings.air.items()),
        " ".join(f"{key}={command}" for key, command in bindings.commands.items()),
    ]
    return " | ".join(parts)
