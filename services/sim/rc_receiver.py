"""The simulated land-air remote: a transmitter whose sticks the bus sets, and its SBUS
receiver writing frames to a pseudo-terminal.

The RC gateway opens the pty's path (``SimulatorReport.rc_sbus_port``) as it would open the
USB-SBUS adapter of a real receiver. The sticks and switches are channel pulses (µs), set
by ``TransmitterControl`` messages (tests, ``landair rc --simulator``) and held until the
next one. Frames are paced on the simulation clock (one every ``frame_period_s`` simulated
seconds, on the physics step's grid): the remote is part of the simulated world, so at a
speed-up the gateway on the simulation clock sees the same frames per simulated second as
at real time, and its loss timeout means the same.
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
    ("no_pulses")."""

    is_enabled: bool = True
    frame_period_s: Annotated[float, msgspec.Meta(gt=0.003, le=0.1)] = 0.014
    initial_channels_us: Annotated[list[Pulse], msgspec.Meta(min_length=18, max_length=18)] = (
        msgspec.field(default_factory=_default_channels)
    )
    on_link_loss: Literal["failsafe_flag", "no_pulses"] = "failsafe_flag"


class SimulatedRcReceiver:
    """The receiver's pty and the transmitter's latest positions. ``control`` is called from
    the bus thread, ``tick`` from the physics loop."""

    def __init__(self, settings: RcReceiverSettings) -> None:
        self.settings = settings
        self._sender = SbusPtySender.open_pty()
        self.path = self._sender.path
        self._lock = threading.Lock()
        self._channels_us = list(settings.initial_channels_us)
        self._is_powered = True
        self._is_failsafe = False
        self._next_frame_s = 0.0
        self.frames = 0

    def control(self, message: TransmitterControl) -> None:
        """Move the sticks and switches, switch the transmitter on or off."""
        with self._lock:
            self._channels_us = list(message.channels_us)
            self._is_powered = message.is_powered
            self._is_failsafe = message.is_failsafe

    def tick(self, now_s: float) -> None:
        """Send a frame when one is due at simulation time ``now_s`` (s)."""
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
        """Frames sent, and frames the pty did not take (nobody reading)."""
        return {"rc_frames": self.frames, "rc_frames_dropped": self._sender.dropped}

    def close(self) -> None:
        """Close the pty."""
        self._sender.close()
