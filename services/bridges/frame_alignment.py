"""Control's setpoints in the autopilot's frame: the offset between two estimates of one vehicle.

Control closes its loops on perception's estimate and sends its position targets in that
estimate's world frame. The autopilot flies on an estimate of its own (its EKF: its own
receiver's, or the same sensors filtered otherwise), which drifts away from perception's by
tenths of a metre. Sent as they are, the targets would be reached in the autopilot's frame:
the vehicle would stop a drift away from where control wants it, and a landing approach
judged on perception's estimate (within 0.3 m) could wait for ever. So the bridge keeps the
offset autopilot − perception, low-passed over ``time_constant_s`` (both estimates' noise is
white, the drift slow), and adds it to every autonomous position target; a hold (a target
where the autopilot says the vehicle is) is in the autopilot's frame already.

The pairing: each state perception publishes meets the autopilot's latest position, carried
to the state's arrival by the autopilot's velocity (its telemetry is 10 Hz, at 7 m/s 0.1 s is
0.7 m). A pair is not taken when the autopilot's position is older than
``telemetry_age_limit_s``, when perception's state is not valid, or when the offset it gives
is farther than ``offset_limit_m`` from zero (one of the two estimates has failed; the last
good offset is kept and the refusal counted).
"""

from __future__ import annotations

import math

import msgspec

from schemas.base import Positive

Vector = tuple[float, float, float]


class AlignmentSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """``is_enabled``: False sends control's targets unchanged (one estimate drives both, or
    a test of the raw link); the rest as in the module's docstring (s, m)."""

    is_enabled: bool = True
    time_constant_s: Positive = 1.0
    telemetry_age_limit_s: Positive = 0.3
    offset_limit_m: Positive = 5.0


class FrameAlignment:
    """The offset (ENU m) from perception's world frame to the autopilot's; not thread-safe
    (the bridge calls it under its lock)."""

    def __init__(self, settings: AlignmentSettings) -> None:
        self._settings = settings
        self.offset_m: Vector = (0.0, 0.0, 0.0)
        self._observed_s: float | None = None
        self.counters = {
            "alignment_pairs": 0,
            "alignment_stale_telemetry": 0,
            "alignment_offset_too_far": 0,
        }

    def observe(
        self,
        estimate_position_m: Vector,
        autopilot_position_m: Vector,
        autopilot_velocity_m_s: Vector,
        autopilot_age_s: float,
        now_s: float,
    ) -> None:
        """Take one pair: perception's position arrived at ``now_s`` (the bridge's clock, s),
        the autopilot's position and velocity reported ``autopilot_age_s`` (s) before."""
        settings = self._settings
        if not 0.0 <= autopilot_age_s <= settings.telemetry_age_limit_s:
            self.counters["alignment_stale_telemetry"] += 1
            return
        sample = tuple(
            autopilot + velocity * autopilot_age_s - estimate
            for autopilot, velocity, estimate in zip(
                autopilot_position_m, autopilot_velocity_m_s, estimate_position_m, strict=True
            )
        )
        if not all(math.isfinite(axis) for axis in sample) or (
            math.hypot(*sample) > settings.offset_limit_m
        ):
            self.counters["alignment_offset_too_far"] += 1
            return
        self.counters["alignment_pairs"] += 1
        if self._observed_s is None:
            self.offset_m = (sample[0], sample[1], sample[2])
        else:
            elapsed_s = max(0.0, now_s - self._observed_s)
            weight = 1.0 - math.exp(-elapsed_s / settings.time_constant_s)
            self.offset_m = (
                self.offset_m[0] + weight * (sample[0] - self.offset_m[0]),
                self.offset_m[1] + weight * (sample[1] - self.offset_m[1]),
                self.offset_m[2] + weight * (sample[2] - self.offset_m[2]),
            )
        self._observed_s = now_s

    def to_autopilot(self, position_m: Vector) -> Vector:
        """``position_m`` in perception's world frame (ENU m) in the autopilot's."""
        return (
            position_m[0] + self.offset_m[0],
            position_m[1] + self.offset_m[1],
            position_m[2] + self.offset_m[2],
        )
