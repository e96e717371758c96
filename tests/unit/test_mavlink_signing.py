"""MAVLink 2 signing's acceptance rule, on frames that pymavlink itself signs and packs.

The sender is a pymavlink ``MAVLink`` object with its own signing state set (key, link id,
timestamp, ``sign_outgoing``), as ``mavutil``'s ``setup_signing`` sets it; the receiver is a
pymavlink parser with the guard attached, as the bridge's and the simulated autopilot's are.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import msgspec
import pytest

from landlib.mavlink_dialect import mavlink
from landlib.mavlink_signing import (
    NEW_STREAM_WINDOW,
    SigningError,
    SigningGuard,
    SigningSettings,
    is_refused,
    read_key,
    signing_key,
    signing_timestamp,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
NOW_UNIX_S = 1_800_000_000.0


def _sender(key: bytes | None, timestamp: int, link_id: int = 7) -> Any:
    """A pymavlink encoder as the ground station (255, 190), signing with ``key`` from
    ``timestamp`` (unsigned without a key)."""
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        sender.signing.secret_key = key
        sender.signing.link_id = link_id
        sender.signing.timestamp = timestamp
        sender.signing.sign_outgoing = True
    return sender


def _arm_frame(sender: Any) -> bytes:
    message = sender.command_long_encode(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    return bytes(message.pack(sender))


def _receiver(guard: SigningGuard) -> Any:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    guard.attach(parser)
    return parser


def _parse(parser: Any, frame: bytes) -> Any:
    messages = parser.parse_buffer(frame)
    assert messages is not None and len(messages) == 1
    return messages[0]


def _guard(**arguments: Any) -> SigningGuard:
    return SigningGuard(KEY, clock_unix_s=lambda: NOW_UNIX_S, **arguments)


NOW = signing_timestamp(NOW_UNIX_S)


def test_a_frame_pymavlink_signed_with_the_key_is_accepted() -> None:
    guard = _guard()
    frame = _arm_frame(_sender(KEY, NOW))
    assert frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
    message = _parse(_receiver(guard), frame)
    assert message.get_type() == "COMMAND_LONG"
    assert message.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert message.get_signed() and message.get_link_id() == 7
    assert guard.counters == {
        "signed_accepted": 1,
        "unsigned_accepted": 0,
        "unsigned_refused": 0,
        "bad_signatures": 0,
        "replays": 0,
    }


def test_a_frame_signed_with_another_key_is_refused_as_a_bad_signature() -> None:
    guard = _guard()
    message = _parse(_receiver(guard), _arm_frame(_sender(OTHER_KEY, NOW)))
    assert is_refused(message)
    assert guard.counters["bad_signatures"] == 1
    assert guard.counters["signed_accepted"] == guard.counters["unsigned_refused"] == 0


def test_an_unsigned_frame_is_refused_when_signing_is_required() -> None:
    guard = _guard()
    message = _parse(_receiver(guard), _arm_frame(_sender(None, 0)))
    assert is_refused(message)
    assert guard.counters["unsigned_refused"] == 1
    assert guard.counters["bad_signatures"] == 0


def test_an_unsigned_frame_is_taken_and_counted_when_signing_is_not_required() -> None:
    guard = _guard(is_unsigned_accepted=True)
    parser = _receiver(guard)
    assert _parse(parser, _arm_frame(_sender(None, 0))).get_type() == "COMMAND_LONG"
    assert guard.counters["unsigned_accepted"] == 1
    # A wrong signature stays refused: only frames without one are let through.
    assert is_refused(_parse(parser, _arm_frame(_sender(OTHER_KEY, NOW))))
    assert guard.counters["bad_signatures"] == 1 and guard.counters["unsigned_accepted"] == 1


def test_a_replayed_frame_is_refused_on_any_connection_of_the_same_end() -> None:
    guard = _guard()
    first, second = _receiver(guard), _receiver(guard)
    sender = _sender(KEY, NOW)
    frame = _arm_frame(sender)
    assert _parse(first, frame).get_type() == "COMMAND_LONG"
    assert is_refused(_parse(first, frame))
    assert is_refused(_parse(second, frame))
    assert guard.counters["replays"] == 2
    # The sender's next frame (timestamp one unit on) is taken.
    assert _parse(second, _arm_frame(sender)).get_type() == "COMMAND_LONG"
    assert guard.counters["signed_accepted"] == 2


def test_a_new_stream_more_than_a_minute_old_is_a_replay() -> None:
    guard = _guard()
    parser = _receiver(guard)
    stale = _arm_frame(_sender(KEY, NOW - NEW_STREAM_WINDOW - 1))
    assert is_refused(_parse(parser, stale))
    assert guard.counters["replays"] == 1
    fresh = _arm_frame(_sender(KEY, NOW - NEW_STREAM_WINDOW + 100, link_id=8))
    assert _parse(parser, fresh).get_type() == "COMMAND_LONG"


def test_a_forged_frame_from_the_future_does_not_lock_the_real_sender_out() -> None:
    """A stranger copies the ground station's stream (link id, system, component) with a
    timestamp far ahead: refused, and the real sender's next frame is still taken. pymavlink's
    own check, which records the timestamp before it checks the signature, locks it out."""
    forged = _arm_frame(_sender(OTHER_KEY, NOW + 10**9))
    real = _arm_frame(_sender(KEY, NOW))
    guard = _guard()
    parser = _receiver(guard)
    assert is_refused(_parse(parser, forged))
    assert _parse(parser, real).get_type() == "COMMAND_LONG"

    plain = mavlink.MAVLink(None)
    plain.robust_parsing = True
    plain.signing.secret_key = KEY
    plain.signing.timestamp = NOW
    assert is_refused(_parse(plain, forged))
    assert is_refused(_parse(plain, real))


def test_attach_signs_what_the_object_sends_with_a_timestamp_at_the_clock() -> None:
    guard = _guard(link_id=3)
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    guard.attach(sender)
    frame = bytes(sender.heartbeat_encode(2, 3, 0, 4, 3).pack(sender))
    assert frame[-13] == 3
    assert int.from_bytes(frame[-12:-6], "little") == NOW
    receiver = _receiver(_guard())
    assert _parse(receiver, frame).get_type() == "HEARTBEAT"


def test_stamp_brings_a_quiet_sender_up_to_the_clock() -> None:
    now_unix_s = [NOW_UNIX_S]
    guard = SigningGuard(KEY, clock_unix_s=lambda: now_unix_s[0])
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    guard.attach(sender)
    now_unix_s[0] += 3600.0
    guard.stamp(sender)
    assert sender.signing.timestamp == signing_timestamp(NOW_UNIX_S + 3600.0)
    # A receiver started now takes it as a new stream (it would be an hour behind otherwise).
    later = SigningGuard(KEY, clock_unix_s=lambda: now_unix_s[0])
    assert _parse(_receiver(later), _arm_frame(sender)).get_type() == "COMMAND_LONG"


def test_key_file_holds_64_hex_digits(tmp_path: Path) -> None:
    path = tmp_path / "signing.key"
    path.write_text(KEY.hex().upper() + "\n")
    assert read_key(path) == KEY
    for text, detail in (
        (KEY.hex()[:-2], "62 characters"),
        (KEY.hex() + "00", "66 characters"),
        ("zz" + KEY.hex()[2:], "non-hex"),
        ("", "0 characters"),
    ):
        path.write_text(text)
        with pytest.raises(SigningError, match=detail):
            read_key(path)
    path.write_text("0" * 64)
    with pytest.raises(SigningError, match="all-zero key"):
        read_key(path)
    path.write_bytes(os.urandom(32))  # raw bytes are not the format
    with pytest.raises(SigningError, match="signing key file"):
        read_key(path)
    with pytest.raises(SigningError, match="No such file"):
        read_key(tmp_path / "missing.key")


def test_settings_name_the_key_require_it_and_reject_unknown_keys(tmp_path: Path) -> None:
    assert signing_key(SigningSettings()) is None
    assert SigningGuard.from_settings(SigningSettings()) is None
    with pytest.raises(SigningError, match="required but no key_file"):
        signing_key(SigningSettings(required=True))
    with pytest.raises(SigningError, match="cannot read"):
        signing_key(SigningSettings(key_file=str(tmp_path / "missing.key")))
    path = tmp_path / "signing.key"
    path.write_text(KEY.hex())
    guard = SigningGuard.from_settings(SigningSettings(key_file=str(path), link_id=9))
    assert guard is not None and guard.link_id == 9
    with pytest.raises(msgspec.ValidationError, match="unknown field"):
        msgspec.convert({"key_file": str(path), "requried": True}, SigningSettings)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"link_id": 256}, SigningSettings)
    assert signing_timestamp(time.time()) > 0
