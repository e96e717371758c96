"""AUTOSAR E2E profile 1 (data ID mode both): interoperability with the ``autosar-e2e``
package, the published vectors, and every status of the E2E_P01Check state machine."""

from __future__ import annotations

from pathlib import Path

import e2e.p01
import msgspec
import pytest

from landlib.can_e2e import (
    CheckStatus,
    E2ECheckSettings,
    E2EProtector,
    E2EReceiver,
    P01Checker,
    is_protection_valid,
)
from landlib.vcu_dbc import COMMAND, DatabaseError, VcuDatabase

DATABASE = VcuDatabase()
BOTH = e2e.p01.E2E_P01_DATAID_BOTH

SAMPLE_SIGNALS: dict[str, dict[str, float | int | str]] = {
    "VCU_Command": {
        "Gear": "drive",
        "DriveEnable": 1,
        "StopRequest": 0,
        "TargetSpeed": 1.25,
        "SteeringAngle": -0.1,
        "BrakeRequest": 12.5,
    },
    "VCU_Status": {
        "Gear": "reverse",
        "DriveEnabled": 1,
        "StopActive": 0,
        "VehicleSpeed": -1.5,
        "SteeringAngle": 0.2,
        "FaultCommandTimeout": 0,
        "FaultCommandE2E": 1,
        "FaultMcu": 0,
        "FaultSteering": 1,
    },
    "MCU_Status": {
        "MotorRpm": -380,
        "MotorCurrent": 12.5,
        "MotorTemperature": 55,
        "FaultOvercurrent": 1,
        "FaultOvertemperature": 0,
        "FaultUndervoltage": 1,
        "FaultEncoder": 0,
    },
    "Steering_Status": {
        "SteeringAngleActual": -0.2,
        "SteeringAngleTarget": -0.25,
        "ServoCurrent": 1.0,
        "FaultServoOverload": 0,
        "FaultServoPosition": 1,
    },
}
FRAMES_PER_TEST = 32
"""More than two counter wraps (0..14)."""


def test_every_protected_message_of_the_dbc_has_a_sample() -> None:
    assert set(DATABASE.protected_messages) == set(SAMPLE_SIGNALS)
    assert [DATABASE.data_id(name) for name in DATABASE.protected_messages] == [
        0x1101,
        0x1102,
        0x1103,
        0x1104,
    ]


# AUTOSAR_PRS_E2EProtocol, profile 1 protocol examples (also the package's own tests): data
# ID 0x123, eight zero bytes, DATAID_BOTH.
PUBLISHED_DATA_ID = 0x123
PUBLISHED_COUNTER_0 = bytes.fromhex("cc00000000000000")
PUBLISHED_COUNTER_1 = bytes.fromhex("9101000000000000")


def test_published_vectors_are_what_our_protector_writes() -> None:
    protector = E2EProtector(PUBLISHED_DATA_ID)
    written = []
    for _ in range(2):
        data = bytearray(8)
        data[1] = protector.next_counter()  # the vector's layout: counter in byte 1
        protector.write_crc(data)
        written.append(bytes(data))
    assert written == [PUBLISHED_COUNTER_0, PUBLISHED_COUNTER_1]


def test_published_vectors_pass_our_check_and_a_changed_byte_fails() -> None:
    checker = P01Checker(PUBLISHED_DATA_ID, E2ECheckSettings())
    assert checker.check(PUBLISHED_COUNTER_0, 0) is CheckStatus.INITIAL
    assert checker.check(PUBLISHED_COUNTER_1, 1) is CheckStatus.OK
    # The package's negative vector: the high nibble of byte 1 changed, the CRC kept.
    assert checker.check(bytes.fromhex("cc10000000000000"), 0) is CheckStatus.WRONG_CRC
    assert is_protection_valid(PUBLISHED_COUNTER_0, PUBLISHED_DATA_ID)
    assert not is_protection_valid(PUBLISHED_COUNTER_0, PUBLISHED_DATA_ID + 1)


@pytest.mark.parametrize("name", DATABASE.protected_messages)
def test_our_frames_pass_the_package_check_only_under_their_own_data_id(name: str) -> None:
    protector = DATABASE.protector(name)
    frame_id = DATABASE.frame_id(name)
    others = [DATABASE.data_id(other) for other in DATABASE.protected_messages if other != name]
    for index in range(FRAMES_PER_TEST):
        data = DATABASE.encode(name, SAMPLE_SIGNALS[name], protector)
        assert DATABASE.decode(frame_id, data).counter == index % 15
        assert e2e.p01.e2e_p01_check(bytearray(data), DATABASE.data_id(name), data_id_mode=BOTH)
        for data_id in others:
            assert not e2e.p01.e2e_p01_check(bytearray(data), data_id, data_id_mode=BOTH)


@pytest.mark.parametrize("name", DATABASE.protected_messages)
def test_frames_the_package_protects_pass_our_check(name: str) -> None:
    frame_id = DATABASE.frame_id(name)
    data_id = DATABASE.data_id(name)
    # The package as the sender: it increments the counter in the frame and writes the CRC.
    data = bytearray(DATABASE.encode(name, SAMPLE_SIGNALS[name], DATABASE.protector(name)))
    receiver = DATABASE.receiver(name, E2ECheckSettings())
    statuses = []
    for index in range(FRAMES_PER_TEST):
        e2e.p01.e2e_p01_protect(data, data_id, data_id_mode=BOTH, increment_counter=True)
        frame = DATABASE.decode(frame_id, bytes(data))
        assert frame.counter == (index + 1) % 15
        assert frame.signals == pytest.approx(SAMPLE_SIGNALS[name])
        statuses.append(receiver.on_frame(bytes(data), frame.counter, now_s=index * 0.02))
    assert statuses == [CheckStatus.INITIAL] + [CheckStatus.OK] * (FRAMES_PER_TEST - 1)
    # Under another message's data ID the same frames are rejected.
    other = next(n for n in DATABASE.protected_messages if n != name)
    masquerade = P01Checker(DATABASE.data_id(other), E2ECheckSettings())
    assert masquerade.check(bytes(data), DATABASE.decode(frame_id, bytes(data)).counter) is (
        CheckStatus.WRONG_CRC
    )


# The state machine, driven with published-layout frames of data ID 0x123.


def _frame(counter: int) -> bytes:
    data = bytearray(8)
    data[1] = counter
    data[5] = 0x5A  # some payload
    E2EProtector(PUBLISHED_DATA_ID).write_crc(data)
    return bytes(data)


def _checker(**settings: int) -> P01Checker:
    return P01Checker(PUBLISHED_DATA_ID, E2ECheckSettings(**settings))


def _run(checker: P01Checker, counters: list[int | None]) -> list[CheckStatus]:
    """Check each counter's frame in turn; None is a receive cycle without a frame."""
    return [
        checker.check_no_new_data() if counter is None else checker.check(_frame(counter), counter)
        for counter in counters
    ]


OK, LOST, REPEATED = CheckStatus.OK, CheckStatus.OK_SOME_LOST, CheckStatus.REPEATED
INITIAL, SYNC, WRONG_SEQUENCE = CheckStatus.INITIAL, CheckStatus.SYNC, CheckStatus.WRONG_SEQUENCE
NO_NEW_DATA = CheckStatus.NO_NEW_DATA


def test_initial_then_ok_across_the_counter_wrap() -> None:
    checker = _checker()
    assert checker.status is NO_NEW_DATA  # E2E_P01CheckInit
    assert _run(checker, [12, 13, 14, 0, 1]) == [INITIAL, OK, OK, OK, OK]
    assert checker.last_valid_counter == 1
    assert not INITIAL.is_usable and OK.is_usable


def test_repeated_counter_is_rejected_and_keeps_the_reference() -> None:
    checker = _checker()
    assert _run(checker, [3, 4, 4, 5]) == [INITIAL, OK, REPEATED, OK]
    assert REPEATED.is_error and not REPEATED.is_usable


def test_ok_some_lost_within_max_delta_counter() -> None:
    checker = _checker(max_delta_counter_init=1)
    # Init 1: the next call accepts a jump of 2 (one frame lost), not 3.
    assert _run(checker, [0, 2]) == [INITIAL, LOST]
    assert checker.lost_data == 1
    assert _run(checker, [3]) == [OK] and checker.lost_data == 0
    assert LOST.is_usable


def test_wrong_sequence_then_sync_counter_then_ok() -> None:
    checker = _checker(max_delta_counter_init=1, sync_counter_init=2)
    assert _run(checker, [0, 1, 5]) == [INITIAL, OK, WRONG_SEQUENCE]
    # The out-of-sequence frame became the reference; the next sync_counter_init frames in
    # sequence are SYNC (not used), then OK.
    assert checker.last_valid_counter == 5 and checker.sync_counter == 2
    assert _run(checker, [6, 7, 8, 9]) == [SYNC, SYNC, OK, OK]
    assert checker.sync_counter == 0
    assert WRONG_SEQUENCE.is_error and not SYNC.is_usable and not SYNC.is_error


def test_a_sequence_error_during_sync_restarts_the_sync_counter() -> None:
    checker = _checker(sync_counter_init=3)
    assert _run(checker, [0, 1, 6, 7, 12, 13, 14, 0, 1]) == [
        INITIAL,
        OK,
        WRONG_SEQUENCE,
        SYNC,
        WRONG_SEQUENCE,
        SYNC,
        SYNC,
        SYNC,
        OK,
    ]


def test_without_a_sync_counter_a_sequence_error_keeps_the_old_reference() -> None:
    # SyncCounterInit 0: the reference stays; only the widening tolerance (or the counter
    # coming round to the old reference) ends the errors, as the profile specifies.
    checker = _checker(max_delta_counter_init=1, sync_counter_init=0)
    assert _run(checker, [0, 5]) == [INITIAL, WRONG_SEQUENCE]
    assert checker.last_valid_counter == 0
    assert checker.max_delta_counter == 2  # widened, not reset


def test_no_new_data_widens_the_accepted_jump() -> None:
    checker = _checker(max_delta_counter_init=1, max_no_new_or_repeated_data=2)
    assert _run(checker, [0, None, None, 4]) == [INITIAL, NO_NEW_DATA, NO_NEW_DATA, LOST]
    # 1 + one per call: after two empty cycles a jump of 4 is within the tolerance; one more
    # would not be.
    checker = _checker(max_delta_counter_init=1)
    assert _run(checker, [0, None, None, 5]) == [INITIAL, NO_NEW_DATA, NO_NEW_DATA, WRONG_SEQUENCE]


def test_too_many_no_new_data_cycles_resynchronise() -> None:
    checker = _checker(max_no_new_or_repeated_data=2, sync_counter_init=1)
    assert _run(checker, [0, None, None, 1]) == [INITIAL, NO_NEW_DATA, NO_NEW_DATA, OK]
    assert _run(checker, [None, None, None, 2, 3, 4]) == [
        NO_NEW_DATA,
        NO_NEW_DATA,
        NO_NEW_DATA,
        SYNC,  # 3 > 2: the sync counter starts
        SYNC,
        OK,
    ]


def test_too_many_repeated_frames_resynchronise() -> None:
    checker = _checker(max_no_new_or_repeated_data=1, sync_counter_init=0)
    assert _run(checker, [0, 1, 1, 1, 2, 3]) == [INITIAL, OK, REPEATED, REPEATED, SYNC, OK]


def test_wrong_crc_reserved_counter_and_no_reference_change() -> None:
    checker = _checker()
    assert _run(checker, [0]) == [INITIAL]
    damaged = bytearray(_frame(1))
    damaged[6] ^= 0x01
    assert checker.check(bytes(damaged), 1) is CheckStatus.WRONG_CRC
    reserved = bytearray(_frame(0))
    reserved[1] = 15  # the CRC is right for it, but 15 is not a profile 1 counter
    E2EProtector(PUBLISHED_DATA_ID).write_crc(reserved)
    assert checker.check(bytes(reserved), 15) is CheckStatus.WRONG_CRC
    assert checker.last_valid_counter == 0
    # Two failed calls widened the tolerance: a jump of 3 passes as some lost.
    assert _run(checker, [3]) == [LOST]
    assert CheckStatus.WRONG_CRC.is_error


def test_settings_out_of_range_are_refused_with_the_field_named() -> None:
    with pytest.raises(ValueError, match="sync_counter_init"):
        _checker(sync_counter_init=15)
    with pytest.raises(ValueError, match="max_delta_counter_init"):
        _checker(max_delta_counter_init=0)
    with pytest.raises(ValueError, match="data ID must be 0..65535, got 70000"):
        P01Checker(70000, E2ECheckSettings())
    with pytest.raises(msgspec.ValidationError, match="unknown field `max_delta_counter`"):
        msgspec.convert({"max_delta_counter": 2}, E2ECheckSettings)


# The receiver: one check per frame and per missed receive cycle, freshness.


def _receiver(**settings: int) -> E2EReceiver:
    return E2EReceiver(_checker(**settings), cycle_time_s=0.02, timeout_s=0.1)


def test_receiver_counts_missed_cycles_but_not_jitter() -> None:
    receiver = _receiver()
    assert receiver.catch_up(5.0) == 0  # nothing expected before the first frame
    assert receiver.on_frame(_frame(0), 0, now_s=1.0) is INITIAL
    assert receiver.on_frame(_frame(1), 1, now_s=1.029) is OK  # 9 ms late: jitter
    assert receiver.on_frame(_frame(3), 3, now_s=1.069) is LOST  # one frame lost
    assert receiver.counts[NO_NEW_DATA] == 1
    assert receiver.catch_up(1.1) == 1  # 31 ms after the last frame
    assert receiver.catch_up(1.1) == 0
    assert receiver.counts == {
        **{status: 0 for status in CheckStatus},
        INITIAL: 1,
        OK: 1,
        LOST: 1,
        NO_NEW_DATA: 2,
    }


def test_receiver_after_a_long_silence_counts_every_cycle_and_resynchronises() -> None:
    receiver = _receiver(max_no_new_or_repeated_data=2, sync_counter_init=2)
    receiver.on_frame(_frame(0), 0, now_s=0.0)
    receiver.on_frame(_frame(1), 1, now_s=0.02)
    assert receiver.catch_up(3600.0) == 179_998
    assert receiver.checker.max_delta_counter == 14  # saturated
    statuses = [
        receiver.on_frame(_frame(c), c, now_s=3600.0 + i * 0.02)
        for i, c in enumerate([9, 10, 11, 12])
    ]
    assert statuses == [SYNC, SYNC, SYNC, OK]


def test_receiver_is_fresh_only_after_a_usable_frame_within_the_timeout() -> None:
    receiver = _receiver()
    receiver.on_frame(_frame(0), 0, now_s=1.0)
    assert not receiver.is_fresh(1.0)  # INITIAL is not used
    receiver.on_frame(_frame(1), 1, now_s=1.02)
    assert receiver.is_fresh(1.119)
    assert not receiver.is_fresh(1.121)
    receiver.on_frame(_frame(1), 1, now_s=1.04)  # repeated: does not refresh
    assert not receiver.is_fresh(1.121)


def test_database_receiver_uses_the_dbc_cycle_time_and_timeout() -> None:
    receiver = DATABASE.receiver(COMMAND, E2ECheckSettings())
    # DBC: 20 ms cycle, 5 periods.
    assert receiver.cycle_time_s == pytest.approx(0.02)
    assert receiver.timeout_s == pytest.approx(0.1)
    assert receiver.checker.data_id == 0x1101


def test_a_dbc_with_e2e_signals_elsewhere_is_refused() -> None:
    text = (Path(__file__).parents[2] / "schemas" / "vcu.dbc").read_text(encoding="utf-8")
    signed = text.replace(" SG_ E2E_Counter : 8|4@1+", " SG_ E2E_Counter : 8|4@1-", 1)
    with pytest.raises(DatabaseError, match="VCU_Command: E2E_Counter must be bits 8..11"):
        VcuDatabase(signed)
