"""Stop requests by signal (SIGINT, SIGTERM), taken off the main thread.

A Python signal handler runs in the main thread between two of its bytecodes, possibly while
that thread holds the lock of the very event the handler would set: a loop waiting in
``stop.wait(timeout)`` holds it for a few instructions around each wait. ``stop.set()`` in
the handler then waits for a lock its own thread holds, for ever: the service's stop hangs
and, the handler never returning, not even the stack dump that should follow is armed. (A
full test run saw it: the FCS bridge logged "stop requested" and nothing more until it was
killed 5 s later.) So the handler only writes the signal's number to a pipe (Python's
wakeup fd, written by the C-level handler at once, even while the main thread is blocked
in C code); a watcher thread reads it, tells ``on_signal`` and sets the event.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalStop:
    """Sets ``stop`` on each of ``numbers`` (after ``on_signal(number)``, on the watcher's
    thread); ``close`` ends the watcher and restores the previous handlers. Install from the
    main thread (Python's rule for signal handlers)."""

    def __init__(
        self,
        stop: threading.Event,
        on_signal: Callable[[signal.Signals], None] | None = None,
        numbers: Iterable[signal.Signals] = STOP_SIGNALS,
    ) -> None:
        self._stop = stop
        self._on_signal = on_signal
        self._read_end, self._write_end = os.pipe()
        os.set_blocking(self._write_end, False)
        self._numbers = tuple(numbers)
        # Python's own handler must be set (the default action would end the process); it
        # does nothing: the wakeup fd carries the signal to the watcher.
        self._previous = {number: signal.signal(number, _ignore) for number in self._numbers}
        self._previous_wakeup = signal.set_wakeup_fd(self._write_end, warn_on_full_buffer=False)
        self._watcher = threading.Thread(target=self._watch, name="signal-stop", daemon=True)
        self._watcher.start()

    def _watch(self) -> None:
        while True:
            data = os.read(self._read_end, 16)
            if not data:
                return  # closed
            for number in data:
                if number == 0:
                    return  # ``close``'s own byte
                if number not in self._numbers:
                    continue
                if self._on_signal is not None:
                    self._on_signal(signal.Signals(number))
                self._stop.set()

    def close(self) -> None:
        """Restore the handlers and the wakeup fd there were, end the watcher."""
        signal.set_wakeup_fd(self._previous_wakeup)
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        os.write(self._write_end, b"\0")
        self._watcher.join(2.0)
        os.close(self._read_end)
        os.close(self._write_end)


def _ignore(_number: int, _frame: object) -> None:
    """Python's part of the handler: nothing (the wakeup fd has told the watcher)."""
