"""E2E profile 1: CRC-8 SAE J1850, the counter, and the receiver's verdicts."""

from __future__ import annotations

from landlib.can_e2e import CheckResult, E2EChecker, E2EProtector, crc8_sae_j1850, e2e_crc
from landlib.vcu_dbc import COMMAND, VcuDatabase

SIGNALS = {
    "Gear": "drive",
    "DriveEnable": 1,
    "StopRequest": 0,
    "TargetSpeed": 1.0,
    "SteeringAngle": 0.1,
    "BrakeRequest": 0.0,
}


def test_crc8_sae_j1850_check_value() -> None:
    # The catalogue check value of CRC-8/SAE-J1850 over "123456789".
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_data_id_is_folded_into_the_crc() -> None:
    payload = bytes(8)
    assert e2e_crc(0x1101, payload) != e2e_crc(0x1102, payload)


def test_counter_wraps_after_14() -> None:
    protector = E2EProtector(1)
    values = [protector.next_counter() for _ in range(17)]
    assert values[:15] == list(range(15))
    assert values[15:] == [0, 1]


def _frame(database: VcuDatabase, protector: E2EProtector) -> tuple[bytes, int, int]:
    data = database.encode(COMMAND, SIGNALS, protector)
    decoded = database.decode(database.frame_id(COMMAND), data)
    return data, decoded.crc, decoded.counter


def test_checker_verdicts() -> None:
    database = VcuDatabase()
    protector = database.protector(COMMAND)
    checker = database.checker(COMMAND, max_delta_counter=2)
    first = _frame(database, protector)
    assert checker.check(*first, now_s=0.0) is CheckResult.FIRST
    assert checker.check(*_frame(database, protector), now_s=0.02) is CheckResult.OK
    repeated = _frame(database, protector)
    assert checker.check(*repeated, now_s=0.04) is CheckResult.OK
    assert checker.check(*repeated, now_s=0.06) is CheckResult.REPEATED
    _frame(database, protector)  # one frame lost: allowed
    assert checker.check(*_frame(database, protector), now_s=0.08) is CheckResult.OK_SOME_LOST
    for _ in range(3):
        _frame(database, protector)  # three lost: more than max_delta_counter
    assert checker.check(*_frame(database, protector), now_s=0.1) is CheckResult.WRONG_SEQUENCE
    # Re-synchronised: the next in-sequence frame is good again.
    assert checker.check(*_frame(database, protector), now_s=0.12) is CheckResult.OK
    data, crc, counter = _frame(database, protector)
    damaged = data[:3] + bytes([data[3] ^ 0x01]) + data[4:]
    assert checker.check(damaged, crc, counter, now_s=0.14) is CheckResult.WRONG_CRC


def test_checker_times_out_after_missed_periods() -> None:
    database = VcuDatabase()
    checker = database.checker(COMMAND)
    # DBC: 20 ms cycle, 5 periods.
    assert abs(checker.timeout_s - 0.1) < 1e-9
    assert not checker.is_fresh(0.0)
    checker.check(*_frame(database, database.protector(COMMAND)), now_s=1.0)
    assert checker.is_fresh(1.09)
    assert not checker.is_fresh(1.11)


def test_frame_from_another_message_fails_the_crc() -> None:
    database = VcuDatabase()
    data, crc, counter = _frame(database, database.protector(COMMAND))
    other = E2EChecker(data_id=database.data_id("VCU_Status"))
    assert other.check(data, crc, counter, now_s=0.0) is CheckResult.WRONG_CRC
