"""The RC channel mapping and its config: calibration, dead band, expo, ranges, failsafe."""

from __future__ import annotations

import pytest

from landlib.rc_channels import pulse_of
from runtime.config import ConfigError, build_config
from services.rc_gateway.config import RcGatewayConfig
from services.rc_gateway.frames import RcFrame
from services.rc_gateway.mapping import (
    AxisChannel,
    BadFrame,
    ChannelMapping,
    check_failsafe_values,
    map_frame,
    normalise,
)

MAPPING = ChannelMapping()


def frame(*overrides: tuple[int, int | None], count: int = 18) -> RcFrame:
    """All channels at 1500 µs except ``(channel, pulse)`` overrides; switches low."""
    pulses: list[int | None] = [1500] * count
    for channel in (5, 6, 7)[: max(0, count - 4)]:
        pulses[channel - 1] = 1000
    for channel, pulse in overrides:
        pulses[channel - 1] = pulse
    return RcFrame(channels_us=tuple(pulses), source="sbus")


def test_calibration_maps_min_centre_max_to_minus_one_zero_one() -> None:
    axis = AxisChannel(channel=1, min_us=1100, center_us=1520, max_us=1900)
    assert [normalise(pulse, axis) for pulse in (1100, 1310, 1520, 1710, 1900)] == [
        -1.0,
        -0.5,
        0.0,
        0.5,
        1.0,
    ]
    assert normalise(2000, axis) == 1.0 and normalise(1000, axis) == -1.0  # margin clips


def test_reversed_dead_band_and_expo() -> None:
    reversed_axis = AxisChannel(channel=1, is_reversed=True)
    assert normalise(1750, reversed_axis) == -0.5
    banded = AxisChannel(channel=1, dead_band=0.1)
    assert normalise(1550, banded) == 0.0  # exactly at the band's edge
    assert normalise(1750, banded) == pytest.approx((0.5 - 0.1) / 0.9)
    assert normalise(2000, banded) == 1.0 and normalise(1000, banded) == -1.0
    curved = AxisChannel(channel=1, expo=0.5)
    assert normalise(1750, curved) == pytest.approx(0.5 * 0.5 + 0.5 * 0.125)
    assert normalise(1250, curved) == pytest.approx(-0.3125)
    assert normalise(2000, curved) == 1.0


def test_pulse_of_inverts_the_calibration() -> None:
    axis = AxisChannel(channel=2, min_us=1100, center_us=1520, max_us=1900, is_reversed=True)
    for value in (-1.0, -0.5, 0.0, 0.25, 1.0):
        assert normalise(pulse_of(value, axis), axis) == pytest.approx(value, abs=0.003)


def test_default_mapping_one_remote_for_ground_and_air() -> None:
    # Channel 3 above centre: throttle on the ground and climb in the air; channel 1 is
    # steering and roll; switches 5 (manual), 6 (air), 7 (kill) high.
    sticks = map_frame(
        frame((1, 1250), (2, 1600), (3, 1750), (4, 2000), (5, 2000), (6, 2000), (7, 2000)),
        MAPPING,
    )
    assert (sticks.steering, sticks.roll, sticks.pitch, sticks.yaw) == (-0.5, -0.5, 0.2, 1.0)
    assert (sticks.throttle, sticks.brake, sticks.climb) == (0.5, 0.0, 0.5)
    assert (sticks.mode_switch, sticks.flight_switch, sticks.is_kill) == ("manual", "air", True)
    braking = map_frame(frame((3, 1200)), MAPPING)
    assert (braking.throttle, braking.brake, braking.climb) == (0.0, pytest.approx(0.6), -0.6)
    assert (braking.mode_switch, braking.flight_switch, braking.is_kill) == (
        "auto",
        "ground",
        False,
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (((1, 2051),), "steering: channel 1 at 2051 µs, outside 1000..2000 µs ± 50"),
        (((2, 949),), "pitch: channel 2 at 949 µs"),
        (((5, 2150),), "mode switch: channel 5 at 2150 µs, outside 900..2100 µs"),
        (((4, None),), "yaw: channel 4 not in the frame"),
    ],
)
def test_a_channel_outside_its_range_is_a_bad_frame(
    overrides: tuple[tuple[int, int | None], ...], message: str
) -> None:
    with pytest.raises(BadFrame, match=message):
        map_frame(frame(*overrides), MAPPING)


def test_edges_of_range_plus_margin_are_accepted() -> None:
    assert map_frame(frame((1, 2050)), MAPPING).steering == 1.0
    assert map_frame(frame((1, 950)), MAPPING).steering == -1.0


def test_a_short_frame_without_a_mapped_channel_is_bad() -> None:
    with pytest.raises(BadFrame, match="kill: channel 7 not in the frame"):
        map_frame(frame(count=6), MAPPING)


def test_failsafe_value_is_throttle_below_its_threshold() -> None:
    assert check_failsafe_values(frame((3, 974)), MAPPING)
    assert not check_failsafe_values(frame((3, 975)), MAPPING)
    no_rule = ChannelMapping(failsafe_channel=None)
    assert not check_failsafe_values(frame((3, 900)), no_rule)


def test_config_from_toml_document_and_its_errors() -> None:
    config = build_config(
        RcGatewayConfig,
        {
            "input": "ground_stream",
            "mapping": {
                "steering": {"channel": 2, "is_reversed": True, "dead_band": 0.05},
                "kill": None,
            },
        },
    )
    assert config.mapping.steering == AxisChannel(channel=2, is_reversed=True, dead_band=0.05)
    assert config.mapping.kill is None and config.mapping.throttle.channel == 3
    with pytest.raises(ConfigError, match="deadband"):
        build_config(RcGatewayConfig, {"mapping": {"steering": {"channel": 1, "deadband": 0.1}}})
    with pytest.raises(ConfigError, match="min_us <= center_us < max_us"):
        build_config(
            RcGatewayConfig, {"mapping": {"yaw": {"channel": 4, "min_us": 1600, "max_us": 1400}}}
        )
    with pytest.raises(ConfigError, match=r"mapping.roll.channel"):
        build_config(RcGatewayConfig, {"mapping": {"roll": {"channel": 21}}})
    with pytest.raises(ConfigError, match="input"):
        build_config(RcGatewayConfig, {"input": "bluetooth"})


def test_the_simulator_serves_only_sbus() -> None:
    assert build_config(RcGatewayConfig, {"from_simulator": True}).from_simulator
    with pytest.raises(ConfigError, match="from_simulator needs input 'sbus'.*not 'mavlink'"):
        build_config(RcGatewayConfig, {"from_simulator": True, "input": "mavlink"})
