"""What the shield needs to know about the world, in plain numpy.

Frame: the world x/y frame (m), headings counter-clockwise from +x (rad), speeds in m/s.
The merge env (`pabal.env`) builds a `World` each step; any other driving stack can too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pabal.shield.dynamics import BicycleParams

# Column layout of `World.others`.
OTHER_X, OTHER_Y, OTHER_PHI, OTHER_V, OTHER_LENGTH, OTHER_WIDTH = range(6)


@dataclass(frozen=True)
class World:
    """Ego state, surrounding vehicles and the road edges near the ego.

    ego_state   (4,)  [x, y, phi, v] of the ego's centre, as in `pabal.shield.dynamics`
    ego_length  ego length L (m); the shield models it as six circles of radius L/6
    ego_width   ego width (m)
    others      (N, 6) rows [x, y, phi, v, length, width] of surrounding vehicles' centres;
                N may be 0
    left_edge   (M, 2) polyline of the left road edge, ordered along the direction of travel
    right_edge  (K, 2) polyline of the right road edge, ordered along the direction of travel
                The drivable area lies to the right of `left_edge` and to the left of
                `right_edge`, so signed distances to the edges are positive inside the road.
    params      the ego's bicycle-model parameters (also holds the step dt)
    reachable   (low, high) of the actions [a_x, delta] the ego can take this step, when an
                actuator limit narrows them (the merge env's `steer_rate`); None: any action
                in the shield's box. The shield's answer lies inside both; a policy action
                beyond reach counts as the nearest reachable one (the vehicle's own limit, not a
                correction).
    """

    ego_state: np.ndarray
    ego_length: float
    ego_width: float
    others: np.ndarray
    left_edge: np.ndarray
    right_edge: np.ndarray
    params: BicycleParams = field(default_factory=BicycleParams)
    reachable: tuple[np.ndarray, np.ndarray] | None = None
