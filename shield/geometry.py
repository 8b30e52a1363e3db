"""Circle cover of a vehicle and signed distance to a road-edge polyline, vectorised in numpy.

Points of the plane are complex numbers x + iy: one array per point set instead of two, which
halves the number of numpy calls on these small arrays, where call overhead dominates.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    other_edge: np.ndarray  # (2, S) 0 on the segments of edge k (0 left, 1 right), inf elsewhere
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
            other_edge=np.where(seg_edge[None, :] == np.arange(2)[:, None], 0.0, np.inf),
            lines=len(direction) == 2,  # each edge a single segment, so an infinite line
        )

    def near(self, centre: complex, reach: float) -> RoadEdges:
        """The segments that can hold the nearest edge point of any point within `reach` of
        `centre`. Exact: a segment farther than d(centre) + 2 reach never can."""
        if self.lines:
            return self
        dist = np.sqrt(self._distances2(np.array([centre]))[2][0])  # (2, S)
        keep = np.any(dist <= dist.min(axis=1, keepdims=True) + 2.0 * reach + 1e-9, axis=0)
        # With one segment left per edge, the nearest point of any point within reach is inside
        # that segment (an end vertex would be as near to the dropped neighbour): a line.
        lines = int(keep.sum()) == 2
        return RoadEdges(
            start=self.start[keep],
            direction=self.direction[keep],
            projector=self.projector[keep],
            t_low=self.t_low[keep],
            t_high=self.t_high[keep],
            normals=self.normals[:, keep],
            other_edge=self.other_edge[:, keep],
            lines=lines,
        )

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distances (P, 2) of points (P,) to the (left, right) edge, positive inside the
        road, and their gradients (P, 2) with respect to the points, as x + iy."""
        if self.lines:
            normal = self.normals[1]
            sd = _dot(points[:, None] - self.start, normal)
            return sd, np.broadcast_to(normal, sd.shape)
        t, offset, d2 = self._distances2(points)
        seg = np.argmin(d2, axis=2)  # (P, 2) nearest segment of each edge
        rows = np.arange(len(points))[:, None]
        t_near, offset = t[rows, seg], offset[rows, seg]  # (P, 2)
        # Pseudo-normal of the start vertex, the segment's normal, or that of the end vertex.
        normal = self.normals[(t_near > 0.0).astype(np.intp) + (t_near >= 1.0), seg]
        dist = np.abs(offset)
        sign = np.where(_dot(offset, normal) >= 0.0, 1.0, -1.0)
        on_edge = dist <= 1e-12
        grad = np.where(on_edge, normal, offset * (sign / np.where(on_edge, 1.0, dist)))
        return sign * dist, grad

    def _distances2(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Projection parameters (P, S), point minus nearest point (P, S), and the squared
        distances (P, 2, S) to each segment, inf for the other edge's segments."""
        rel = points[:, None] - self.start
        t = np.minimum(np.maximum((rel * self.projector).real, self.t_low), self.t_high)
        offset = rel - t * self.direction
        d2 = offset.real * offset.real + offset.imag * offset.imag
        return t, offset, d2[:, None, :] + self.other_edge


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot product of plane vectors held as complex numbers, Re(conj(u) v)."""
    return u.real * v.real + u.imag * v.imag
