"""The one adapter to cantools: the VCU CAN database ``schemas/vcu.dbc`` as plain values.

Both ends of the VCU link (the bridge and the simulated VCU) pack and unpack frames here, so
every byte on the bus comes from the DBC. Frames that carry ``E2E_CRC`` and ``E2E_Counter``
signals are protected and checked with ``landlib.can_e2e`` (AUTOSAR E2E profile 1, data ID
mode "both"); their data IDs, cycle times and timeouts are DBC attributes. Loading checks
that those two signals sit where the profile puts them (CRC byte 0, counter the low nibble
of byte 1), since the profile's implementation writes and reads them there.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Any, cast

import cantools

from landlib.can_e2e import E2ECheckSettings, E2EProtector, E2EReceiver, P01Checker

COMMAND = "VCU_Command"
VCU_STATUS = "VCU_Status"
MCU_STATUS = "MCU_Status"
STEERING_STATUS = "Steering_Status"
STATUS_FRAMES = (VCU_STATUS, MCU_STATUS, STEERING_STATUS)

CRC_SIGNAL = "E2E_CRC"
COUNTER_SIGNAL = "E2E_Counter"
_PROFILE_LAYOUT = {CRC_SIGNAL: (0, 8), COUNTER_SIGNAL: (8, 4)}
"""Start bit and length (Intel, unsigned, raw) of each E2E signal in profile 1."""


class FrameError(ValueError):
    """A CAN frame that the database cannot decode (unknown ID, wrong length, bad value)."""


class DatabaseError(ValueError):
    """The DBC declares E2E signals that profile 1 cannot protect as laid out."""


@dataclass(frozen=True)
class DecodedFrame:
    """A decoded frame: its message name, physical signal values, and its E2E counter."""

    name: str
    signals: dict[str, float | int | str]
    counter: int


class VcuDatabase:
    """The loaded DBC with encode/decode by message name (the DBC file ships in ``schemas``).

    ``text`` is DBC source to load instead of the shipped file (a vehicle variant's database);
    ``DatabaseError`` when its E2E signals are not laid out as profile 1 needs.
    """

    def __init__(self, text: str | None = None) -> None:
        if text is None:
            text = resources.files("schemas").joinpath("vcu.dbc").read_text(encoding="utf-8")
        # cantools' types are a union over every database format: hold them as Any here.
        self._database = cast(Any, cantools.database.load_string(text, database_format="dbc"))
        self._by_name: dict[str, Any] = {m.name: m for m in self._database.messages}
        self._by_id: dict[int, Any] = {m.frame_id: m for m in self._database.messages}
        self.protected_messages = tuple(
            str(m.name) for m in self._database.messages if _is_protected(m)
        )
        """The names of the E2E-protected messages, in DBC order."""

    @property
    def bitrate(self) -> int:
        """The bus bit rate (bit/s) declared in the DBC."""
        return int(self._database.dbc.attributes["Baudrate"].value)

    def frame_id(self, name: str) -> int:
        """The 11-bit CAN identifier of message ``name``."""
        return int(self._by_name[name].frame_id)

    def name_of(self, frame_id: int) -> str | None:
        """The message name of ``frame_id``, or None when the DBC does not define it."""
        message = self._by_id.get(frame_id)
        return None if message is None else str(message.name)

    def cycle_time_s(self, name: str) -> float:
        """The nominal period (s) of message ``name``."""
        return float(self._by_name[name].cycle_time) / 1000.0

    def _attribute(self, name: str, attribute: str) -> int:
        message = self._by_name[name]
        value = message.dbc.attributes.get(attribute)
        if value is not None:
            return int(value.value)
        return int(self._database.dbc.attribute_definitions[attribute].default_value)

    def data_id(self, name: str) -> int:
        """The E2E data ID of message ``name``."""
        return self._attribute(name, "E2EDataId")

    def protector(self, name: str) -> E2EProtector:
        """The sender side of message ``name``: its counter and data ID."""
        return E2EProtector(self.data_id(name))

    def receiver(self, name: str, settings: E2ECheckSettings) -> E2EReceiver:
        """The receiver side of message ``name``: the profile's check state machine, fed per
        DBC cycle time, and a timeout of the DBC's ``E2ETimeoutPeriods`` cycles."""
        cycle_time_s = self.cycle_time_s(name)
        timeout_s = self._attribute(name, "E2ETimeoutPeriods") * cycle_time_s
        return E2EReceiver(P01Checker(self.data_id(name), settings), cycle_time_s, timeout_s)

    def encode(self, name: str, signals: dict[str, Any], protector: E2EProtector) -> bytes:
        """Pack ``signals`` (physical values; gear by name) with the next counter, then let
        the profile write the CRC."""
        message = self._by_name[name]
        values = dict(signals)
        values[COUNTER_SIGNAL] = protector.next_counter()
        values[CRC_SIGNAL] = 0
        data = bytearray(message.encode(values, strict=True))
        protector.write_crc(data)
        return bytes(data)

    def decode(self, frame_id: int, data: bytes) -> DecodedFrame:
        """Unpack a frame; raise ``FrameError`` naming the problem."""
        message = self._by_id.get(frame_id)
        if message is None:
            raise FrameError(f"unknown CAN id 0x{frame_id:03X}")
        if len(data) != message.length:
            raise FrameError(
                f"{message.name}: {len(data)} data bytes, the DBC says {message.length}"
            )
        try:
            decoded = message.decode(bytes(data), decode_choices=True, scaling=True)
        except Exception as error:  # cantools raises several types for bad payloads
            raise FrameError(f"{message.name}: cannot decode: {error}") from None
        signals: dict[str, float | int | str] = {}
        for key, value in decoded.items():
            signals[key] = value if isinstance(value, int | float) else str(value)
        signals.pop(CRC_SIGNAL)  # checked on the raw bytes; as a value it means nothing
        counter = int(signals.pop(COUNTER_SIGNAL))
        return DecodedFrame(name=str(message.name), signals=signals, counter=counter)


def _is_protected(message: Any) -> bool:
    """True when ``message`` carries the E2E signals; raise ``DatabaseError`` when they are
    incomplete or not where profile 1 puts them."""
    names = {signal.name for signal in message.signals}
    present = names & _PROFILE_LAYOUT.keys()
    if not present:
        return False
    if present != _PROFILE_LAYOUT.keys():
        raise DatabaseError(f"{message.name}: E2E needs both {CRC_SIGNAL} and {COUNTER_SIGNAL}")
    for name, (start, length) in _PROFILE_LAYOUT.items():
        signal = message.get_signal_by_name(name)
        layout = (signal.start, signal.length, signal.byte_order, signal.is_signed)
        is_raw = signal.scale == 1 and signal.offset == 0
        if layout != (start, length, "little_endian", False) or not is_raw:
            raise DatabaseError(
                f"{message.name}: {name} must be bits {start}..{start + length - 1}, Intel,"
                f" unsigned and unscaled for E2E profile 1"
            )
    return True
