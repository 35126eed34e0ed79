"""Fixed-step integration of the plant at the control period.

`Ros2` is the two-stage, second-order, L-stable Rosenbrock-W method of Verwer, Spee, Blom and
Hundsdorfer (SIAM J. Sci. Comput. 20, 1999): linearly implicit (one factorisation and two solves a
step, no Newton iteration) and of second order with any matrix in place of the Jacobian, so a lagged
finite-difference Jacobian serves, refreshed every `jacobian_interval` steps and whenever the
model's `jacobian_key` changes. A step guard retries a step whose error estimate is too large with a
fresh Jacobian, then splits it. The method's equations and why it suits the stiff rubber contact:
docs/numerics.md, "The ROS2 step".
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
_SQRT_EPS = np.sqrt(np.finfo(float).eps)

Rhs = Callable[[float, Sequence[float]], Sequence[float]]


class Ros2:
    """Fixed-step ROS2 with a lagged finite-difference Jacobian and a step guard (see `step`).

    scales: typical magnitude of each state component, for the difference increments and the guard.
    guard_tolerance: relative size of the step's error estimate (in units of |y| + scales) above
    which a step is retried with a fresh Jacobian, then split.
    zero_columns: indices of state components the right-hand side does not read (the plant's wheel
    angle): their Jacobian columns are zero, so the difference quotients skip them.
    list_rhs: the right-hand side takes the state as a list of plain floats (the plant's does), not
    only as an array: the step then makes no array of it but for the solves.
    """

    def __init__(self, scales: Sequence[float], jacobian_interval: int = 10,
                 jacobian_key: Callable[[], object] | None = None, guard_tolerance: float = 0.05,
                 max_split_depth: int = 8, zero_columns: Sequence[int] = (), list_rhs: bool = False):
        if jacobian_interval < 1:
            raise ValueError(f'jacobian_interval must be >= 1, got {jacobian_interval!r}')
        self.scales = np.asarray(scales, dtype=float)
        self.zero_columns = frozenset(int(j) for j in zero_columns)
        self.jacobian_interval = jacobian_interval
        self.jacobian_key = jacobian_key
        self.list_rhs = list_rhs
        self._key = None
        self.rhs_calls = 0
        self.jacobians = 0
        self.guard_tolerance = guard_tolerance
        self.max_split_depth = max_split_depth
        self.splits = 0
        self._jac = None
        self._inverses: dict[float, np.ndarray] = {}
        self._age = 0
        self._guard_floor = None  # (guard_tolerance, scales * guard_tolerance)

    def reset(self) -> None:
        """Forget the Jacobian (after a discontinuity the caller knows of)."""
        self._jac = None

    def _jacobian(self, fun: Rhs, t: float, y: np.ndarray, f0: np.ndarray) -> np.ndarray:
        n = y.size
        jac = np.zeros((n, n))
        increments = _SQRT_EPS * np.maximum(np.abs(y), self.scales)
        columns = [j for j in range(n) if j not in self.zero_columns]
        for j in columns:
            shifted = y.copy()
            shifted[j] += increments[j]
            jac[:, j] = (np.asarray(fun(t, shifted)) - f0) / increments[j]
        self.rhs_calls += len(columns)
        self.jacobians += 1
        return jac

    def _refresh(self, fun: Rhs, t: float, y: np.ndarray, f0: np.ndarray, key) -> None:
        self._key = key
        self._jac = self._jacobian(fun, t, y, f0)
        self._inverses = {}
        self._age = 0

    def _inverse(self, h: float) -> np.ndarray:
        inverse = self._inverses.get(h)
        if inverse is None:
            inverse = self._inverses[h] = np.linalg.inv(np.eye(self._jac.shape[0]) - GAMMA * h * self._jac)
        return inverse

    def _attempt(self, fun: Rhs, t: float, y: list, h: float, f0: np.ndarray):
        """One ROS2 step and whether it passes the guard: the error estimate, the scaled difference
        from the first-order linearly implicit Euler solution y + h k1, at most 1 in every component
        (a component that is not finite fails it).

        The vector arithmetic is on plain float lists (9 components: numpy's per-call cost would be
        most of the step), the two solves on numpy; the results are those of the array expressions
        ``y + h (1.5 k1 + 0.5 k2)`` and ``|0.5 h (k1 + k2)| / (floor + guard |y_new|)``, operation
        for operation."""
        inverse = self._inverses.get(h)
        if inverse is None:
            inverse = self._inverse(h)
        k1 = (inverse @ f0).tolist()
        stage = [yi + h * ki for yi, ki in zip(y, k1)]
        f1 = _as_list(fun(t + h, stage if self.list_rhs else np.array(stage)))
        self.rhs_calls += 1
        k2 = (inverse @ np.array([a - 2.0 * b for a, b in zip(f1, k1)])).tolist()
        y_new = [yi + h * (1.5 * a + 0.5 * b) for yi, a, b in zip(y, k1, k2)]
        guard = self.guard_tolerance
        if self._guard_floor is None or self._guard_floor[0] != guard:
            self._guard_floor = (guard, (self.scales * guard).tolist())
        half = 0.5 * h
        for a, b, yi, floor in zip(k1, k2, y_new, self._guard_floor[1]):
            if not abs(half * (a + b)) / (floor + guard * abs(yi)) <= 1.0:
                return y_new, False
        return y_new, True

    def step(self, fun: Rhs, t: float, y, h: float) -> np.ndarray:
        """Advance y from t by h.

        The step is taken whole unless its error estimate exceeds the guard tolerance - which it
        does not in smooth going, but does where a lagged Jacobian meets a sudden change (a slip
        starting, a contact made): then the Jacobian is refreshed and the step retried, and if it is
        still too large the step is split in halves (at most `max_split_depth` times). So the
        method is fixed-step where it can be, and never lets a stale linearisation blow up.
        """
        return np.array(self.step_values(fun, t, _as_list(y), h))

    def step_values(self, fun: Rhs, t: float, y: list, h: float, depth: int = 0) -> list:
        """`step` on a list of plain floats, giving one: the same numbers without the array."""
        y_array = np.array(y)
        f0 = np.asarray(fun(t, y if self.list_rhs else y_array), dtype=float)
        self.rhs_calls += 1
        key = self.jacobian_key() if self.jacobian_key is not None else None
        fresh = self._jac is None or self._age >= self.jacobian_interval or key != self._key
        if fresh:
            self._refresh(fun, t, y_array, f0, key)
        self._age += 1
        y_new, passed = self._attempt(fun, t, y, h, f0)
        if passed:
            return y_new
        if not fresh:
            self._refresh(fun, t, y_array, f0, key)
            y_new, passed = self._attempt(fun, t, y, h, f0)
            if passed:
                return y_new
        if depth >= self.max_split_depth:
            return y_new
        self.splits += 1
        half = 0.5 * h
        middle = self.step_values(fun, t, y, half, depth + 1)
        return self.step_values(fun, t + half, middle, half, depth + 1)


def _as_list(values) -> list:
    """A vector as a list of plain floats (numpy scalars would make the list arithmetic slow)."""
    tolist = getattr(values, 'tolist', None)
    return tolist() if tolist is not None else [float(value) for value in values]
