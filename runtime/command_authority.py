"""Whose commands a receiver obeys: one owner, in sequence, fresh; holds first.

Any process can publish on ``control/ground_command`` or ``rc_gateway/input`` (the router's
ACL comes later), so the receivers decide themselves which commands they execute: the
bridges control's actuation commands, control the RC gateway's ``RcInput`` (the pilot's
sticks and switches; no commander announces itself there, and nothing is a stop, so rules
2 and 6 stay off; docs/rc_gateway.md) and the states it acts on (the vehicle state, the
bridges' ground and flight states and actuator health: rules 1, 3 and 4 only, since their
freshness is control's failsafes' to judge, by the sender's clock with a drift allowance,
``docs/failsafes.md``). One ``CommandAuthority`` guards one topic.
Each command carries ``sender`` (one instance: ``new_sender_id``, drawn at start),
``sequence`` (increasing per sender and topic) and ``stamp_s`` (the sender's clock);
``SequencedPublisher`` is the sending side.
Rules, in this order (the wording is the bridges'; for the RC read "the gateway" for
"control"):

1. Anonymous (``sender`` "") -> dropped as foreign.
2. The commander: control announces its instance id at 10 Hz (``ModeStatus.sender`` on
   ``control/mode``; the bridge calls ``announce``). Once a commander has been announced, a
   command from any other sender is dropped as foreign, even on a topic the commander is
   not using now (control sends no flight setpoints on the ground, and a stranger's must
   not fill the gap). Another id becomes the commander only after the current one has not
   announced itself for ``ownership_timeout_s`` (a restarted control).
3. The owner is the sender of the first command taken. It stays the owner while its
   commands keep being taken at least every ``ownership_timeout_s``; a command from anyone
   else meanwhile is dropped as foreign. After that timeout the next sender to send a
   command becomes the owner: a restarted control draws a new id, and must be able to
   command again without restarting the bridge. The bridge's own command timeout (the stop
   frame) is much shorter, so the vehicle is already stopped when ownership can change.
4. A sequence not above the owner's last one taken -> dropped as out of sequence (a
   replay, or a late copy overtaken on the way).
5. Stale: the command arrived more than ``max_age_s`` later than its stamp says, judged by
   the sender's clock, so the two clocks need not agree: the bridge keeps the least
   ``receive - stamp`` over the owner's commands (the clock offset plus the quickest
   delivery; ``landlib.freshness.StampAge``) and a command's age is its own
   ``receive - stamp`` minus that. Queued commands of a sender that was frozen arrive with
   old stamps and are dropped. This assumes both clocks run at the same rate (both
   monotonic, or both the simulation clock); a sender whose clock runs slower than the
   bridge's ends up stale, which stops the vehicle. ``max_age_s`` None turns the rule off
   (control's states: without a drift allowance a simulator that lost time on a loaded
   machine would have its states dropped for good).
6. Holds win: a move (not a stop) from the owner taken less than ``hold_priority_s`` after
   the owner's last stop is dropped as overridden, so a stop is executed for at least that
   long (one command frame for the VCU) even when a move follows it at once. The move still
   counts for the sequence and keeps the owner. 0 turns the rule off (discrete flight
   commands, whose executor ranks safety commands first itself).

Every drop is counted by kind; the first drop of a kind after ``ownership_timeout_s``
without one starts an episode, which the verdict flags so the service logs it once.
Pure (``log_verdict`` aside): the caller passes the receive time and serialises the calls.
"""

from __future__ import annotations

import math
import secrets
import threading
from dataclasses import dataclass
from typing import Literal, TypeVar

import msgspec

from landlib.freshness import StampAge
from runtime.bus import Publisher
from runtime.logging import EventLogger
from schemas.base import Message, NonNegative, Positive

Outcome = Literal["taken", "foreign", "out_of_sequence", "stale", "overridden"]
DROPS: tuple[Outcome, ...] = ("foreign", "out_of_sequence", "stale", "overridden")


class AuthoritySettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``ownership_timeout_s`` (s): the owner keeps authority while its commands are taken
    at least this often; ``max_age_s`` (s): how much later than its stamp (by the sender's
    clock) a command may arrive (None: not judged here, by a receiver that judges the age of
    what it takes itself); ``hold_priority_s`` (s): how long after a stop the owner's moves
    are dropped (0: never)."""

    ownership_timeout_s: Positive = 1.0
    max_age_s: Positive | None = 0.2
    hold_priority_s: NonNegative = 0.02


@dataclass(frozen=True)
class Verdict:
    """What to do with one command: ``outcome`` "taken" executes it; ``reason`` says why
    not; ``is_episode_start`` asks for one log line; ``is_new_owner`` that it took over."""

    outcome: Outcome
    reason: str = ""
    is_episode_start: bool = False
    is_new_owner: bool = False

    @property
    def is_taken(self) -> bool:
        """True when the bridge executes the command."""
        return self.outcome == "taken"


class CommandAuthority:
    """The owner of one command topic and its sequence, freshness and hold state."""

    def __init__(self, settings: AuthoritySettings, noun: str = "command") -> None:
        """``noun``: what the topic carries, for the drops' reasons ("state")."""
        self._settings = settings
        self._noun = noun
        self.owner: str | None = None
        self.commander: str | None = None
        self._last_announced_s = -math.inf
        self._last_sequence = 0
        self._last_taken_s = -math.inf
        self._age = StampAge(drift_allowance=0.0)
        self._last_stop_s = -math.inf
        self._last_drop_s: dict[Outcome, float] = dict.fromkeys(DROPS, -math.inf)
        self._counters = {f"commands_{outcome}": 0 for outcome in DROPS} | {"owner_changes": 0}

    @property
    def counters(self) -> dict[str, int]:
        """``commands_foreign``, ``commands_out_of_sequence``, ``commands_stale``,
        ``commands_overridden`` (drops) and ``owner_changes``."""
        return dict(self._counters)

    def announce(self, sender: str, now_s: float) -> None:
        """Control's announcement of its instance id ``sender`` at ``now_s`` (s, the bridge's
        clock); an anonymous one is ignored."""
        if not sender:
            return
        if sender != self.commander:
            if now_s - self._last_announced_s <= self._settings.ownership_timeout_s:
                return  # the current commander is alive: a second claimant is not taken
            self.commander = sender
        self._last_announced_s = now_s

    def admit(
        self, sender: str, sequence: int, stamp_s: float, is_stop: bool, now_s: float
    ) -> Verdict:
        """Judge a command received at ``now_s`` (s, the bridge's clock); ``stamp_s`` (s) is
        on the sender's clock; ``is_stop``: it commands a standstill or hold."""
        settings = self._settings
        is_new_owner = False
        if not sender:
            return self._drop("foreign", f"anonymous {self._noun} (no sender)", now_s)
        if self.commander is not None and sender != self.commander:
            return self._drop(
                "foreign", f"from {sender!r}, but control announced {self.commander!r}", now_s
            )
        if sender != self.owner:
            idle_s = now_s - self._last_taken_s
            if self.owner is not None and idle_s <= settings.ownership_timeout_s:
                return self._drop(
                    "foreign", f"from {sender!r}, but {self.owner!r} owns the {self._noun}s", now_s
                )
            self.owner = sender
            self._last_sequence = 0
            self._age = StampAge(drift_allowance=0.0)
            self._last_stop_s = -math.inf
            self._counters["owner_changes"] += 1
            is_new_owner = True
        if sequence <= self._last_sequence:
            return self._drop(
                "out_of_sequence",
                f"sequence {sequence} from {sender!r} after {self._last_sequence}",
                now_s,
            )
        age_s = self._age.age_s(stamp_s, now_s)
        if settings.max_age_s is not None and age_s > settings.max_age_s:
            return self._drop(
                "stale", f"from {sender!r} {age_s:.3f} s late (sequence {sequence})", now_s
            )
        self._age.observe(stamp_s, now_s)
        self._last_sequence = sequence
        self._last_taken_s = now_s
        if not is_stop and now_s - self._last_stop_s < settings.hold_priority_s:
            return self._drop("overridden", f"a move from {sender!r} right after its hold", now_s)
        if is_stop:
            self._last_stop_s = now_s
        return Verdict("taken", is_new_owner=is_new_owner)

    def _drop(self, outcome: Outcome, reason: str, now_s: float) -> Verdict:
        self._counters[f"commands_{outcome}"] += 1
        is_episode_start = now_s - self._last_drop_s[outcome] > self._settings.ownership_timeout_s
        self._last_drop_s[outcome] = now_s
        return Verdict(outcome, reason, is_episode_start)


def log_verdict(log: EventLogger, verdict: Verdict, sender: str, what: str) -> None:
    """Log a new owner of ``what`` (the command kind), and the first drop of an episode; the
    rest are only counted."""
    if verdict.is_new_owner:
        log.info(f"{what} owner", sender=sender)
    if verdict.is_episode_start:
        log.warning(f"{what}s dropped: {verdict.outcome}", detail=verdict.reason)


def new_sender_id(service: str) -> str:
    """A new instance id for ``service``'s commands and states: its name and 16 random hex
    digits, drawn at each start (a restarted service is a new sender)."""
    return f"{service}-{secrets.token_hex(8)}"


Sequenced = TypeVar("Sequenced", bound=Message)


class SequencedPublisher:
    """Publishes one sender's messages on one topic, each with ``sender`` and the next
    ``sequence`` (from 1): what a receiver's ``CommandAuthority`` judges. Thread-safe."""

    def __init__(self, publisher: Publisher, sender: str) -> None:
        self._publisher = publisher
        self.sender = sender
        self._sequence = 0
        self._lock = threading.Lock()

    def put(self, message: Sequenced) -> Sequenced:
        """Publish ``message`` (a struct with ``sender`` and ``sequence`` fields) as the next
        of the sequence; returns what was published."""
        with self._lock:
            self._sequence += 1
            sequenced = msgspec.structs.replace(
                message, sender=self.sender, sequence=self._sequence
            )
            self._publisher.put(sequenced)
        return sequenced
