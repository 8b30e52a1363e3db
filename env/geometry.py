"""Plane geometry on the merge road: where a point is, and whether two vehicles overlap.

Everything works on the analytic `RoadGeometry`, so termination and observations never depend on
SUMO's internal lane shapes. Cross-section lanes are indexed 0 = acceleration lane (or the ramp,
before the junction), 1..main_lanes = mainline lanes from the right.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from pabal.env.network import RoadGeometry

RAMP_OVERLAP = 5.0  # m the ramp region reaches past the junction, closing the seam there


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class RoadPosition(NamedTuple):
    """The ego's place on the road (m, rad); `heading` is relative to its lane's direction.
    A NamedTuple: built every step, and cheaper to build than a dataclass."""

    on_ramp: bool
    lane: int
    heading: float
    d_c: float  # signed offset from the lane centreline, left positive
    d_l: float  # to the left edge of the drivable area, positive inside
    d_r: float  # to the right edge of the drivable area, positive inside
    d_m: float  # lateral distance to the mainline, 0 once the centre is on it


def ramp_coords(g: RoadGeometry, x: float, y: float) -> tuple[float, float]:
    """(distance along the ramp centreline from its start, offset to its left)."""
    dx, dy = x - g.ramp_start[0], y - g.ramp_start[1]
    c, s = g.ramp_dir
    return dx * c + dy * s, -dx * s + dy * c


def road_position(g: RoadGeometry, x: float, y: float, phi: float) -> RoadPosition:
    """Locate a centre point: on the ramp until it passes the junction, then on the
    cross-section."""
    d_m = max(0.0, g.main_right_y - y)
    along, offset = ramp_coords(g, x, y)
    half = 0.5 * g.lane_width
    if along < g.ramp_length:
        return RoadPosition(
            True, 0, wrap_angle(phi - g.ramp_angle), offset, half - offset, half + offset, d_m
        )
    lane_min = 0 if x < g.accel_end_x else 1
    lane = min(max(int((y - g.accel_right_y) // g.lane_width), lane_min), g.main_lanes)
    right = g.accel_right_y if x < g.accel_end_x else g.main_right_y
    return RoadPosition(False, lane, wrap_angle(phi), y - g.lane_center_y(lane), -y, y - right, d_m)


def lane_of(g: RoadGeometry, y: float) -> int:
    """Cross-section lane index of a centre's y-coordinate."""
    return min(max(int((y - g.accel_right_y) // g.lane_width), 0), g.main_lanes)


def corner_points(
    x: float, y: float, phi: float, length: float, width: float
) -> list[tuple[float, float]]:
    """Corners of a vehicle's rectangle: front-left, front-right, rear-right, rear-left."""
    c, s = math.cos(phi), math.sin(phi)
    hl, hw = 0.5 * length, 0.5 * width
    fx, fy, lx, ly = hl * c, hl * s, -hw * s, hw * c
    return [
        (x + fx + lx, y + fy + ly),
        (x + fx - lx, y + fy - ly),
        (x - fx - lx, y - fy - ly),
        (x - fx + lx, y - fy + ly),
    ]


def box_corners(x: float, y: float, phi: float, length: float, width: float) -> np.ndarray:
    """`corner_points` as a (4, 2) array."""
    return np.array(corner_points(x, y, phi, length, width))


def on_road(g: RoadGeometry, x: float, y: float) -> bool:
    """Whether (x, y) lies in the drivable area bounded by `RoadGeometry.edges`."""
    along, offset = ramp_coords(g, x, y)
    if 0.0 <= along <= g.ramp_length + RAMP_OVERLAP and abs(offset) <= 0.5 * g.lane_width:
        return True
    if not g.merge_x <= x <= g.main_length or y > 0.0:
        return False
    return y >= g.main_right_y or (x <= g.accel_end_x and y >= g.accel_right_y)


def _separated(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals (rectangles: two axes each)."""
    for quad in (a, b):
        for i in (0, 1):
            edge = quad[i + 1] - quad[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return True
    return False


def colliding(
    ego: Sequence[float], ego_length: float, ego_width: float, others: Sequence[Sequence[float]]
) -> int:
    """Index of the first vehicle in `others` (rows [x, y, phi, v, length, width]) whose
    rectangle overlaps the ego's, or -1. Bounding circles screen out all distant vehicles."""
    ex, ey, ephi = ego[0], ego[1], ego[2]
    ego_reach = 0.5 * math.hypot(ego_length, ego_width)
    mine = None
    for j, (x, y, phi, _, length, width) in enumerate(others):
        if math.hypot(x - ex, y - ey) >= ego_reach + 0.5 * math.hypot(length, width):
            continue
        if mine is None:
            mine = box_corners(ex, ey, ephi, ego_length, ego_width)
        if not _separated(mine, box_corners(x, y, phi, length, width)):
            return j
    return -1
