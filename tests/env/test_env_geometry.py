"""Road geometry, drivable area and collision tests on constructed positions (no SUMO)."""

import itertools
import math

import numpy as np
import pytest

from pabal.env.geometry import colliding, lane_of, on_road, road_position
from pabal.env.network import RoadGeometry

G = RoadGeometry()


def test_dimensions_follow_the_paper():
    assert (G.main_length, G.main_lanes, G.lane_width, G.speed_limit) == (320, 3, 3.75, 35)
    assert G.merge_x == 100 and G.ramp_angle_deg == 10
    assert G.ramp_end == (100.0, -13.125)
    c, s = G.ramp_dir
    assert math.degrees(math.atan2(s, c)) == pytest.approx(10.0)


@pytest.mark.parametrize("offset", [-0.8, 0.0, 1.2])
def test_position_on_the_ramp(offset):
    x, y = G.ramp_point(20.0, offset)
    pos = road_position(G, x, y, G.ramp_angle + 0.05)
    assert pos.on_ramp and pos.lane == 0
    assert pos.d_c == pytest.approx(offset)
    assert pos.d_l == pytest.approx(1.875 - offset) and pos.d_r == pytest.approx(1.875 + offset)
    assert pos.heading == pytest.approx(0.05)
    assert pos.d_m == pytest.approx(G.main_right_y - y)


def test_position_in_the_merge_zone_and_after():
    accel = road_position(G, 150.0, -13.125, 0.0)
    assert not accel.on_ramp and accel.lane == 0
    assert (accel.d_c, accel.d_l, accel.d_r, accel.d_m) == pytest.approx((0, 13.125, 1.875, 1.875))
    main = road_position(G, 150.0, -5.0, -0.02)
    assert main.lane == 2 and main.d_c == pytest.approx(-5.0 + 5.625) and main.d_m == 0.0
    assert main.heading == pytest.approx(-0.02)
    beyond = road_position(G, 280.0, -9.375, 0.0)
    assert beyond.lane == 1 and beyond.d_r == pytest.approx(1.875)


def test_lane_of():
    assert [lane_of(G, y) for y in (-13.0, -9.0, -5.0, -1.0)] == [0, 1, 2, 3]
    assert lane_of(G, -30.0) == 0 and lane_of(G, 5.0) == 3


@pytest.mark.parametrize(
    ("point", "inside"),
    [
        ((60.0, -22.5), False),  # beside the ramp
        (tuple(G.ramp_point(10.0)), True),
        ((90.0, -11.6), False),  # gore between ramp and mainline
        ((50.0, -5.0), False),  # upstream mainline, unreachable from the ramp
        ((150.0, -13.0), True),  # acceleration lane
        ((150.0, -15.2), False),
        ((255.0, -13.0), False),  # past the end of the acceleration lane
        ((255.0, -10.0), True),
        ((300.0, 0.2), False),
        ((321.0, -5.0), False),
    ],
)
def test_on_road(point, inside):
    assert on_road(G, *point) is inside


def _side(polyline, point):
    """Sign of the cross product against the nearest segment: > 0 means left of travel."""
    best = None
    for a, b in itertools.pairwise(polyline):
        ab, ap = b - a, point - a
        t = np.clip(ap @ ab / (ab @ ab), 0.0, 1.0)
        dist = np.linalg.norm(point - (a + t * ab))
        if best is None or dist < best[0]:
            best = (dist, ab[0] * ap[1] - ab[1] * ap[0])
    return np.sign(best[1])


@pytest.mark.parametrize(
    "point", [G.ramp_point(10.0, 0.5), (150.0, -13.0), (150.0, -2.0), (280.0, -10.0)]
)
def test_edges_orientation(point):
    left, right = G.edges
    p = np.asarray(point, dtype=float)
    assert _side(left, p) < 0  # drivable area to the right of the left edge
    assert _side(right, p) > 0  # and to the left of the right edge
    assert np.all(np.diff(left[:, 0]) >= 0) and np.all(np.diff(right[:, 0]) >= 0)


def test_colliding():
    ego = (100.0, -9.0, 0.0, 10.0)
    touching = [(104.0, -9.0, 0.0, 10.0, 4.8, 1.8)]
    apart = [(106.0, -9.0, 0.0, 10.0, 4.8, 1.8), (100.0, -5.0, 0.0, 10.0, 4.8, 1.8)]
    assert colliding(ego, 4.8, 1.8, touching) == 0
    assert colliding(ego, 4.8, 1.8, apart) == -1
    assert colliding(ego, 4.8, 1.8, apart + touching) == 2
    assert colliding(ego, 4.8, 1.8, []) == -1


def test_colliding_is_exact_for_rotated_boxes():
    """Corner to corner: bounding circles overlap but the rectangles do not."""
    ego = (0.0, 0.0, 0.0, 0.0)
    diagonal = math.atan2(1.8, 4.8)
    gap = math.hypot(4.8, 1.8) + 0.2
    near_miss = [(gap * math.cos(diagonal), gap * math.sin(diagonal), 0.0, 0.0, 4.8, 1.8)]
    assert colliding(ego, 4.8, 1.8, near_miss) == -1
    rotated = [(3.0, 1.5, 0.6, 0.0, 4.8, 1.8)]
    assert colliding(ego, 4.8, 1.8, rotated) == 0
