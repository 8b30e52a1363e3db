"""Top-down picture of the merge (road, lane markings, vehicles coloured by type, the ego).

Matplotlib's Agg canvas, drawn off-screen, so it works without a display; one call draws one frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pabal.env.geometry import box_corners
from pabal.env.network import RoadGeometry

EGO_COLOR = (0.55, 0.0, 0.75)
_ROAD, _GRASS, _MARK = (0.35, 0.35, 0.37), (0.55, 0.70, 0.45), (0.95, 0.95, 0.95)


def _road_polygons(g: RoadGeometry) -> list[np.ndarray]:
    half = 0.5 * g.lane_width
    ramp = np.array(
        [g.ramp_point(0, half), g.ramp_point(g.ramp_length, half),
         g.ramp_point(g.ramp_length, -half), g.ramp_point(0, -half)]
    )  # fmt: skip
    main = np.array([[0, 0], [g.main_length, 0], [g.main_length, g.main_right_y],
                     [0, g.main_right_y]])  # fmt: skip
    accel = np.array([[g.merge_x, g.main_right_y], [g.accel_end_x, g.main_right_y],
                      [g.accel_end_x, g.accel_right_y], [g.merge_x, g.accel_right_y]])  # fmt: skip
    return [ramp, main, accel]


def draw(
    g: RoadGeometry,
    ego: np.ndarray,
    ego_dims: tuple[float, float],
    others: Sequence[Sequence[float]],
    colors: Sequence[tuple[float, float, float]],
    caption: str = "",
    width_px: int = 1280,
) -> np.ndarray:
    """(H, W, 3) uint8 image of the whole road, 4 px per metre at the default width."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    y_low = min(g.ramp_start[1], g.accel_right_y) - 3.0
    extent_x, extent_y = g.main_length, 3.0 - y_low
    dpi = 100
    fig = Figure(
        figsize=(width_px / dpi, width_px * extent_y / extent_x / dpi), dpi=dpi, facecolor=_GRASS
    )  # the figure's face: set_axis_off() hides the axes' own background
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, extent_x)
    ax.set_ylim(y_low, 3.0)
    ax.set_axis_off()
    for poly in _road_polygons(g):
        ax.add_patch(Polygon(poly, closed=True, color=_ROAD, lw=0))
    for k in range(1, g.main_lanes):
        ax.plot([0, g.main_length], [-k * g.lane_width] * 2, color=_MARK, lw=0.8, ls=(0, (4, 6)))
    ax.plot([g.merge_x, g.accel_end_x], [g.main_right_y] * 2, color=_MARK, lw=0.8, ls=(0, (2, 3)))
    for row, color in zip(others, colors, strict=True):
        box = box_corners(row[0], row[1], row[2], row[4], row[5])
        ax.add_patch(Polygon(box, closed=True, color=color, lw=0))
    ego_box = box_corners(ego[0], ego[1], ego[2], *ego_dims)
    ax.add_patch(Polygon(ego_box, closed=True, color=EGO_COLOR, lw=0))
    if caption:
        ax.text(2.0, y_low + 1.0, caption, color="black", fontsize=9)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
