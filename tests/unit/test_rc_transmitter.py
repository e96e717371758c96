"""The virtual transmitter: scripts, the pulses of a step, its frames as the gateway sees them."""

from __future__ import annotations

import os
import threading
import time
import tty

import pytest

from landlib.sbus import SbusPtySender, SbusStreamDecoder, sbus_frame_for
from runtime.config import ConfigError, build_config
from services.rc_gateway.frames import frame_from_sbus
from services.rc_gateway.mapping import ChannelMapping, map_frame
from services.rc_gateway.mavlink_input import MavlinkRcLink
from services.rc_gateway.transmitter import (
    MavlinkRcSender,
    StickStep,
    TransmitterScript,
    channels_for,
    play,
)
from tests.conftest import wait_until

MAPPING = ChannelMapping()


def test_step_pulses_on_the_default_mapping() -> None:
    step = StickStep(at_s=0.0, steering=-1.0, pitch=0.5, brake=0.5, mode="manual", is_kill=True)
    assert channels_for(step, MAPPING) == [1000, 1750, 1250, 1500, 2000, 1000, 2000] + [1500] * 11


def test_two_functions_on_one_channel_in_one_step_are_refused() -> None:
    with pytest.raises(ValueError, match="climb and throttle share channel 3"):
        channels_for(StickStep(at_s=0.0, throttle=0.5, climb=0.5), MAPPING)


def test_sbus_frames_of_a_step_map_back_to_its_sticks() -> None:
    step = StickStep(at_s=0.0, steering=0.25, climb=-0.75, yaw=1.0, mode="manual", flight="air")
    decoder = SbusStreamDecoder()
    (frame,) = decoder.feed(sbus_frame_for(channels_for(step, MAPPING), is_failsafe=False))
    sticks = map_frame(frame_from_sbus(frame), MAPPING)
    assert (sticks.steering, sticks.climb, sticks.yaw) == (0.25, -0.75, 1.0)
    assert (sticks.mode_switch, sticks.flight_switch, sticks.is_kill) == ("manual", "air", False)


def test_script_from_toml_document_and_its_errors() -> None:
    script = build_config(
        TransmitterScript,
        {"steps": [{"at_s": 0.0, "steering": 0.5}, {"at_s": 1.0, "is_silent": True}]},
    )
    assert script.step_at(0.5) == StickStep(at_s=0.0, steering=0.5)
    assert script.step_at(1.0) == StickStep(at_s=1.0, is_silent=True)
    with pytest.raises(ConfigError, match="increasing at_s"):
        build_config(TransmitterScript, {"steps": [{"at_s": 1.0}, {"at_s": 0.5}]})
    with pytest.raises(ConfigError, match="steer"):
        build_config(TransmitterScript, {"steps": [{"at_s": 0.0, "steer": 0.5}]})
    with pytest.raises(ConfigError, match="steering"):
        build_config(TransmitterScript, {"steps": [{"at_s": 0.0, "steering": 1.5}]})


def test_play_sends_each_step_and_nothing_while_silent() -> None:
    script = TransmitterScript(
        steps=[
            StickStep(at_s=0.0, steering=0.5),
            StickStep(at_s=0.1, is_silent=True),
            StickStep(at_s=0.2, steering=-0.5, is_failsafe=True),
        ],
        period_s=0.01,
    )
    sent: list[tuple[float, int, bool]] = []
    start_s = time.monotonic()

    def send(pulses: list[int], is_failsafe: bool) -> None:
        sent.append((time.monotonic() - start_s, pulses[0], is_failsafe))

    play(script, MAPPING, send, threading.Event(), 0.1)
    first = [elapsed for elapsed, pulse, _ in sent if pulse == 1750]
    last = [(elapsed, failsafe) for elapsed, pulse, failsafe in sent if pulse == 1250]
    assert first and last and all(failsafe for _, failsafe in last)
    assert max(first) < 0.1 + 0.005 and min(elapsed for elapsed, _ in last) >= 0.2
    assert [pulse for _, pulse, _ in sent] == [1750] * len(first) + [1250] * len(last)


def test_pty_writer_drops_rather_than_blocks_when_nobody_reads() -> None:
    master, follower = os.openpty()
    tty.setraw(follower)  # as the transmitter's pty: no line discipline to discard input
    try:
        sender = SbusPtySender(master, follower)
        for _ in range(2000):  # 50 kB: far beyond a pty's buffer
            sender.send([1500] * 18, is_failsafe=False)
        assert sender.dropped > 0
    finally:
        sender.close()


def test_landair_rc_errors_name_the_problem(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from landair.cli import main

    script = tmp_path / "script.toml"
    script.write_text("[[steps]]\nat_s = 0.0\nsteering = 1.0\n")
    assert main(["rc", "--script", str(script), "--udp", "nohost"]) == 2
    assert capsys.readouterr().out == "rc: --udp 'nohost' is not HOST:PORT\n"
    assert main(["rc", "--script", str(tmp_path / "missing.toml"), "--udp", "127.0.0.1:9"]) == 2
    assert "missing.toml does not exist" in capsys.readouterr().out
    assert main(["rc", "--script", str(script), "--sbus-port", str(tmp_path / "tty")]) == 2
    assert "No such file or directory" in capsys.readouterr().out
    assert main(["rc", "--script", str(script), "--udp", "127.0.0.1:9"]) == 0


def test_mavlink_sender_reaches_the_gateways_link_as_the_ground_station() -> None:
    link = MavlinkRcLink("udpin:127.0.0.1:0", ground_system_id=255, system_id=1)
    sender = MavlinkRcSender(f"udpout:127.0.0.1:{link.bound_port}")
    pulses = channels_for(StickStep(at_s=0.0, steering=0.5, mode="manual"), MAPPING)
    try:

        def received() -> object:
            sender.send(pulses, is_failsafe=False)
            return link.receive(0.05)

        frame = wait_until(received, 5.0, "RC_CHANNELS_OVERRIDE from the sender")
        sticks = map_frame(frame, MAPPING)  # type: ignore[arg-type]
        assert (sticks.steering, sticks.mode_switch) == (0.5, "manual")
    finally:
        sender.close()
        link.close()
