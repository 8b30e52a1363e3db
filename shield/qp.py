"""The linearised correction QP, solved by Clarabel with the sparse structure built once per size.

The SQP works in box fractions u = (a - mid) / half, so the action box is [-1, 1]^2, with the
metric's weights w (see `SafetyShield.metric`). Clarabel sees z = sqrt(w) u, so that P stays
fixed, and one slack t >= 0 shared by all constraint rows, penalised linearly (an exact
penalty: t = 0 whenever the linearised constraints can be met). Clarabel's form is
min 1/2 x'Px + q'x  s.t.  Ax + s = b, s in the nonnegative cone, with x = [z, t] and rows

    J_c u - t <= J_c u_k - g_c - tightening      one per kept constraint c (Eq. (16) linearised)
    u <= high,  -u <= -low                        the action box [-1, 1]^2 cut to a trust region
    -t <= 0

(u written as z / sqrt(w)) and P = diag(2, 2, 0), q = [-2 sqrt(w) u*, rho], so the objective
is sum_m w_m (u_m - u*_m)^2 + rho t up to a constant.

Clarabel equilibrates the data it is set up with and keeps that scaling through later updates,
so each solver is set up from a fixed stand-in problem of its size (unit Jacobian entries) and
only then given real data: an answer depends on its own problem alone, not on which scene
happened to create the solver."""

from __future__ import annotations

import math

import clarabel
import numpy as np
from scipy import sparse

N_FIXED_ROWS = 5
_USABLE = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)


class QpSolver:
    """One Clarabel solver per number of constraint rows, updated in place on every solve."""

    def __init__(self, penalty: float, tightening: float) -> None:
        self._tightening = tightening
        self._p = sparse.csc_matrix((np.full(2, 2.0), [0, 1], [0, 1, 2, 2]), shape=(3, 3))
        self._q = np.array([0.0, 0.0, penalty])
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        # Per row count m: the solver and reusable A-value and b buffers.
        self._cache: dict[int, tuple[clarabel.DefaultSolver, np.ndarray, np.ndarray]] = {}

    def solve(
        self,
        u_star: np.ndarray,
        weight: np.ndarray,
        u_k: np.ndarray,
        g: np.ndarray,
        jac: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
    ) -> tuple[np.ndarray, float] | None:
        """Minimiser u in [low, high] and slack t of the QP linearised at u_k (g and jac in
        box fractions), or None if Clarabel did not reach a usable solution."""
        m = len(g)
        scale = np.sqrt(weight)  # the QP's variables are z = scale * u, so that P is fixed
        self._q[:2] = -2.0 * scale * u_star
        cached = self._cache.get(m)
        a_data, b = cached[1:] if cached else _constant_parts(m)
        # Column-major nonzeros, in the pattern of `_structure`.
        a_data[:m] = jac[:, 0] / scale[0]
        a_data[m + 2 : 2 * m + 2] = jac[:, 1] / scale[1]
        b[:m] = jac @ u_k - g - self._tightening
        b[m : m + 2] = scale * high
        b[m + 2 : m + 4] = -scale * low
        solver = cached[0] if cached else self._new_solver(m, a_data, b)
        solver.update(q=self._q, A=a_data, b=b)
        solution = solver.solve()
        x = solution.x
        if solution.status not in _USABLE or not all(map(math.isfinite, x)):
            return None
        return np.array(x[:2]) / scale, max(x[2], 0.0)

    def _new_solver(self, m: int, a_data: np.ndarray, b: np.ndarray) -> clarabel.DefaultSolver:
        """A solver for m rows, equilibrated on the stand-in problem, cached with the buffers."""
        stand_in_a, stand_in_b = _constant_parts(m)
        stand_in_a[:m] = stand_in_a[m + 2 : 2 * m + 2] = 1.0
        stand_in_b[: m + 4] = 1.0
        a = sparse.csc_matrix((stand_in_a, *_structure(m)), shape=(m + N_FIXED_ROWS, 3))
        q = np.array([0.0, 0.0, self._q[2]])
        cones = [clarabel.NonnegativeConeT(m + N_FIXED_ROWS)]
        solver = clarabel.DefaultSolver(self._p, q, a, stand_in_b, cones, self._settings)
        self._cache[m] = (solver, a_data, b)
        return solver


def _constant_parts(m: int) -> tuple[np.ndarray, np.ndarray]:
    """A's values and b with the entries that never change filled in."""
    a_data = np.empty(3 * m + N_FIXED_ROWS)
    a_data[m : m + 2] = [1.0, -1.0]
    a_data[2 * m + 2 : 2 * m + 4] = [1.0, -1.0]
    a_data[2 * m + 4 :] = -1.0
    b = np.zeros(m + N_FIXED_ROWS)
    return a_data, b


def _structure(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices and column pointers of A for m constraint rows (dense u columns)."""
    rows = np.arange(m)
    indices = np.concatenate([rows, [m, m + 2], rows, [m + 1, m + 3], rows, [m + 4]])
    indptr = np.array([0, m + 2, 2 * m + 4, 3 * m + 5])
    return indices.astype(np.int64), indptr.astype(np.int64)
