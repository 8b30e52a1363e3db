"""Circle cover of a vehicle and signed distance to a road-edge polyline.

Points of the plane are complex numbers x + iy. The distance loops are compiled with numba:
on the handful of points and segments near the ego, numpy's per-call overhead, not the
arithmetic, was most of the shield's time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

N_CIRCLES = 6
# Circle centres as fractions of the vehicle length L from its centre along its axis: radius
# L/6 (the paper's r = L/6), the end circles touching the front and rear, so -L/3 ... +L/3.
CIRCLE_FRACTIONS = np.linspace(-1.0 / 3.0, 1.0 / 3.0, N_CIRCLES)


@dataclass(frozen=True)
class CircleCover:
    """The circles' radius: the paper's r = L/6, or with `footprint` the smallest radius,
    sqrt((L/6)^2 + (W/2)^2), at which the six circles cover the vehicle's L x W rectangle
    (the end circles' centres are L/6 from the front and rear); plus `margin` (m)."""

    footprint: bool = False
    margin: float = 0.0

    def radius(self, length: float | np.ndarray, width: float | np.ndarray) -> np.ndarray:
        base = np.asarray(length) / 6.0
        if self.footprint:
            base = np.hypot(base, 0.5 * np.asarray(width))
        return base + self.margin


def circle_centres(centre: np.ndarray, phi: np.ndarray, length: float | np.ndarray) -> np.ndarray:
    """Circle centres (..., 6) of vehicles with centres x + iy, headings and lengths (...)."""
    offsets = np.multiply.outer(length, CIRCLE_FRACTIONS)
    return centre[..., None] + offsets * np.exp(1j * phi)[..., None]


@dataclass(frozen=True)
class RoadEdges:
    """Both road edges as one list of segments with unit normals into the road, so that the
    signed distances to the left and right edge come from one vectorised pass.

    The first and last segments of each polyline extend to infinite rays, so that a point beyond
    the ends of the given polyline gets the distance to the edge's continuation.
    """

    start: np.ndarray  # (S,) segment start points
    direction: np.ndarray  # (S,) segment vectors
    projector: np.ndarray  # (S,) conj(direction) / |direction|^2: Re(projector (z - start)) = t
    t_low: np.ndarray  # (S,) lower clamp of the projection parameter (-inf on an edge's first)
    t_high: np.ndarray  # (S,) upper clamp (+inf on an edge's last)
    normals: np.ndarray  # (3, S) inward unit normals: start vertex, segment, end vertex
    edge: np.ndarray  # (S,) int64 edge of each segment: 0 left, 1 right
    lines: bool  # one segment per edge, holding the nearest point of every point asked about

    @classmethod
    def build(cls, left: np.ndarray, right: np.ndarray) -> RoadEdges:
        """Segments of (M, 2) polylines ordered along travel; repeated points are dropped."""
        points = np.concatenate([left, right]) @ np.array([1.0, 1j])
        edge = np.repeat([0, 1], [len(left), len(right)])
        # Drop repeated points, then interior points where the edge runs straight on (turn
        # below 1e-12 rad), so that a straight edge is one segment.
        keep = np.r_[True, (edge[1:] != edge[:-1]) | (np.abs(np.diff(points)) > 1e-9)]
        points, edge = points[keep], edge[keep]
        step = np.diff(points)
        heading = step / np.where(step == 0.0, 1.0, np.abs(step))
        turn = np.abs(np.angle(heading[1:] * heading[:-1].conj()))
        same = (edge[2:] == edge[1:-1]) & (edge[1:-1] == edge[:-2])
        keep = np.r_[True, ~(same & (turn < 1e-12)), True]
        points, edge = points[keep], edge[keep]
        direction = points[1:] - points[:-1]
        valid = edge[1:] == edge[:-1]
        seg_edge = edge[1:][valid]
        if not (np.any(seg_edge == 0) and np.any(seg_edge == 1)):
            raise ValueError("each road edge needs at least two distinct points")
        direction = direction[valid]
        # The road lies to the right of the left edge (normal -i d) and to the left of the
        # right edge (normal +i d).
        normal = np.where(seg_edge == 0, -1j, 1j) * direction / np.abs(direction)
        first = np.r_[True, seg_edge[1:] != seg_edge[:-1]]
        last = np.r_[seg_edge[1:] != seg_edge[:-1], True]
        # In 2-D the sum of the two adjacent segment normals is the angle-weighted pseudo-normal,
        # which gives the correct inside/outside sign for points nearest to a vertex.
        at_start = normal + np.where(first, normal, np.roll(normal, 1))
        at_end = normal + np.where(last, normal, np.roll(normal, -1))
        return cls(
            start=points[:-1][valid],
            direction=direction,
            projector=direction.conj() / np.abs(direction) ** 2,
            t_low=np.where(first, -np.inf, 0.0),
            t_high=np.where(last, np.inf, 1.0),
            normals=np.stack([at_start / np.abs(at_start), normal, at_end / np.abs(at_end)]),
            edge=seg_edge.astype(np.int64),
            lines=len(direction) == 2,  # each edge a single segment, so an infinite line
        )

    def near(self, centre: complex, reach: float) -> RoadEdges:
        """The segments that can hold the nearest edge point of any point within `reach` of
        `centre`. Exact: a segment farther than d(centre) + 2 reach never can."""
        if self.lines:
            return self
        keep = _near(centre, reach, *self._segments())
        # With one segment left per edge, the nearest point of any point within reach is inside
        # that segment (an end vertex would be as near to the dropped neighbour): a line.
        lines = int(keep.sum()) == 2
        return RoadEdges(
            start=self.start[keep],
            direction=self.direction[keep],
            projector=self.projector[keep],
            t_low=self.t_low[keep],
            t_high=self.t_high[keep],
            normals=np.ascontiguousarray(self.normals[:, keep]),  # one layout: one compilation
            edge=self.edge[keep],
            lines=lines,
        )

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (P, 2) of points (P,) to the (left, right) edge, positive inside the
        road, and their gradients (P, 2) with respect to the points, as x + iy."""
        return signed_distance(np.ascontiguousarray(points, np.complex128), *self.kernel_args())

    def kernel_args(self) -> tuple:
        """The arrays `signed_distance` (the compiled function) takes after the points."""
        return (*self._segments(), self.normals, self.lines)

    def _segments(self) -> tuple[np.ndarray, ...]:
        return self.start, self.direction, self.projector, self.t_low, self.t_high, self.edge


@numba.njit(cache=True)
def signed_distance(points, start, direction, projector, t_low, t_high, edge, normals, lines):
    """`RoadEdges.signed_distance` over its arrays."""
    sd = np.empty((len(points), 2))
    grad = np.empty((len(points), 2), np.complex128)
    for p in range(len(points)):
        for e in range(2):
            if lines:  # one segment per edge, left first: signed distance to a line
                rel = points[p] - start[e]
                sd[p, e] = rel.real * normals[1, e].real + rel.imag * normals[1, e].imag
                grad[p, e] = normals[1, e]
            else:
                segments = (start, direction, projector, t_low, t_high, edge, normals)
                sd[p, e], grad[p, e] = _edge_distance(points[p], e, *segments)
    return sd, grad


@numba.njit(cache=True)
def _edge_distance(z, e, start, direction, projector, t_low, t_high, edge, normals):
    """Signed distance of z to edge e and its gradient: the nearest of the edge's segments
    (the first of equals), signed by the pseudo-normal there (its start vertex's, its own or
    its end vertex's); the gradient is that normal on the edge itself."""
    best, t, offset, seg = np.inf, 0.0, 0j, 0
    for k in range(len(start)):
        if edge[k] == e:
            t_k, offset_k, d2 = _to_segment(
                z, start[k], direction[k], projector[k], t_low[k], t_high[k]
            )
            if d2 < best:
                best, t, offset, seg = d2, t_k, offset_k, k
    normal = normals[(1 if t > 0.0 else 0) + (1 if t >= 1.0 else 0), seg]
    dist = np.sqrt(best)
    sign = 1.0 if offset.real * normal.real + offset.imag * normal.imag >= 0.0 else -1.0
    return sign * dist, normal if dist <= 1e-12 else offset * (sign / dist)


@numba.njit(cache=True)
def _to_segment(z, start, direction, projector, t_low, t_high):
    """Projection parameter of z on a segment (clamped), z minus the nearest point, and the
    squared distance."""
    rel = z - start
    t = min(max((rel * projector).real, t_low), t_high)
    offset = rel - t * direction
    return t, offset, offset.real * offset.real + offset.imag * offset.imag


@numba.njit(cache=True)
def _near(centre, reach, start, direction, projector, t_low, t_high, edge):
    """Segments within 2 reach (+1e-9) of the nearest distance from `centre` to their edge."""
    dist = np.empty(len(start))
    nearest = np.full(2, np.inf)
    for k in range(len(start)):
        dist[k] = np.sqrt(
            _to_segment(centre, start[k], direction[k], projector[k], t_low[k], t_high[k])[2]
        )
        nearest[edge[k]] = min(nearest[edge[k]], dist[k])
    keep = np.empty(len(start), np.bool_)
    for k in range(len(start)):
        keep[k] = dist[k] <= nearest[edge[k]] + 2.0 * reach + 1e-9
    return keep
