"""The simulated forward camera's picture (the image link of issue 14), pure.

A pinhole camera, levelled, ``mount_height_m`` above the vehicle's position, looks along its
heading. Every pixel's ray is cast at once (numpy) against the ground plane, the world's
boxes and cylinders: the nearest hit colours the pixel, with flat shading by face (roofs
brightest, sun from the south-west), so that walls at right angles read apart. The ground
is grass, water where the world has a no-drive area (the river), grey outside the world;
rays that hit nothing are sky. No textures, no shadows, no occlusion tricks: a picture for
the operator, not a sensor model (perception's camera is ``vision.py``'s detections).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np
from PIL import Image

from schemas.world import Box, Cylinder, Shape, World

SKY_RGB = (135, 190, 235)
GRASS_RGB = (110, 160, 80)
WATER_RGB = (40, 110, 190)
OUTSIDE_RGB = (120, 120, 120)
"""Ground beyond the world's edge."""
BUILDING_RGB = (170, 150, 130)
SHADE_BY_FACE = {"top": 1.0, "+x": 0.85, "-x": 0.55, "+y": 0.7, "-y": 0.9}
"""Brightness of a box's face by its outward normal (the sun high in the south-west)."""
NEAR_M = 1e-3
"""Hits closer than this to the camera are ignored (the camera inside a face)."""


class CameraViewSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The forward camera's picture on ``sim/camera_image``: ``rate_hz`` (real time: the
    picture is for people), size (pixels), horizontal field of view (rad), how high above the
    vehicle's position it sits (m), and the encoding (JPEG at ``jpeg_quality``, or PNG).
    ``is_culled``: cast each obstacle only where it can show and unless nearer ones hide it
    (False casts every obstacle over the whole picture: the same picture, slower; the
    reference of the tests and the baseline of ``bench/camera.py``)."""

    is_enabled: bool = True
    rate_hz: Annotated[float, msgspec.Meta(ge=2.0, le=30.0)] = 4.0
    width_px: Annotated[int, msgspec.Meta(ge=16, le=1280)] = 320
    height_px: Annotated[int, msgspec.Meta(ge=12, le=960)] = 240
    field_of_view_rad: Annotated[float, msgspec.Meta(gt=0.1, lt=3.0)] = 1.5708
    mount_height_m: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.5
    encoding: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: Annotated[int, msgspec.Meta(ge=10, le=95)] = 80
    is_culled: bool = True


Rays = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A levelled camera's rays, not normalised, as components broadcasting to ``height x
width``: east and north by column (``1 x width``), up by row (``height x 1``); a ray's
length along the heading is 1, so distances along rays are metres ahead."""


def ray_directions(settings: CameraViewSettings, yaw_rad: float) -> Rays:
    """The rays of a levelled camera heading ``yaw_rad`` (ENU, from east): row 0 is the top
    of the picture, column 0 its left."""
    width, height = settings.width_px, settings.height_px
    focal_px = (width / 2.0) / math.tan(settings.field_of_view_rad / 2.0)
    # Pixel centres, right and up from the optical axis.
    right = (np.arange(width) + 0.5 - width / 2.0) / focal_px
    up = (height / 2.0 - np.arange(height) - 0.5) / focal_px
    cosine, sine = math.cos(yaw_rad), math.sin(yaw_rad)
    # Forward (cos, sin, 0) plus right times (sin, -cos, 0) plus up times (0, 0, 1).
    return (
        (cosine + right * sine)[None, :],
        (sine - right * cosine)[None, :],
        up[:, None],
    )


def _slab(
    origin: float, direction: np.ndarray, low: float, high: float
) -> tuple[np.ndarray, np.ndarray]:
    """Where (ray units) rays from ``origin`` along ``direction`` enter and leave the slab
    ``low``..``high`` of one axis; a ray parallel to it is inside for ever or never."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_low = (low - origin) / direction
        t_high = (high - origin) / direction
    parallel = direction == 0.0
    inside = low <= origin <= high
    enter = np.where(parallel, -np.inf if inside else np.inf, np.fmin(t_low, t_high))
    leave = np.where(parallel, np.inf if inside else -np.inf, np.fmax(t_low, t_high))
    return enter, leave


def _box_hit(origin: np.ndarray, rays: Rays, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray (inf: a miss) to ``box`` and the shade of the face it enters
    by (the slab method: the face of the axis entered last)."""
    enter, leave, shade = None, None, None
    faces = (("-x", "+x"), ("-y", "+y"), ("bottom", "top"))
    for axis, (going_plus, going_minus) in enumerate(faces):
        axis_enter, axis_leave = _slab(origin[axis], rays[axis], box.min_m[axis], box.max_m[axis])
        # A ray going +x enters by the -x face (the west wall), and so on.
        axis_shade = np.where(
            rays[axis] > 0.0,
            SHADE_BY_FACE.get(going_plus, BOTTOM_SHADE),
            SHADE_BY_FACE.get(going_minus, BOTTOM_SHADE),
        )
        if enter is None or leave is None or shade is None:
            enter, leave, shade = axis_enter, axis_leave, axis_shade
            continue
        later = axis_enter > enter
        shade = np.where(later, axis_shade, shade)
        enter = np.where(later, axis_enter, enter)
        leave = np.fmin(leave, axis_leave)
    assert enter is not None and leave is not None and shade is not None
    hit = (enter <= leave) & (enter > NEAR_M)
    return np.where(hit, enter, np.inf), shade


BOTTOM_SHADE = 0.3
"""A box's underside (seen only from below its floor, which the ground hides)."""


def _cylinder_hit(
    origin: np.ndarray, rays: Rays, cylinder: Cylinder
) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray (inf: a miss) to ``cylinder`` and the shade of the hit (its
    wall by the normal's direction, between the ``-x`` and ``+y`` faces' values; its roof
    ``top``)."""
    dx, dy, dz = rays
    radius, height = cylinder.radius_m, cylinder.height_m
    ox, oy = origin[0] - cylinder.center_m[0], origin[1] - cylinder.center_m[1]
    a = dx * dx + dy * dy
    b = 2.0 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - radius * radius
    discriminant = b * b - 4.0 * a * c
    t_wall = (-b - np.sqrt(np.maximum(discriminant, 0.0))) / (2.0 * a)
    z_wall = origin[2] + t_wall * dz
    wall = (discriminant >= 0.0) & (t_wall > NEAR_M) & (z_wall >= 0.0) & (z_wall <= height)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_roof = np.where(dz < 0.0, (height - origin[2]) / dz, np.inf)
        roof_x, roof_y = ox + t_roof * dx, oy + t_roof * dy
    roof = (t_roof > NEAR_M) & np.isfinite(t_roof) & (
        roof_x * roof_x + roof_y * roof_y <= radius * radius
    )
    t = np.where(wall, t_wall, np.inf)
    t = np.where(roof & (t_roof < t), t_roof, t)
    normal_x, normal_y = (ox + t_wall * dx) / radius, (oy + t_wall * dy) / radius
    wall_shade = np.clip(0.75 + 0.15 * normal_y - 0.15 * normal_x, 0.4, 1.0)
    shade = np.where(roof & (t == t_roof), SHADE_BY_FACE["top"], wall_shade)
    return t, shade


@dataclass(frozen=True)
class _View:
    """Where an obstacle can appear in the picture: ``window`` (rows, columns) and the
    distance ahead (m along the heading, the rays' unit) of its nearest corner."""

    shape: Shape
    window: tuple[slice, slice]
    nearest_ahead_m: float


def _view_of(
    shape: Shape, origin: np.ndarray, settings: CameraViewSettings, yaw_rad: float
) -> _View | None:
    """Where ``shape`` can appear (None: nowhere): the rectangle around its bounding box's
    corners as the camera sees them (a cylinder's bounding square), the whole picture when
    the box reaches behind the camera. In a city most buildings are behind the camera,
    beside its view, small in it or hidden by nearer ones, and each cast costs the pixels it
    covers: this keeps the render near the open world's time."""
    if isinstance(shape, Box):
        (west, south, bottom), (east, north, top) = shape.min_m, shape.max_m
    else:
        (cx, cy), radius = shape.center_m, shape.radius_m
        west, south, east, north = cx - radius, cy - radius, cx + radius, cy + radius
        bottom, top = 0.0, shape.height_m
    corners_x = np.array([west, east, east, west]) - origin[0]
    corners_y = np.array([south, south, north, north]) - origin[1]
    cosine, sine = math.cos(yaw_rad), math.sin(yaw_rad)
    ahead = corners_x * cosine + corners_y * sine
    right = corners_x * sine - corners_y * cosine
    width = settings.width_px
    height = settings.height_px
    if np.all(ahead <= NEAR_M):
        return None
    if np.any(ahead <= NEAR_M):
        return _View(shape, (slice(0, height), slice(0, width)), 0.0)
    focal_px = (width / 2.0) / math.tan(settings.field_of_view_rad / 2.0)
    columns = right / ahead * focal_px + width / 2.0
    # Rows count down from the top: a corner's row is half the height less its rise.
    rises = np.concatenate([(bottom - origin[2]) / ahead, (top - origin[2]) / ahead]) * focal_px
    rows = height / 2.0 - rises
    column_range = _pixels(float(columns.min()), float(columns.max()), width)
    row_range = _pixels(float(rows.min()), float(rows.max()), height)
    if column_range is None or row_range is None:
        return None
    return _View(shape, (row_range, column_range), float(ahead.min()))


def _pixels(low: float, high: float, count: int) -> slice | None:
    """The pixels (of ``count``) whose centres may fall in ``low``..``high`` (pixel units
    from the picture's edge), one pixel of margin each side; None when none do."""
    first = max(0, math.floor(low) - 1)
    last = min(count, math.ceil(high) + 1)
    return slice(first, last) if first < last else None


def _inside(shape: Shape, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """True where the ground point (``x``, ``y``; m) lies in ``shape``'s footprint."""
    if isinstance(shape, Box):
        return (x >= shape.min_m[0]) & (x <= shape.max_m[0]) & (y >= shape.min_m[1]) & (
            y <= shape.max_m[1]
        )
    cx, cy = shape.center_m
    return (x - cx) ** 2 + (y - cy) ** 2 <= shape.radius_m**2


SKY, GRASS, WATER, OUTSIDE, BUILDING = range(5)
PALETTE = np.array([SKY_RGB, GRASS_RGB, WATER_RGB, OUTSIDE_RGB, BUILDING_RGB], dtype=np.float64)
"""The colours of what a pixel shows, by the indices above."""


def render(
    world: World,
    settings: CameraViewSettings,
    position_m: tuple[float, float, float],
    yaw_rad: float,
) -> np.ndarray:
    """The camera's picture (``height x width x 3`` uint8 RGB) from a vehicle at
    ``position_m`` heading ``yaw_rad``."""
    origin = np.array(
        [position_m[0], position_m[1], max(0.0, position_m[2]) + settings.mount_height_m]
    )
    rays = ray_directions(settings, yaw_rad)
    dx, dy, dz = rays
    shape = (settings.height_px, settings.width_px)
    # The ground (z = 0), by what lies there; rows above the horizon never meet it.
    with np.errstate(divide="ignore"):
        t_ground = np.where(dz < 0.0, -origin[2] / dz, np.inf)
    ground = np.broadcast_to(np.isfinite(t_ground) & (t_ground > NEAR_M), shape)
    with np.errstate(invalid="ignore"):
        x, y = origin[0] + t_ground * dx, origin[1] + t_ground * dy
    in_world = (x >= 0.0) & (x <= world.size_m[0]) & (y >= 0.0) & (y <= world.size_m[1])
    water = np.zeros(shape, dtype=bool)
    for area in world.no_drive:
        water |= _inside(area, x, y)
    material = np.where(ground, np.where(in_world, np.where(water, WATER, GRASS), OUTSIDE), SKY)
    nearest = np.where(ground, np.broadcast_to(t_ground, shape), np.inf)
    shade = np.ones(shape)
    dx, dy, dz = (np.broadcast_to(component, shape) for component in rays)
    # Nearest first: a building whose every pixel already shows something nearer than the
    # building's nearest corner is hidden and not cast at all.
    if settings.is_culled:
        seen = [_view_of(obstacle, origin, settings, yaw_rad) for obstacle in world.obstacles]
        views = sorted(
            (view for view in seen if view is not None), key=lambda view: view.nearest_ahead_m
        )
    else:
        everywhere = (slice(0, settings.height_px), slice(0, settings.width_px))
        views = [_View(obstacle, everywhere, 0.0) for obstacle in world.obstacles]
    for view in views:
        obstacle, window = view.shape, view.window
        if float(nearest[window].max()) < view.nearest_ahead_m:
            continue
        part = (dx[window], dy[window], dz[window])
        if isinstance(obstacle, Box):
            t, obstacle_shade = _box_hit(origin, part, obstacle)
        else:
            t, obstacle_shade = _cylinder_hit(origin, part, obstacle)
        closer = t < nearest[window]
        material[window] = np.where(closer, BUILDING, material[window])
        shade[window] = np.where(closer, obstacle_shade, shade[window])
        nearest[window] = np.where(closer, t, nearest[window])
    picture = PALETTE[material] * shade[..., None]
    return np.clip(np.rint(picture), 0, 255).astype(np.uint8)


def encode(picture: np.ndarray, settings: CameraViewSettings) -> bytes:
    """``picture`` (RGB uint8) as a JPEG or PNG file's bytes."""
    buffer = io.BytesIO()
    image = Image.fromarray(picture)
    if settings.encoding == "jpeg":
        image.save(buffer, format="JPEG", quality=settings.jpeg_quality)
    else:
        image.save(buffer, format="PNG")
    return buffer.getvalue()
