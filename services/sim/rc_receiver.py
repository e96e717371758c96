"""The simulated land-air remote: a transmitter whose sticks the bus sets, and its SBUS
receiver writing frames to a pseudo-terminal.

The RC gateway opens the pty's path (``SimulatorReport.rc_sbus_port``) as it would open the
USB-SBUS adapter of a real receiver. The sticks and switches are channel pulses (µs), set
by ``TransmitterControl`` messages (tests, ``landair rc --simulator``) and held until the
next one. Frames are paced on the simulation clock (one every ``frame_period_s`` simulated
seconds, on the physics step's grid): the remote is part of the simulated world, so at a
speed-up the gateway on the simulation clock sees the same frames per simulated second as
at real time, and its loss timeout means the same.

Whoever moves the remote must keep saying so: once a ``TransmitterControl`` has been heard,
none for ``transmitter_timeout_s`` switches the transmitter off (the receiver then reports
the link lost, as a real one does when its transmitter goes silent), so a driving process
that dies cannot leave the sticks held for ever. That timeout is judged on the monotonic
clock, not the simulation's: the driving process (a test, ``landair rc --simulator``) lives
in real time, and at a speed-up its re-sending would otherwise look slower than it is.
"""

from __future__ import annotations

import threading
from typing import Annotated, Literal

import msgspec

from landlib.sbus import SbusPtySender
from schemas.vehicle import TransmitterControl

Pulse = Annotated[int, msgspec.Meta(ge=800, le=2200)]
SWITCHES_DOWN_US = 1000
CENTRED_US = 1500


def _default_channels() -> list[int]:
    # Sticks centred (channels 1-4), every switch down (5-18): auto, ground, kill off.
    return [CENTRED_US] * 4 + [SWITCHES_DOWN_US] * 14


class RcReceiverSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``is_enabled``: play the remote (open the pty); ``frame_period_s`` (simulated s)
    between SBUS frames (14 ms: FrSky's normal rate); ``initial_channels_us``: the 18 pulses
    (µs) the transmitter is switched on with; ``on_link_loss``: what the receiver sends while
    the transmitter is off: frames with the failsafe flag (FrSky's default), or nothing
    ("no_pulses"); ``transmitter_timeout_s`` (s, monotonic): once moved, no
    ``TransmitterControl`` for this long switches the transmitter off.

    The timeout's default, 1 s: ArduPilot's RC failsafe timeout (``RC_FS_TIMEOUT`` 1 s), and
    ten periods of the tests' re-sending (0.1 s; ``landair rc`` sends every 14 ms), far above
    the 0.17 s stalls of a loaded two-core machine, so only a driver that is gone (killed,
    frozen) switches it off."""

    is_enabled: bool = True
    frame_period_s: Annotated[float, msgspec.Meta(gt=0.003, le=0.1)] = 0.014
    initial_channels_us: Annotated[list[Pulse], msgspec.Meta(min_length=18, max_length=18)] = (
        msgspec.field(default_factory=_default_channels)
    )
    on_link_loss: Literal["failsafe_flag", "no_pulses"] = "failsafe_flag"
    transmitter_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 1.0


class SimulatedRcReceiver:
    """The receiver's pty and the transmitter's latest positions. ``control`` is called from
    the bus thread, ``tick`` from the physics loop; both take the monotonic time (s) for the
    transmitter's timeout."""

    def __init__(self, settings: RcReceiverSettings) -> None:
        self.settings = settings
        self._sender = SbusPtySender.open_pty()
        self.path = self._sender.path
        self._lock = threading.Lock()
        self._channels_us = list(settings.initial_channels_us)
        self._is_powered = True
        self._is_failsafe = False
        self._next_frame_s = 0.0
        self._controlled_s: float | None = None
        """When the last ``TransmitterControl`` came (monotonic s; None: never)."""
        self.frames = 0
        self.timeouts = 0

    def control(self, message: TransmitterControl, monotonic_s: float) -> None:
        """Move the sticks and switches, switch the transmitter on or off; ``monotonic_s``
        (s) is when the message came."""
        with self._lock:
            self._channels_us = list(message.channels_us)
            self._is_powered = message.is_powered
            self._is_failsafe = message.is_failsafe
            self._controlled_s = monotonic_s

    def tick(self, now_s: float, monotonic_s: float) -> None:
        """Send a frame when one is due at simulation time ``now_s`` (s); switch the
        transmitter off when its driver has been silent for the timeout at ``monotonic_s``."""
        with self._lock:
            silent_s = monotonic_s - (
                self._controlled_s if self._controlled_s is not None else monotonic_s
            )
            if self._is_powered and silent_s > self.settings.transmitter_timeout_s:
                self._is_powered = False
                self.timeouts += 1
        if now_s < self._next_frame_s:
            return
        # Not made up when late: a receiver sends its current frame, never a backlog.
        self._next_frame_s = max(self._next_frame_s + self.settings.frame_period_s, now_s)
        with self._lock:
            channels, is_powered, is_failsafe = (
                self._channels_us,
                self._is_powered,
                self._is_failsafe,
            )
        if not is_powered:
            if self.settings.on_link_loss == "no_pulses":
                return
            is_failsafe = True
        self._sender.send(channels, is_failsafe)
        self.frames += 1

    @property
    def counters(self) -> dict[str, int]:
        """Frames sent, frames the pty did not take (nobody reading), and the times the
        transmitter was switched off for its driver's silence."""
        return {
            "rc_frames": self.frames,
            "rc_frames_dropped": self._sender.dropped,
            "rc_transmitter_timeouts": self.timeouts,
        }

    def close(self) -> None:
        """Close the pty."""
        self._sender.close()
