"""AUTOSAR E2E profile 1 style protection of CAN frames: an alive counter and a CRC-8.

Layout (profile 1, data ID mode "both"): byte 0 holds the CRC, the low nibble of byte 1 the
counter (0..14; 15 is reserved by the profile). The CRC is CRC-8 SAE J1850 (polynomial 0x1D,
initial value 0xFF, final XOR 0xFF) computed over the data ID's low byte, its high byte, then
every payload byte except the CRC byte, so a frame copied from another message (another
data ID) fails the check even when its bytes are otherwise valid.

This module knows nothing about signals: the caller packs the counter through the DBC and
hands the packed bytes here; the CRC value goes back through the DBC too.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

COUNTER_MODULO = 15
"""Counter values are 0..14 (profile 1 reserves 15)."""


def _build_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _build_table()


def crc8_sae_j1850(data: bytes, initial: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (check value of b"123456789" is 0x4B)."""
    crc = initial
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes) -> int:
    """The profile 1 CRC of ``payload`` (all 8 bytes; byte 0, the CRC byte, is skipped)."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID must be 0..65535, got {data_id}")
    return crc8_sae_j1850(bytes((data_id & 0xFF, data_id >> 8)) + bytes(payload[1:]))


class CheckResult(enum.Enum):
    """What a receiver concluded about one frame (after the profile 1 state machine)."""

    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"
    """Valid, but one or more frames between this and the last were missed (within limits)."""
    FIRST = "first"
    """The first valid frame after start or after a sequence error: accepted, re-synchronised."""
    REPEATED = "repeated"
    WRONG_CRC = "wrong_crc"
    WRONG_SEQUENCE = "wrong_sequence"
    """More frames lost than ``max_delta_counter`` allows: rejected."""

    @property
    def is_valid(self) -> bool:
        """True when the frame's content may be used."""
        return self in (CheckResult.OK, CheckResult.OK_SOME_LOST, CheckResult.FIRST)


class E2EProtector:
    """The sender side: counts 0..14 and wraps; one per protected message."""

    def __init__(self, data_id: int) -> None:
        self.data_id = data_id
        self._counter = 0

    def next_counter(self) -> int:
        """The counter value for the next frame (call once per frame sent)."""
        value = self._counter
        self._counter = (self._counter + 1) % COUNTER_MODULO
        return value

    def rewind(self) -> None:
        """Step back one, so the next frame repeats the last counter (fault injection)."""
        self._counter = (self._counter - 1) % COUNTER_MODULO


@dataclass
class E2EChecker:
    """The receiver side of one message: checks CRC, counter, and freshness.

    ``max_delta_counter`` is how many counter steps a valid frame may jump (1 = no frame may be
    lost); ``timeout_s`` is how long without a valid frame makes the message stale.
    """

    data_id: int
    max_delta_counter: int = 2
    timeout_s: float = 0.1
    _last_counter: int | None = None
    _last_valid_s: float | None = None

    def check(self, payload: bytes, crc: int, counter: int, now_s: float) -> CheckResult:
        """Check one received frame whose decoded CRC and counter are given; updates state."""
        if e2e_crc(self.data_id, payload) != crc or not 0 <= counter < COUNTER_MODULO:
            return CheckResult.WRONG_CRC
        if self._last_counter is None:
            result = CheckResult.FIRST
        else:
            delta = (counter - self._last_counter) % COUNTER_MODULO
            if delta == 0:
                return CheckResult.REPEATED
            if delta == 1:
                result = CheckResult.OK
            elif delta <= self.max_delta_counter:
                result = CheckResult.OK_SOME_LOST
            else:
                # Re-synchronise on this frame but reject it, as profile 1 does.
                self._last_counter = counter
                return CheckResult.WRONG_SEQUENCE
        self._last_counter = counter
        self._last_valid_s = now_s
        return result

    def is_fresh(self, now_s: float) -> bool:
        """True when a valid frame arrived within ``timeout_s`` of ``now_s``."""
        return self._last_valid_s is not None and now_s - self._last_valid_s <= self.timeout_s
