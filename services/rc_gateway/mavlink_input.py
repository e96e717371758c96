"""MAVLink RC input: RC_CHANNELS, RC_CHANNELS_OVERRIDE and MANUAL_CONTROL as ``RcFrame``.

Parsing is pymavlink's (``landlib.mavlink_dialect``), never by hand. What each message means:

- ``RC_CHANNELS`` (a ground radio's receiver, or an autopilot's RC input relayed): the first
  ``chancount`` of ``chan1_raw``..``chan18_raw`` in µs; ``rssi`` 0..254 is the link quality
  (255 = unknown). A value of UINT16_MAX (unused) is a channel not provided.
- ``RC_CHANNELS_OVERRIDE`` (a ground station's joystick): the same 18 fields, where 0 and
  UINT16_MAX mean "ignore" and UINT16_MAX-1 "release" (MAVLink's definition): not provided.
- ``MANUAL_CONTROL`` (a ground station's joystick, normalised axes): laid out as virtual
  channels so that the one channel mapping applies: channel 1 = ``y`` (roll), 2 = ``x``
  (pitch), 4 = ``r`` (yaw), each -1000..1000 -> 1000..2000 µs; channel 3 = ``z`` (thrust)
  0..1000 -> 1000..2000 µs (ArduPilot's convention, 500 = centre); channels 5..20 = buttons
  0..15 at 1000 µs (released) or 2000 µs (pressed). An axis at INT16_MAX is "invalid" in
  MAVLink: not provided.
"""

from __future__ import annotations

from typing import Any

from landlib.mavlink_dialect import is_corrupt, mavlink, mavutil
from services.rc_gateway.frames import RcFrame

RC_MESSAGE_TYPES = ("RC_CHANNELS", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL")
CHANNEL_FIELDS = tuple(f"chan{number}_raw" for number in range(1, 19))
_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF
_OVERRIDE_NOT_SET = frozenset({0, _UINT16_MAX, _UINT16_MAX - 1})
_RSSI_UNKNOWN = 255
_RSSI_MAX = 254
MANUAL_BUTTONS = 16


def frame_from_message(message: Any) -> RcFrame | None:
    """The ``RcFrame`` of an RC message of pymavlink, None for any other message."""
    kind = message.get_type()
    if kind == "RC_CHANNELS":
        count = min(int(message.chancount), len(CHANNEL_FIELDS))
        values = [int(getattr(message, field)) for field in CHANNEL_FIELDS[:count]]
        rssi = int(message.rssi)
        return RcFrame(
            channels_us=tuple(None if value == _UINT16_MAX else value for value in values),
            source="mavlink",
            link_quality=None if rssi == _RSSI_UNKNOWN else min(rssi, _RSSI_MAX) / _RSSI_MAX,
        )
    if kind == "RC_CHANNELS_OVERRIDE":
        values = [int(getattr(message, field)) for field in CHANNEL_FIELDS]
        return RcFrame(
            channels_us=tuple(None if value in _OVERRIDE_NOT_SET else value for value in values),
            source="mavlink",
        )
    if kind == "MANUAL_CONTROL":
        buttons = int(message.buttons)
        sticks = (
            _axis_us(int(message.y)),
            _axis_us(int(message.x)),
            None if int(message.z) == _INT16_MAX else 1000 + int(message.z),
            _axis_us(int(message.r)),
        )
        pressed = tuple(2000 if buttons >> bit & 1 else 1000 for bit in range(MANUAL_BUTTONS))
        return RcFrame(channels_us=sticks + pressed, source="mavlink")
    return None


def _axis_us(value: int) -> int | None:
    return None if value == _INT16_MAX else 1500 + value // 2


class MavlinkRcLink:
    """A pymavlink connection (``udpin:``/``udpout:``/``tcp:``/a serial device) that yields
    RC frames; ``ground_system_id`` (None: any) is the only system whose messages count.

    Counters: ``parse_failures`` (bytes pymavlink could not parse or a message id the
    dialect does not define), ``foreign_messages`` (another system), ``unused_messages``
    (valid messages that carry no RC). ``receive`` is for one thread.
    """

    def __init__(self, url: str, ground_system_id: int | None, system_id: int) -> None:
        self._connection: Any = mavutil.mavlink_connection(
            url,
            source_system=system_id,
            source_component=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
            dialect="ardupilotmega",
            autoreconnect=True,
        )
        self._ground_system_id = ground_system_id
        self.counters = {"parse_failures": 0, "foreign_messages": 0, "unused_messages": 0}

    @property
    def bound_port(self) -> int | None:
        """The local UDP port of a ``udpin:`` link (port 0 picks one), else None."""
        port = getattr(self._connection, "port", None)
        name = getattr(port, "getsockname", None)
        return int(name()[1]) if callable(name) and self._connection.udp_server else None

    def receive(self, timeout_s: float) -> RcFrame | None:
        """The next RC frame, or None after ``timeout_s`` (s) or for a message not counted."""
        try:
            message = self._connection.recv_match(blocking=True, timeout=timeout_s)
        except Exception:  # pymavlink raises several types on broken input: count, go on
            self.counters["parse_failures"] += 1
            return None
        if message is None:
            return None
        if is_corrupt(message):
            self.counters["parse_failures"] += 1
            return None
        if self._ground_system_id is not None and message.get_srcSystem() != self._ground_system_id:
            self.counters["foreign_messages"] += 1
            return None
        frame = frame_from_message(message)
        if frame is None:
            self.counters["unused_messages"] += 1
        return frame

    def close(self) -> None:
        """Close the connection."""
        self._connection.close()
