"""The pilot's sticks as RC_CHANNELS_OVERRIDE (exact pulses), and the FCS bridge flying them:
pilot mode on the first sticks (not a takeover), release when stale, BRAKE on hold, kill."""

from __future__ import annotations

import threading

import pytest

from landlib.mavlink_dialect import COPTER_MODE_NUMBERS, FORCE_ARM_MAGIC
from schemas.vehicle import FlightSticks
from services.bridges.fcs_bridge import FcsBridge, FcsBridgeSettings
from services.bridges.mavlink_link import COMMAND_ARM_DISARM, COMMAND_SET_MODE, CommandAck
from services.bridges.rc_override import IGNORE, override_channels, release_channels
from tests.conftest import wait_until
from tests.unit.test_bridges_fcs import FakeLink, _commanding_bridge, _heartbeat


def test_centred_sticks_are_1500_on_channels_1_to_4_and_the_rest_ignored() -> None:
    assert override_channels(0.0, 0.0, 0.0, 0.0) == (1500, 1500, 1500, 1500) + (IGNORE,) * 14


@pytest.mark.parametrize(
    ("sticks", "pulses"),
    [
        # roll right is high; pitch forward is LOW (ArduPilot's pitch channel rises when the
        # stick is pulled back); climb up is high (centre holds altitude); yaw right is high.
        ((1.0, 0.0, 0.0, 0.0), (2000, 1500, 1500, 1500)),
        ((-1.0, 0.0, 0.0, 0.0), (1000, 1500, 1500, 1500)),
        ((0.0, 1.0, 0.0, 0.0), (1500, 1000, 1500, 1500)),
        ((0.0, -1.0, 0.0, 0.0), (1500, 2000, 1500, 1500)),
        ((0.0, 0.0, 1.0, 0.0), (1500, 1500, 1500, 2000)),
        ((0.0, 0.0, 0.0, 1.0), (1500, 1500, 2000, 1500)),
        ((0.0, 0.0, 0.0, -0.5), (1500, 1500, 1250, 1500)),
        ((0.5, 0.25, -0.3, 0.1), (1750, 1375, 1550, 1350)),
        # Half a microsecond rounds away from zero, on both sides.
        ((0.001, -0.001, 0.003, -0.003), (1501, 1501, 1498, 1502)),
    ],
)
def test_sticks_map_to_exact_pulses(
    sticks: tuple[float, float, float, float], pulses: tuple[int, ...]
) -> None:
    roll, pitch, yaw, climb = sticks
    assert override_channels(roll, pitch, yaw, climb)[:4] == pulses


def test_out_of_range_sticks_are_refused() -> None:
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        override_channels(1.01, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        override_channels(0.0, float("nan"), 0.0, 0.0)


def test_release_hands_channels_1_to_4_back_and_ignores_the_rest() -> None:
    assert release_channels() == (0, 0, 0, 0) + (IGNORE,) * 14


class OverrideLink(FakeLink):
    def __init__(self) -> None:
        super().__init__()
        self.overrides: list[tuple[int, ...]] = []

    def send_rc_override(self, channels_us: tuple[int, ...]) -> bool:
        self.overrides.append(channels_us)
        return True


def _flying_bridge() -> tuple[FcsBridge, OverrideLink]:
    link = OverrideLink()
    bridge = FcsBridge(link, FcsBridgeSettings(command_timeout_s=0.05, command_attempts=2))
    bridge.handle(_heartbeat("GUIDED"), 0.0)
    return bridge, link


def test_the_first_sticks_go_out_at_once_and_switch_to_loiter_without_a_takeover() -> None:
    bridge, link = _flying_bridge()
    assert bridge.fly_sticks(FlightSticks(stamp_s=1.0, roll=0.5), 1.0)
    assert link.overrides == [override_channels(0.5, 0.0, 0.0, 0.0)]
    assert link.commands == [(COMMAND_SET_MODE, (1, COPTER_MODE_NUMBERS["LOITER"]))]
    # Asked again only after the command timeout while the heartbeat does not show it.
    bridge.fly_sticks(FlightSticks(stamp_s=1.02), 1.02)
    assert len(link.commands) == 1
    bridge.fly_sticks(FlightSticks(stamp_s=1.06), 1.06)
    assert len(link.commands) == 2
    bridge.handle(_heartbeat("LOITER"), 1.07)
    assert not bridge.is_manual_takeover and bridge.flight_state(1.07).flight_mode == "LOITER"
    bridge.fly_sticks(FlightSticks(stamp_s=1.2), 1.2)
    assert len(link.commands) == 2 and len(link.overrides) == 4


def test_alt_hold_is_the_configured_pilot_mode() -> None:
    link = OverrideLink()
    bridge = FcsBridge(link, FcsBridgeSettings(pilot_mode="ALT_HOLD"))
    bridge.handle(_heartbeat("GUIDED"), 0.0)
    bridge.fly_sticks(FlightSticks(stamp_s=1.0), 1.0)
    assert link.commands == [(COMMAND_SET_MODE, (1, COPTER_MODE_NUMBERS["ALT_HOLD"]))]


def test_stale_sticks_release_the_override_once() -> None:
    bridge, link = _flying_bridge()
    bridge.fly_sticks(FlightSticks(stamp_s=1.0, climb=0.4), 1.0)
    bridge.tick(1.29)  # within the 0.3 s timeout
    assert link.overrides[-1] != release_channels()
    bridge.tick(1.31)
    assert link.overrides[-1] == release_channels()
    bridge.tick(1.5)
    assert link.overrides.count(release_channels()) == 1 and not bridge.is_piloting


def test_sticks_are_refused_while_a_pilot_flies_the_flight_controller_directly() -> None:
    bridge, link = _commanding_bridge()
    bridge.handle(_heartbeat("STABILIZE"), 1.0)  # the pilot's own mode switch
    assert bridge.is_manual_takeover
    override_link = OverrideLink()
    bridge._link = override_link  # type: ignore[assignment]
    assert not bridge.fly_sticks(FlightSticks(stamp_s=1.0), 1.0)
    assert override_link.overrides == []


def _answer(bridge: FcsBridge, link: FakeLink, command: int, then: object = None) -> None:
    wait_until(lambda: any(c[0] == command for c in link.commands), 2.0, f"command {command}")
    bridge.handle(CommandAck(command, "ACCEPTED"), 0.0)
    if then is not None:
        bridge.handle(then, 0.0)  # type: ignore[arg-type]


def test_hold_while_flying_sticks_releases_them_and_brakes() -> None:
    bridge, link = _flying_bridge()
    bridge.fly_sticks(FlightSticks(stamp_s=1.0, pitch=1.0), 1.0)
    bridge.handle(_heartbeat("LOITER"), 1.0)
    link.commands.clear()
    result: list[bool] = []
    worker = threading.Thread(target=lambda: result.append(bridge.hold(1.1)))
    worker.start()
    _answer(bridge, link, COMMAND_SET_MODE, _heartbeat("BRAKE"))
    worker.join(3.0)
    assert result == [True]
    assert link.overrides[-1] == release_channels()
    assert link.commands[0] == (COMMAND_SET_MODE, (1, COPTER_MODE_NUMBERS["BRAKE"]))
    assert not bridge.is_manual_takeover and bridge.last_command_detail == "hold: BRAKE on"


def test_kill_releases_the_sticks_and_force_disarms() -> None:
    bridge, link = _flying_bridge()
    bridge.fly_sticks(FlightSticks(stamp_s=1.0), 1.0)
    link.commands.clear()
    result: list[bool] = []
    worker = threading.Thread(target=lambda: result.append(bridge.kill()))
    worker.start()
    _answer(bridge, link, COMMAND_ARM_DISARM, _heartbeat("LOITER", is_armed=False))
    worker.join(3.0)
    assert result == [True]
    assert link.commands == [(COMMAND_ARM_DISARM, (0.0, float(FORCE_ARM_MAGIC)))]
    assert FORCE_ARM_MAGIC == 21196
    assert link.overrides[-1] == release_channels()


def test_a_refused_pilot_mode_is_reported_and_asked_again() -> None:
    bridge, link = _flying_bridge()
    bridge.fly_sticks(FlightSticks(stamp_s=1.0), 1.0)
    bridge.handle(CommandAck(COMMAND_SET_MODE, "DENIED"), 1.01)
    bridge.fly_sticks(FlightSticks(stamp_s=1.02), 1.02)
    assert bridge.last_event == ""  # not asked again yet
    bridge.fly_sticks(FlightSticks(stamp_s=1.06), 1.06)
    assert bridge.last_event == "pilot mode LOITER refused (DENIED): the sticks fly in GUIDED"
    assert [c[0] for c in link.commands] == [COMMAND_SET_MODE, COMMAND_SET_MODE]
    assert len(link.overrides) == 3
