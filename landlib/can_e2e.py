"""AUTOSAR E2E profile 1 (data ID mode "both") for CAN frames, through ``autosar-e2e``.

The ``autosar-e2e`` package (module ``e2e.p01``) is the implementation of the profile's
protection: its protect writes the CRC of E2E_P01Protect in place, its check is the CRC and
counter-range test of E2E_P01Check. It has no receiver state: ``P01Checker`` here is the
state machine of E2E_P01Check (AUTOSAR E2E library, profile 1) on top of the package's
check, and ``E2EReceiver`` feeds it one call per received frame and one per receive cycle
that passed without a frame, as a cyclic AUTOSAR receiver would.

Layout (profile 1 variant 1A, the package's default): byte 0 is the CRC, the low nibble of
byte 1 the counter 0..14 (15 is reserved). The data ID's two bytes are folded into the CRC,
never sent, so a frame copied from another message fails the check. This module knows no
signals: the caller packs the counter through the DBC and hands the packed bytes here.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from typing import Annotated

import e2e.p01
import msgspec

MAX_COUNTER = 14
"""Counter values are 0..14; 14 wraps to 0 (profile 1 reserves 15)."""

DATA_ID_MODE = e2e.p01.E2E_P01_DATAID_BOTH
"""Both data ID bytes enter every CRC (AUTOSAR E2E_P01_DATAID_BOTH)."""

_MAX_STATE_COUNTER = 14
"""MaxDeltaCounter and NoNewOrRepeatedDataCounter saturate here (E2E_P01Check)."""

_NO_NEW_DATA_SLACK_PERIODS = 0.5
"""A receive cycle counts as missed once a frame is this many periods later than due, so
ordinary arrival jitter is not reported as missing data."""

_StateCount = Annotated[int, msgspec.Meta(ge=0, le=MAX_COUNTER)]
_DeltaCount = Annotated[int, msgspec.Meta(ge=1, le=MAX_COUNTER)]


def _check_data_id(data_id: int) -> int:
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID must be 0..65535, got {data_id}")
    return data_id


class E2EProtector:
    """The sender side of one message (E2E_P01ProtectState): its counter and its data ID."""

    def __init__(self, data_id: int) -> None:
        self.data_id = _check_data_id(data_id)
        self._counter = 0

    def next_counter(self) -> int:
        """The counter value for the next frame (call once per frame sent)."""
        value = self._counter
        self._counter = (self._counter + 1) % (MAX_COUNTER + 1)
        return value

    def rewind(self) -> None:
        """Step back one, so the next frame repeats the last counter (fault injection)."""
        self._counter = (self._counter - 1) % (MAX_COUNTER + 1)

    def write_crc(self, data: bytearray) -> None:
        """Write the profile 1 CRC into byte 0 of ``data``, whose byte 1 holds the counter."""
        e2e.p01.e2e_p01_protect(
            data, self.data_id, data_id_mode=DATA_ID_MODE, increment_counter=False
        )


def is_protection_valid(data: bytes, data_id: int) -> bool:
    """The package's check: the CRC matches ``data_id`` and the counter is not 15."""
    # The package wants a writable buffer even though its check only reads.
    return bool(e2e.p01.e2e_p01_check(bytearray(data), data_id, data_id_mode=DATA_ID_MODE))


class CheckStatus(enum.Enum):
    """E2E_P01CheckStatusType: the verdict of one E2E_P01Check call."""

    OK = "ok"
    NO_NEW_DATA = "no_new_data"
    """A receive cycle passed without a frame."""
    WRONG_CRC = "wrong_crc"
    """CRC mismatch (another message, corruption) or the reserved counter 15."""
    SYNC = "sync"
    """In sequence, but the receiver is re-synchronising after a sequence error or too much
    missing or repeated data: not used yet."""
    INITIAL = "initial"
    """The first valid frame: it sets the counter reference and is not used."""
    REPEATED = "repeated"
    OK_SOME_LOST = "ok_some_lost"
    """Valid, with frames lost in between, within MaxDeltaCounter."""
    WRONG_SEQUENCE = "wrong_sequence"
    """The counter jumped by more than MaxDeltaCounter."""

    @property
    def is_usable(self) -> bool:
        """True when the frame's content may be used (OK and OKSOMELOST only)."""
        return self in (CheckStatus.OK, CheckStatus.OK_SOME_LOST)

    @property
    def is_error(self) -> bool:
        """True for a frame that is damaged, stale or out of sequence."""
        return self in (CheckStatus.WRONG_CRC, CheckStatus.REPEATED, CheckStatus.WRONG_SEQUENCE)


class E2ECheckSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The receiver parameters of E2E_P01ConfigType (counts of frames or receive cycles).

    ``max_delta_counter_init``: counter jump accepted at the next call after a valid frame is
    this + 1 (1: one frame may be lost), + 1 more per call without a valid frame;
    ``max_no_new_or_repeated_data``: more consecutive no-new-data or repeated calls than this
    make the receiver re-synchronise (status SYNC) on the next frames in sequence;
    ``sync_counter_init``: how many frames in sequence it reports SYNC (and does not use)
    after a sequence error before OK again.
    """

    max_delta_counter_init: _DeltaCount = 1
    max_no_new_or_repeated_data: _StateCount = 2
    sync_counter_init: _StateCount = 2


class P01Checker:
    """E2E_P01Check's state machine for one message (E2E_P01CheckState + the config)."""

    def __init__(self, data_id: int, settings: E2ECheckSettings) -> None:
        # A struct built in code is not validated as a decoded config is: convert checks it.
        try:
            msgspec.convert(msgspec.structs.asdict(settings), E2ECheckSettings)
        except msgspec.ValidationError as error:
            raise ValueError(f"E2E check settings: {error}") from None
        self.data_id = _check_data_id(data_id)
        self.settings = settings
        # E2E_P01CheckInit.
        self.last_valid_counter = 0
        self.max_delta_counter = 0
        self.is_waiting_for_first_data = True
        self.lost_data = 0
        self.sync_counter = 0
        self.no_new_or_repeated_data_counter = 0
        self.status = CheckStatus.NO_NEW_DATA

    def check(self, data: bytes, counter: int) -> CheckStatus:
        """Check one received frame; ``counter`` is its decoded ``E2E_Counter``."""
        self._start_call()
        if not is_protection_valid(data, self.data_id):
            self.status = CheckStatus.WRONG_CRC
        elif self.is_waiting_for_first_data:
            self.is_waiting_for_first_data = False
            self._accept(counter, lost=0)
            self.status = CheckStatus.INITIAL
        else:
            self.status = self._check_sequence(counter)
        return self.status

    def check_no_new_data(self) -> CheckStatus:
        """One call in a receive cycle that brought no frame."""
        self._start_call()
        self._count_no_new_or_repeated()
        self.status = CheckStatus.NO_NEW_DATA
        return self.status

    def _start_call(self) -> None:
        # Every call widens the accepted jump by one: a frame may have been lost meanwhile.
        self.max_delta_counter = min(self.max_delta_counter + 1, _MAX_STATE_COUNTER)

    def _count_no_new_or_repeated(self) -> None:
        self.no_new_or_repeated_data_counter = min(
            self.no_new_or_repeated_data_counter + 1, _MAX_STATE_COUNTER
        )

    def _accept(self, counter: int, lost: int) -> None:
        self.max_delta_counter = self.settings.max_delta_counter_init
        self.last_valid_counter = counter
        self.lost_data = lost

    def _check_sequence(self, counter: int) -> CheckStatus:
        delta = (counter - self.last_valid_counter) % (MAX_COUNTER + 1)
        if delta == 0:
            self._count_no_new_or_repeated()
            return CheckStatus.REPEATED
        if delta > self.max_delta_counter:
            self.no_new_or_repeated_data_counter = 0
            self.sync_counter = self.settings.sync_counter_init
            if self.sync_counter > 0:
                # Take this frame as the new reference; the next ones are counted as SYNC.
                self.max_delta_counter = self.settings.max_delta_counter_init
                self.last_valid_counter = counter
            return CheckStatus.WRONG_SEQUENCE
        self._accept(counter, lost=delta - 1)
        if self._is_synchronising():
            return CheckStatus.SYNC
        return CheckStatus.OK if delta == 1 else CheckStatus.OK_SOME_LOST

    def _is_synchronising(self) -> bool:
        if self.no_new_or_repeated_data_counter > self.settings.max_no_new_or_repeated_data:
            # Too long without new data: synchronise afresh.
            self.sync_counter = self.settings.sync_counter_init
            synchronising = True
        elif self.sync_counter > 0:
            self.sync_counter -= 1
            synchronising = True
        else:
            synchronising = False
        self.no_new_or_repeated_data_counter = 0
        return synchronising


class E2EReceiver:
    """One received message: its ``P01Checker`` called per frame and per missed receive
    cycle, the count of every status, and freshness (a usable frame within ``timeout_s``).

    No-new-data cycles are counted from the first frame on: before it the message is simply
    not fresh.
    """

    def __init__(self, checker: P01Checker, cycle_time_s: float, timeout_s: float) -> None:
        if not (cycle_time_s > 0 and timeout_s > 0):
            raise ValueError(
                f"E2E receiver needs a positive cycle time and timeout, got {cycle_time_s} s"
                f" and {timeout_s} s"
            )
        self.checker = checker
        self.cycle_time_s = cycle_time_s
        self.timeout_s = timeout_s
        self.counts = {status: 0 for status in CheckStatus}
        self._last_call_s: float | None = None
        self._last_usable_s: float | None = None

    def on_frame(self, data: bytes, counter: int, now_s: float) -> CheckStatus:
        """Check a frame received at ``now_s`` (s), after the cycles missed before it."""
        self.catch_up(now_s)
        status = self.checker.check(data, counter)
        self.counts[status] += 1
        self._last_call_s = now_s
        if status.is_usable:
            self._last_usable_s = now_s
        return status

    def catch_up(self, now_s: float) -> int:
        """Run the no-new-data call once per receive cycle that ended by ``now_s`` (s) without
        a frame; returns how many."""
        if self._last_call_s is None:
            return 0
        periods = (now_s - self._last_call_s) / self.cycle_time_s - _NO_NEW_DATA_SLACK_PERIODS
        missed = max(0, math.floor(periods))
        # The state saturates after _MAX_STATE_COUNTER + 1 calls: more change nothing.
        for _ in range(min(missed, _MAX_STATE_COUNTER + 1)):
            self.checker.check_no_new_data()
        self.counts[CheckStatus.NO_NEW_DATA] += missed
        self._last_call_s += missed * self.cycle_time_s
        return missed

    def is_fresh(self, now_s: float) -> bool:
        """True when a usable frame arrived within ``timeout_s`` of ``now_s`` (s)."""
        return self._last_usable_s is not None and now_s - self._last_usable_s <= self.timeout_s


def status_counters(receivers: Iterable[E2EReceiver]) -> dict[str, int]:
    """``e2e_<status>``: how often each status occurred, summed over ``receivers``."""
    totals = {f"e2e_{status.value}": 0 for status in CheckStatus}
    for receiver in receivers:
        for status, count in receiver.counts.items():
            totals[f"e2e_{status.value}"] += count
    return totals
