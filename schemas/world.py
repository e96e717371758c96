"""The world-file format (design §5): a human-editable JSON description of a map.

Perception and the planners rasterise it (``landlib.world``) into the 3D grid of claim 1
step s1. Decoding validates it: unknown keys, shapes of negative size, a cell size of zero and
shapes outside the world are rejected with a message that names the problem.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from schemas.base import Finite, Message, Name, Positive, Vector2, Vector3
from schemas.objects import ObjectKind

WorldSize = tuple[
    Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)],
    Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)],
    Annotated[float, msgspec.Meta(gt=0.0, le=10_000.0)],
]


class Box(Message, frozen=True, kw_only=True, tag="box", tag_field="type"):
    """An axis-aligned box from ``min_m`` to ``max_m`` (metres, world frame)."""

    min_m: Vector3
    max_m: Vector3


class Cylinder(Message, frozen=True, kw_only=True, tag="cylinder", tag_field="type"):
    """A vertical cylinder standing on the ground at ``center_m`` [x, y], ``height_m`` tall."""

    center_m: Vector2
    radius_m: Positive
    height_m: Positive


Shape = Box | Cylinder


class MovingObject(Message, frozen=True, kw_only=True):
    """An object moving at constant velocity from ``start_m`` (for simulation and prediction)."""

    id: Name
    kind: ObjectKind
    start_m: Vector3
    velocity_m_s: Vector3
    radius_m: Positive


class World(Message, frozen=True, kw_only=True):
    """A world spanning [0, size_m] on each axis in the local ENU frame; the ground is z = 0."""

    name: Name
    size_m: WorldSize
    resolution_m: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
    origin_geodetic: (
        tuple[
            Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)],
            Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)],
            Finite,
        ]
        | None
    ) = None
    obstacles: list[Shape] = []
    no_drive: list[Shape] = []
    no_fly: list[Shape] = []
    moving_objects: list[MovingObject] = []


class WorldError(ValueError):
    """A world document that does not validate; the message names the problem."""


class WorldTooLarge(WorldError):
    """A valid world with more cells than the service's budget (``cell_budget``)."""


def cell_counts(world: World) -> tuple[int, int, int]:
    """Cells along x, y and z: ``size_m / resolution_m`` per axis, rounded."""
    x, y, z = (round(length / world.resolution_m) for length in world.size_m)
    return (x, y, z)


def check_cell_budget(world: World, max_cells: int) -> World:
    """``world`` if it has at most ``max_cells`` cells, else ``WorldTooLarge`` with the sum.

    Services call it on inline worlds before rasterising, so that a request for a huge world
    is refused in microseconds instead of taking gigabytes and seconds from everyone else.
    """
    counts = cell_counts(world)
    cells = counts[0] * counts[1] * counts[2]
    if cells > max_cells:
        raise WorldTooLarge(
            f"world {world.name!r} has {cells} cells > budget {max_cells} "
            f"(size_m {list(world.size_m)} / resolution_m {world.resolution_m} = "
            f"{counts[0]} x {counts[1]} x {counts[2]} cells)"
        )
    return world


def _check_shape(shape: Shape, where: str, world: World) -> None:
    """Raise ``WorldError`` if ``shape`` has a negative extent or lies outside the world."""
    size = world.size_m
    if isinstance(shape, Box):
        for axis, (low, high) in enumerate(zip(shape.min_m, shape.max_m, strict=True)):
            name = "xyz"[axis]
            if high < low:
                raise WorldError(
                    f"{where}: box has negative size on {name} (min_m {low} > max_m {high})"
                )
            if high < 0.0 or low > size[axis]:
                raise WorldError(f"{where}: box lies outside the world on {name}")
    else:
        x, y = shape.center_m
        if not (0.0 <= x <= size[0] and 0.0 <= y <= size[1]):
            raise WorldError(f"{where}: cylinder centre {shape.center_m} is outside the world")


def validate_world(world: World) -> World:
    """Check what the types cannot: shape extents, fit in the world, whole number of cells."""
    for axis, length in enumerate(world.size_m):
        cells = length / world.resolution_m
        if abs(cells - round(cells)) > 1e-6:
            raise WorldError(
                f"size_m[{axis}] = {length} is not a whole number of cells of "
                f"resolution_m = {world.resolution_m}"
            )
    counts = cell_counts(world)
    cell_count = counts[0] * counts[1] * counts[2]
    if cell_count > 600_000_000:
        raise WorldError(f"world has {cell_count} cells, more than the 600 000 000 supported")
    for group in ("obstacles", "no_drive", "no_fly"):
        for index, shape in enumerate(getattr(world, group)):
            _check_shape(shape, f"{group}[{index}]", world)
    return world


def decode_world(data: bytes | str) -> World:
    """Decode and validate a world document; raise ``WorldError`` naming the problem."""
    try:
        world = msgspec.json.decode(data, type=World)
    except msgspec.ValidationError as error:
        raise WorldError(f"invalid world: {error}") from None
    except msgspec.DecodeError as error:
        raise WorldError(f"world is not valid JSON: {error}") from None
    return validate_world(world)


def world_from_object(document: object, max_cells: int | None = None) -> World:
    """Validate an already-parsed world (e.g. inline in a plan request); with ``max_cells``,
    also its size against that budget (``WorldTooLarge``)."""
    try:
        world = msgspec.convert(document, type=World)
    except msgspec.ValidationError as error:
        raise WorldError(f"invalid world: {error}") from None
    validate_world(world)
    return world if max_cells is None else check_cell_budget(world, max_cells)
