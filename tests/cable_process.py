"""The tests' cables as processes of their own: a relay on the wire between a service and the
simulator (the CAN tap's ``tests/can_cable.py``, the MAVLink tap's
``tests/mavlink_cable.py``) runs outside the test's process, so that nothing there (a
garbage collection of the suite's heap held it 0.3 s, its other threads) delays a frame,
as nothing on a real cable can.

Both ends of the protocol are here: ``Relay`` is the cable's side (its select loop, its
commands on stdin, its report on stdout that never blocks the relay), ``CableProcess`` the
test's (it starts the cable, asks and waits for answers, and hands each reported event to a
callback on a thread of its own). The cable's first line is ``ready ADDRESS`` (where the
service is to connect); each command is a line ``VERB ARGUMENT``; a command in force is
answered ``answer TEXT``; every other line is an event ``NAME VALUE...``.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

ANSWER_TIMEOUT_S = 5.0
"""How long (s) the test waits for the cable to confirm a command."""

EventHandler = Callable[[str, list[str]], None]
"""Called with an event's name and its values (text), on the reader's thread."""


class Relay:
    """The cable's side: ``descriptors`` to watch, ``on_readable`` for each that is ready,
    ``on_command`` for each command line; ``say`` queues a report line."""

    def __init__(self) -> None:
        self.report = bytearray()
        self.from_test = bytearray()
        self.is_running = True

    def descriptors(self) -> list[int]:
        raise NotImplementedError

    def on_readable(self, descriptor: int) -> None:
        raise NotImplementedError

    def on_command(self, verb: str, argument: str) -> None:
        raise NotImplementedError

    def say(self, text: str) -> None:
        self.report += text.encode() + b"\n"

    def answer(self, text: str) -> None:
        self.say(f"answer {text}")

    def run(self, address: str) -> int:
        """Say ``ready ADDRESS``, then relay until told ``quit`` or the test's end closes."""
        test_in, test_out = sys.stdin.fileno(), sys.stdout.fileno()
        print(f"ready {address}", flush=True)
        os.set_blocking(test_out, False)
        try:
            while self.is_running:
                writable = [test_out] if self.report else []
                ready, can_write, _ = select.select(
                    [test_in, *self.descriptors()], writable, [], 0.05
                )
                for descriptor in ready:
                    if descriptor == test_in:
                        data = os.read(test_in, 4096)
                        if not data:
                            return 0  # the test has gone
                        self._take_commands(data)
                    else:
                        self.on_readable(descriptor)
                if can_write:
                    try:
                        del self.report[: os.write(test_out, self.report)]
                    except BlockingIOError:
                        pass
        except BrokenPipeError:
            pass  # the test's end closed: nobody to report to
        return 0

    def _take_commands(self, data: bytes) -> None:
        self.from_test += data
        while b"\n" in self.from_test:
            line, _, rest = self.from_test.partition(b"\n")
            self.from_test = bytearray(rest)
            verb, _, argument = line.decode().strip().partition(" ")
            if verb == "quit":
                self.is_running = False
            else:
                self.on_command(verb, argument)


class CableProcess:
    """The test's side: ``python -m MODULE ARGUMENTS...`` started, its ``address`` read, its
    events handed to ``on_event``; ``close`` stops it."""

    def __init__(self, module: str, arguments: list[str], on_event: EventHandler) -> None:
        self._on_event = on_event
        self._answers: list[str] = []
        self._answered = threading.Condition()
        self._process = subprocess.Popen(
            [sys.executable, "-m", module, *arguments],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        assert self._process.stdin is not None and self._process.stdout is not None
        first = self._process.stdout.readline().split()
        if first[:1] != ["ready"] or len(first) != 2:
            self._process.kill()
            self._process.wait()
            raise RuntimeError(f"the cable {module} did not start: {first!r}")
        self.address = first[1]
        self._reader = threading.Thread(target=self._read, name=module, daemon=True)
        self._reader.start()

    def ask(self, line: str, answer: str) -> None:
        """Tell the cable ``line``; return once it answers ``answer`` (in force)."""
        with self._answered:
            self._answers.clear()
        self._tell(line)
        with self._answered:
            if not self._answered.wait_for(lambda: answer in self._answers, ANSWER_TIMEOUT_S):
                raise RuntimeError(f"the cable did not answer {line!r} with {answer!r}")

    def close(self) -> None:
        try:
            self._tell("quit")
        except (BrokenPipeError, ValueError):
            pass  # the cable has gone already
        try:
            self._process.wait(2.0)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._reader.join(2.0)
        for stream in (self._process.stdin, self._process.stdout):
            if stream is not None:
                stream.close()

    def _tell(self, line: str) -> None:
        assert self._process.stdin is not None
        self._process.stdin.write(line + "\n")
        self._process.stdin.flush()

    def _read(self) -> None:
        assert self._process.stdout is not None
        for line in self._process.stdout:
            event, *values = line.split()
            if event == "answer":
                with self._answered:
                    self._answers.append(" ".join(values))
                    self._answered.notify_all()
            else:
                self._on_event(event, values)
