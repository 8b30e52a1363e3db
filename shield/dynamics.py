"""Kinematic bicycle model of the ego vehicle, shared by the merge env and the shield.

One function, so that the env's motion and the shield's prediction f(s, a) can never disagree.

State (numpy float64, shape (4,)): [x, y, phi, v]
    x, y  position of the vehicle's centre in the world frame (m); SUMO's x/y network frame
    phi   heading, counter-clockwise from the world x axis (rad)
    v     speed along the heading (m/s), kept >= 0
Action (shape (2,)): [a_x, delta]
    a_x    longitudinal acceleration (m/s^2)
    delta  front wheel angle (rad), positive steers left
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ACTION_LOW = np.array([-3.0, -0.7])
ACTION_HIGH = np.array([3.0, 0.7])


@dataclass(frozen=True)
class BicycleParams:
    """Geometry of the ego: distances from the centre to the front and rear axles (m), and the
    time step (s)."""

    lf: float = 1.4
    lr: float = 1.6
    dt: float = 0.1


def bicycle_step(
    state: np.ndarray, action: np.ndarray | Sequence[float], params: BicycleParams
) -> np.ndarray:
    """Advance [x, y, phi, v] by one step of params.dt under action [a_x, delta].

    Slip angle beta = atan(lr / (lf + lr) * tan(delta)); the speed is integrated first
    (semi-implicit Euler) and clamped at zero, since the vehicle does not reverse.
    """
    x, y, phi, v = state
    a_x, delta = action
    dt = params.dt
    # Scalar math (the env calls this every step): math's functions, which give numpy's
    # scalar results bit for bit, at a fraction of the cost.
    beta = math.atan(params.lr / (params.lf + params.lr) * math.tan(delta))
    v_next = max(v + a_x * dt, 0.0)
    v_mid = 0.5 * (v + v_next)
    return np.array(
        [
            x + v_mid * math.cos(phi + beta) * dt,
            y + v_mid * math.sin(phi + beta) * dt,
            phi + v_mid / params.lr * math.sin(beta) * dt,
            v_next,
        ]
    )


def bicycle_step_batch(state: np.ndarray, actions: np.ndarray, params: BicycleParams) -> np.ndarray:
    """`bicycle_step` for many actions (G, 2) from one state at once, rows (G, 4).

    The same formulas, vectorised; the shield uses it to scan candidate actions cheaply and
    always re-checks the action it returns with `bicycle_step` itself.
    """
    x, y, phi, v = state
    a_x, delta = actions[:, 0], actions[:, 1]
    dt = params.dt
    beta = np.arctan(params.lr / (params.lf + params.lr) * np.tan(delta))
    v_next = np.maximum(v + a_x * dt, 0.0)
    v_mid = 0.5 * (v + v_next)
    return np.stack(
        [
            x + v_mid * np.cos(phi + beta) * dt,
            y + v_mid * np.sin(phi + beta) * dt,
            phi + v_mid / params.lr * np.sin(beta) * dt,
            v_next,
        ],
        axis=1,
    )


def bicycle_jacobian(state: np.ndarray, action: np.ndarray, params: BicycleParams) -> np.ndarray:
    """d bicycle_step / d action, shape (4, 2): the linearisation the shield's SQP needs.

    Where the speed clamp is active (v + a_x dt <= 0) the step does not depend on a_x.
    """
    _, _, phi, v = state
    a_x, delta = action
    dt = params.dt
    k = params.lr / (params.lf + params.lr)
    tan_d = math.tan(delta)
    beta = math.atan(k * tan_d)
    dbeta = k * (1.0 + tan_d**2) / (1.0 + (k * tan_d) ** 2)
    moving = v + a_x * dt > 0.0
    v_mid = 0.5 * (v + (v + a_x * dt if moving else 0.0))
    dvmid = 0.5 * dt if moving else 0.0
    c, s = math.cos(phi + beta), math.sin(phi + beta)
    return np.array(
        [
            [dvmid * c * dt, -v_mid * s * dbeta * dt],
            [dvmid * s * dt, v_mid * c * dbeta * dt],
            [
                dvmid * math.sin(beta) / params.lr * dt,
                v_mid * math.cos(beta) * dbeta / params.lr * dt,
            ],
            [2.0 * dvmid, 0.0],
        ]
    )
