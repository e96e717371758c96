"""MAVLink 2 message signing for both ends of the FCS link: the key file, the settings, and the
rule that accepts or refuses a received frame.

pymavlink does the signing: ``SigningGuard.attach`` sets its ``MAVLink.signing`` state (the
secret key, ``sign_outgoing``, the link id and timestamp) so that every frame its encoders pack
carries the 13-byte signature block, and its parser asks the guard about every frame it
decodes: ``check_signature`` for a signed frame, ``allow_unsigned_callback`` for an unsigned
one (and for a signed one the check refused, which stays refused). A refused frame comes out
of pymavlink's parser as BAD_DATA with the reason ``REFUSED_REASON`` (``is_refused``); the
guard has already counted it by kind, so a receiver does not count it again as corrupt.

The acceptance rule of a signed frame (``SigningGuard.check``) is the MAVLink 2 signing
specification's, in the order of its C library (``mavlink_signature_check``): the signature
first (SHA-256 of the key and the frame up to the signature, its first six bytes), then the
timestamp per stream (link id, system, component): newer than that stream's last accepted
one, and for a stream not seen yet at most one minute older than the local time. pymavlink's
own ``check_signature`` records a stream's timestamp before it checks the signature, so one
forged frame with a far-future timestamp would lock the real sender out until then; that is
why the guard replaces it.

The key file holds the 32-byte secret as 64 hexadecimal digits on one line (whitespace around
them is ignored, nothing else is allowed; not all zero): ``landair fcs signing-key FILE``
writes one.
MAVProxy's and Mission Planner's passphrase keys are the SHA-256 of the passphrase, so
``printf %s PASSPHRASE | sha256sum`` gives the same key in this format.
"""

from __future__ import annotations

import hashlib
import hmac
import string
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

KEY_LENGTH_BYTES = 32
SIGNATURE_BLOCK_BYTES = 13
"""Link id (1), timestamp (6), signature (6): the tail of a signed frame."""
SIGNING_EPOCH_UNIX_S = 1420070400
"""1 January 2015 00:00 UTC: the signing timestamp counts 10 µs units from here."""
TIMESTAMP_UNITS_PER_S = 100_000
NEW_STREAM_WINDOW = 60 * TIMESTAMP_UNITS_PER_S
"""A stream not seen before may start at most one minute behind the local time."""
REFUSED_REASON = "Invalid signature"
"""pymavlink's BAD_DATA reason for a frame its signing refused."""

REFUSAL_COUNTERS = ("unsigned_refused", "bad_signatures", "replays")
"""The guard's counters of refused frames (with no heartbeat either: most likely another key
at one end)."""

Verdict = Literal["accepted", "bad_signature", "replayed"]
"""A signed frame: accepted; signature wrong (another key, or altered); timestamp old."""

LinkId = Annotated[int, msgspec.Meta(ge=0, le=255)]


class SigningError(ValueError):
    """Signing cannot be set up: the message names the file and the problem."""


class SigningSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``key_file``: the secret (64 hex digits; empty: no key); ``required``: refuse unsigned
    frames, and refuse to start without a good key (otherwise a key, if given, signs what is
    sent and checks signed frames, while unsigned ones are still taken and counted: a link
    being moved to signing); ``link_id``: this end's link id in the signature block."""

    key_file: str = ""
    required: bool = False
    link_id: LinkId = 1


def read_key(path: str | Path) -> bytes:
    """The 32-byte key of a key file; ``SigningError`` when unreadable or malformed."""
    try:
        text = Path(path).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as error:
        detail = error.strerror if isinstance(error, OSError) else "not ASCII text"
        raise SigningError(f"cannot read signing key file {path}: {detail}") from None
    if len(text) != 2 * KEY_LENGTH_BYTES or not set(text) <= set(string.hexdigits):
        raise SigningError(
            f"signing key file {path} must hold {2 * KEY_LENGTH_BYTES} hexadecimal digits"
            f" ({KEY_LENGTH_BYTES} bytes), found {len(text)} characters"
            + ("" if set(text) <= set(string.hexdigits) else " with non-hex ones")
        )
    key = bytes.fromhex(text)
    if not any(key):
        # SETUP_SIGNING's "signing off"; as a key, anyone could guess it.
        raise SigningError(f"signing key file {path} holds the all-zero key")
    return key


def signing_key(settings: SigningSettings) -> bytes | None:
    """The key the settings name, None when they name none and do not require one;
    ``SigningError`` when required without a key file, or the file is bad (a bad key file is
    refused even when signing is not required: it was meant to be used)."""
    if not settings.key_file:
        if settings.required:
            raise SigningError("MAVLink signing is required but no key_file is set")
        return None
    return read_key(settings.key_file)


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 µs units since 2015) of a UNIX time (s)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def is_refused(message: Any) -> bool:
    """True for the BAD_DATA pymavlink's parser makes of a frame the guard refused."""
    return message.get_type() == "BAD_DATA" and message.reason == REFUSED_REASON


class SigningGuard:
    """One end's signing: the key, whether unsigned frames are taken, the streams heard, and
    the counters (``counters``): ``signed_accepted``, ``unsigned_accepted``,
    ``unsigned_refused``, ``bad_signatures``, ``replays``.

    Shared by every pymavlink object of that end (``attach``), so that a frame replayed on
    another connection is still a replay; they must be parsed on one thread.
    """

    def __init__(
        self,
        key: bytes,
        *,
        is_unsigned_accepted: bool = False,
        link_id: int = 1,
        clock_unix_s: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != KEY_LENGTH_BYTES:
            raise SigningError(f"a signing key has {KEY_LENGTH_BYTES} bytes, not {len(key)}")
        self._key = key
        self._is_unsigned_accepted = is_unsigned_accepted
        self.link_id = link_id
        self._clock_unix_s = clock_unix_s
        self._streams: dict[tuple[int, int, int], int] = {}
        self._newest_timestamp = 0
        self._is_signed_refused = False
        self.counters = {
            "signed_accepted": 0,
            "unsigned_accepted": 0,
            "unsigned_refused": 0,
            "bad_signatures": 0,
            "replays": 0,
        }

    @classmethod
    def from_settings(cls, settings: SigningSettings) -> SigningGuard | None:
        """The guard the settings ask for (None: signing off); ``SigningError`` as
        ``signing_key``."""
        key = signing_key(settings)
        if key is None:
            return None
        return cls(key, is_unsigned_accepted=not settings.required, link_id=settings.link_id)

    def attach(self, mav: Any) -> None:
        """Sign what pymavlink's ``MAVLink`` object ``mav`` sends and check what it parses."""
        mav.signing.secret_key = self._key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = self.link_id
        mav.signing.allow_unsigned_callback = self._on_unsigned
        # pymavlink calls ``self.check_signature``: the instance attribute takes its place.
        mav.check_signature = self._on_signed
        self.stamp(mav)

    @staticmethod
    def detach(mav: Any) -> None:
        """Turn signing off on ``mav``: nothing it sends is signed, everything it parses taken."""
        mav.signing.secret_key = None
        mav.signing.sign_outgoing = False
        mav.signing.allow_unsigned_callback = None
        vars(mav).pop("check_signature", None)  # pymavlink's own method again

    def stamp(self, mav: Any) -> None:
        """Bring ``mav``'s sending timestamp up to the clock: pymavlink adds one unit a frame
        only, so a quiet sender would fall behind the time and a receiver that restarts would
        take its frames for replays (ArduPilot keeps its own up to its clock likewise)."""
        mav.signing.timestamp = max(mav.signing.timestamp, self._local_timestamp())

    def _local_timestamp(self) -> int:
        return max(signing_timestamp(self._clock_unix_s()), self._newest_timestamp)

    def check(self, frame: bytes | bytearray, system_id: int, component_id: int) -> Verdict:
        """The acceptance rule of one signed frame (the whole frame as received); an accepted
        frame's timestamp becomes its stream's last."""
        if len(frame) <= SIGNATURE_BLOCK_BYTES:
            return "bad_signature"
        signed, signature = bytes(frame[:-6]), bytes(frame[-6:])
        expected = hashlib.sha256(self._key + signed).digest()[:6]
        if not hmac.compare_digest(signature, expected):
            return "bad_signature"
        link_id = frame[-SIGNATURE_BLOCK_BYTES]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, system_id, component_id)
        last = self._streams.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_WINDOW < self._local_timestamp():
                return "replayed"
        elif timestamp <= last:
            return "replayed"
        self._streams[stream] = timestamp
        self._newest_timestamp = max(self._newest_timestamp, timestamp)
        return "accepted"

    def _on_signed(self, frame: bytearray, system_id: int, component_id: int) -> bool:
        verdict = self.check(frame, system_id, component_id)
        if verdict == "accepted":
            self.counters["signed_accepted"] += 1
            return True
        self.counters["bad_signatures" if verdict == "bad_signature" else "replays"] += 1
        self._is_signed_refused = True  # pymavlink asks ``_on_unsigned`` next: still refused
        return False

    def _on_unsigned(self, mav: Any, message_id: int) -> bool:
        if self._is_signed_refused:
            self._is_signed_refused = False
            return False
        if self._is_unsigned_accepted:
            self.counters["unsigned_accepted"] += 1
            return True
        self.counters["unsigned_refused"] += 1
        return False
