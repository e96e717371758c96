"""Stop requests by signal (runtime/signals.py): the event is set off the main thread, so a
signal that comes while the main thread holds the event's own lock (as it does for a moment
around each ``stop.wait``) stops the loop instead of hanging it."""

from __future__ import annotations

import signal
import threading

from runtime.signals import SignalStop


def test_a_signal_while_the_main_thread_holds_the_events_lock_sets_it() -> None:
    stop = threading.Event()
    heard: list[signal.Signals] = []
    signal_stop = SignalStop(stop, heard.append, numbers=(signal.SIGUSR1,))
    try:
        # Inside stop.wait() the main thread holds this lock for a few instructions; a handler
        # that called stop.set() here would wait for it for ever.
        with stop._cond:  # type: ignore[attr-defined]
            signal.raise_signal(signal.SIGUSR1)  # its Python handler runs here, in this thread
        assert stop.wait(2.0)
        assert heard == [signal.SIGUSR1]
    finally:
        signal_stop.close()


def test_close_gives_back_the_handlers_there_were() -> None:
    calls: list[int] = []
    previous = signal.signal(signal.SIGUSR2, lambda number, _frame: calls.append(number))
    try:
        stop = threading.Event()
        signal_stop = SignalStop(stop, numbers=(signal.SIGUSR2,))
        signal_stop.close()
        signal.raise_signal(signal.SIGUSR2)
        assert calls == [signal.SIGUSR2] and not stop.is_set()
    finally:
        signal.signal(signal.SIGUSR2, previous)
