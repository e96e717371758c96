"""Pictures of worlds and paths (matplotlib, headless): top view with heights, side profile."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from landlib.world import Grid  # noqa: E402
from schemas.world import World  # noqa: E402


def height_map_m(grid: Grid) -> np.ndarray:
    """Top height (m) of the uninflated obstacles in each column; 0 where free."""
    occupied = grid.occupied
    levels = np.arange(1, occupied.shape[2] + 1) * grid.resolution_m
    return np.where(occupied, levels[None, None, :], 0.0).max(axis=2)


def draw_top_view(axes: Axes, world: World, grid: Grid) -> None:
    """Obstacle heights, no-drive areas (blue) and no-fly airspace (red hatching), x-y metres."""
    extent = (0.0, world.size_m[0], 0.0, world.size_m[1])
    heights = height_map_m(grid)
    image = axes.imshow(
        np.ma.masked_equal(heights.T, 0.0),
        origin="lower",
        extent=extent,
        cmap="Greys",
        vmin=0.0,
        vmax=max(1.0, float(heights.max())),
        interpolation="nearest",
    )
    no_drive = ~grid.drivable & ~grid.blocked[:, :, 0]
    axes.imshow(
        np.ma.masked_equal(no_drive.T.astype(float), 0.0),
        origin="lower",
        extent=extent,
        cmap="Blues",
        vmin=0.0,
        vmax=1.5,
        alpha=0.6,
        interpolation="nearest",
    )
    no_fly = grid.no_fly.any(axis=2)
    if no_fly.any():
        axes.contourf(
            np.linspace(0, world.size_m[0], no_fly.shape[0]),
            np.linspace(0, world.size_m[1], no_fly.shape[1]),
            no_fly.T.astype(float),
            levels=[0.5, 1.5],
            colors="none",
            hatches=["//"],
        )
        axes.contour(
            np.linspace(0, world.size_m[0], no_fly.shape[0]),
            np.linspace(0, world.size_m[1], no_fly.shape[1]),
            no_fly.T.astype(float),
            levels=[0.5],
            colors="red",
            linewidths=1.0,
        )
    axes.set_xlim(0, world.size_m[0])
    axes.set_ylim(0, world.size_m[1])
    axes.set_aspect("equal")
    axes.set_xlabel("x east (m)")
    axes.set_ylabel("y north (m)")
    axes.figure.colorbar(image, ax=axes, label="obstacle height (m)", shrink=0.8)


def draw_side_profile(
    axes: Axes, world: World, grid: Grid, path_m: Sequence[Sequence[float]] | None = None
) -> None:
    """Obstacle height under ``path_m`` against distance along it (or the max height along x)."""
    heights = height_map_m(grid)
    if path_m is None or len(path_m) < 2:
        x = (np.arange(grid.shape[0]) + 0.5) * grid.resolution_m
        axes.fill_between(x, 0.0, heights.max(axis=1), color="0.6", step="mid")
        axes.set_xlabel("x east (m)")
        axes.set_ylabel("highest obstacle (m)")
    else:
        points = np.asarray(path_m, dtype=float)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        distance = np.concatenate([[0.0], np.cumsum(steps)])
        cells = np.clip((points[:, :2] / grid.resolution_m).astype(int), 0, None)
        cells[:, 0] = np.minimum(cells[:, 0], grid.shape[0] - 1)
        cells[:, 1] = np.minimum(cells[:, 1], grid.shape[1] - 1)
        axes.fill_between(distance, 0.0, heights[cells[:, 0], cells[:, 1]], color="0.6", step="mid")
        axes.set_xlabel("distance along the path (m)")
        axes.set_ylabel("altitude (m)")
    axes.set_ylim(0, world.size_m[2])


def world_figure(world: World, grid: Grid) -> Figure:
    """A figure with the top view above and the side profile below."""
    figure, (top, side) = plt.subplots(
        2, 1, figsize=(9, 9), gridspec_kw={"height_ratios": [3, 1]}, constrained_layout=True
    )
    draw_top_view(top, world, grid)
    top.set_title(
        f"world {world.name}: {world.size_m[0]:.0f} x {world.size_m[1]:.0f} x "
        f"{world.size_m[2]:.0f} m, {grid.resolution_m:g} m cells"
    )
    draw_side_profile(side, world, grid)
    return figure
