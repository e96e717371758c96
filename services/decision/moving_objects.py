"""Perception's predicted tracks as decision uses them: on its own clock, against its commit.

Tracks are stamped on the sensors' clock (the simulator's); motion indices and commits on
decision's. ``restamped`` moves a track message's predictions onto decision's clock by the
offset seen when it arrived (transport latency neglected: milliseconds against predictions
0.25 s apart). ``conflict`` says whether a committed trajectory enters a predicted volume
within the predictions' horizon: decision then re-plans the task (docs/trajectory.md).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from schemas.objects import TrackedObject, TrackedObjects
from schemas.planning import Trajectory


def restamped(message: TrackedObjects, received_s: float) -> list[TrackedObject]:
    """``message``'s tracks with their predictions on the clock that read ``received_s``
    (s) when it arrived; predictions before ``received_s`` are kept (trajectory clamps)."""
    offset = received_s - message.stamp_s
    return [
        msgspec.structs.replace(
            track,
            predictions=[
                msgspec.structs.replace(item, stamp_s=max(0.0, item.stamp_s + offset))
                for item in track.predictions
            ],
        )
        for track in message.tracks
    ]


def conflict(
    trajectory: Trajectory, tracks: list[TrackedObject], now_s: float, body_radius_m: float
) -> str | None:
    """The first predicted sphere from ``now_s`` (s) on that the vehicle's bounding sphere
    (``body_radius_m``) on ``trajectory`` touches, as a sentence; None when clear.

    Checked at the predictions' stamps only, inside the trajectory's span: past the horizon
    (or the trajectory's end) nothing is predicted yet.
    """
    samples = trajectory.samples
    times = np.array([sample.t_s for sample in samples]) + trajectory.stamp_s
    positions = np.array([sample.position_m for sample in samples])
    for track in tracks:
        for item in track.predictions:
            if item.stamp_s < now_s or not times[0] <= item.stamp_s <= times[-1]:
                continue
            where = [np.interp(item.stamp_s, times, positions[:, axis]) for axis in range(3)]
            distance = math.dist(where, item.position_m)
            if distance < item.radius_m + body_radius_m:
                return (
                    f"{track.kind} {track.track_id} ({track.intent}) predicted "
                    f"{distance:.1f} m from the trajectory at t+{item.stamp_s - now_s:.1f} s"
                )
    return None
