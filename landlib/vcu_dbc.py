"""The one adapter to cantools: the VCU CAN database ``schemas/vcu.dbc`` as plain values.

Both ends of the VCU link (the bridge and the simulated VCU) pack and unpack frames here, so
every byte on the bus comes from the DBC. Frames that carry ``E2E_CRC`` and ``E2E_Counter``
signals are protected and checked with ``landlib.can_e2e`` (AUTOSAR E2E profile 1 layout);
their data IDs, cycle times and timeouts are DBC attributes.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Any, cast

import cantools

from landlib.can_e2e import E2EChecker, E2EProtector, e2e_crc

COMMAND = "VCU_Command"
VCU_STATUS = "VCU_Status"
MCU_STATUS = "MCU_Status"
STEERING_STATUS = "Steering_Status"
STATUS_FRAMES = (VCU_STATUS, MCU_STATUS, STEERING_STATUS)

CRC_SIGNAL = "E2E_CRC"
COUNTER_SIGNAL = "E2E_Counter"


class FrameError(ValueError):
    """A CAN frame that the database cannot decode (unknown ID, wrong length, bad value)."""


@dataclass(frozen=True)
class DecodedFrame:
    """A decoded frame: its message name, physical signal values, and its E2E fields."""

    name: str
    signals: dict[str, float | int | str]
    crc: int
    counter: int


class VcuDatabase:
    """The loaded DBC with encode/decode by message name (the DBC file ships in ``schemas``)."""

    def __init__(self) -> None:
        text = resources.files("schemas").joinpath("vcu.dbc").read_text(encoding="utf-8")
        # cantools' types are a union over every database format: hold them as Any here.
        self._database = cast(Any, cantools.database.load_string(text, database_format="dbc"))
        self._by_name: dict[str, Any] = {m.name: m for m in self._database.messages}
        self._by_id: dict[int, Any] = {m.frame_id: m for m in self._database.messages}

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
        """A sender-side counter for message ``name``."""
        return E2EProtector(self.data_id(name))

    def checker(self, name: str, max_delta_counter: int = 2) -> E2EChecker:
        """A receiver-side checker whose timeout is the DBC's periods times the cycle time."""
        timeout_s = self._attribute(name, "E2ETimeoutPeriods") * self.cycle_time_s(name)
        return E2EChecker(self.data_id(name), max_delta_counter, timeout_s)

    def encode(self, name: str, signals: dict[str, Any], protector: E2EProtector) -> bytes:
        """Pack ``signals`` (physical values; gear by name) with the next counter and its CRC."""
        message = self._by_name[name]
        values = dict(signals)
        values[COUNTER_SIGNAL] = protector.next_counter()
        values[CRC_SIGNAL] = 0
        packed = message.encode(values, strict=True)
        values[CRC_SIGNAL] = e2e_crc(protector.data_id, packed)
        return bytes(message.encode(values, strict=True))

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
        return DecodedFrame(
            name=str(message.name),
            signals=signals,
            crc=int(signals.pop(CRC_SIGNAL)),
            counter=int(signals.pop(COUNTER_SIGNAL)),
        )
