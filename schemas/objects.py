"""Moving objects: detections (a sensor's view of them) and perception's tracks with their
predicted positions (the behaviour prediction node of claim 1), for decision and trajectory."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from schemas.base import Message, NonNegative, Positive, Stamp, Vector3

ObjectKind = Literal["pedestrian", "vehicle", "cyclist", "animal", "drone", "other"]
"""What a detector classifies an object as (the world file's ``MovingObject.kind``)."""

Intent = Literal["crossing", "moving_along", "stopped", "climbing", "descending"]
"""A track's recognised intent (docs/perception.md, "Moving objects", gives the rule)."""

TrackId = Annotated[int, msgspec.Meta(ge=1, le=2**53)]


class ObjectDetection(Message, frozen=True, kw_only=True):
    """One detected object: its centre in the world frame (m), its class and size (m)."""

    position_m: Vector3
    kind: ObjectKind
    radius_m: Positive


class ObjectDetections(Message, frozen=True, kw_only=True):
    """One scan of the object detector: every object it saw at ``stamp_s`` (some may be
    false, some objects in range missed), positions with 1-sigma ``position_sigma_m`` per axis
    (m), out to ``range_m`` (m) from the vehicle."""

    stamp_s: Stamp
    position_sigma_m: Positive
    range_m: Positive
    detections: Annotated[list[ObjectDetection], msgspec.Meta(max_length=1000)]


class PredictedPosition(Message, frozen=True, kw_only=True):
    """Where a track is expected at ``stamp_s`` (the sensors' clock, as the track's stamp):
    the centre (m) and the radius (m) of a sphere that holds the object with the track's
    ``confidence`` (its size plus the position uncertainty)."""

    stamp_s: Stamp
    position_m: Vector3
    radius_m: Positive


class TrackedObject(Message, frozen=True, kw_only=True):
    """A confirmed track: filtered position (m) and velocity (m/s), their 1-sigma per axis,
    the object's class and size, its intent, and predicted positions over the horizon
    (oldest first, the first at the track's stamp)."""

    track_id: TrackId
    kind: ObjectKind
    position_m: Vector3
    velocity_m_s: Vector3
    position_sigma_m: Vector3
    velocity_sigma_m_s: Vector3
    radius_m: Positive
    intent: Intent
    hits: Annotated[int, msgspec.Meta(ge=0)]
    age_s: NonNegative
    predictions: Annotated[list[PredictedPosition], msgspec.Meta(min_length=1, max_length=100)]


class TrackedObjects(Message, frozen=True, kw_only=True):
    """Every confirmed track at ``stamp_s`` (the sensors' clock); ``confidence``: the share
    of the predicted position's distribution each predicted sphere holds."""

    stamp_s: Stamp
    confidence: Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
    tracks: Annotated[list[TrackedObject], msgspec.Meta(max_length=1000)]
