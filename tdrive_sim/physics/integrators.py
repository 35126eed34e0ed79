"""Fixed-step integration of the plant at the control period.

`Ros2` is the two-stage, second-order, L-stable Rosenbrock-W method of Verwer, Spee, Blom and
Hundsdorfer (SIAM J. Sci. Comput. 20, 1999), gamma = 1 + 1/sqrt(2):

    (I - gamma h A) k1 = f(t, y)
    (I - gamma h A) k2 = f(t + h, y + h k1) - 2 k1
    y_next = y + h (3/2 k1 + 1/2 k2)

Why this method: the rubber contact makes the plant stiff (its fastest modes are thousands per
second, the motion of interest seconds long), so an explicit method is held to tiny steps by
stability; an implicit one needs Newton iterations. A Rosenbrock method is linearly implicit (one LU
factorisation and two solves a step, no iteration), and as a W-method it keeps its order for any
matrix A, not only the exact Jacobian: A is a finite-difference Jacobian refreshed every
`jacobian_interval` steps, and at once when the model's `jacobian_key` changes - a cheap label of
the state's stiff structure (contacts made or lost, stops touched, the contact sliding, the normal
force grown or shrunk by a fifth), since a stale Jacobian across such a change no longer damps the
stiff modes and the step would blow up.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)

Rhs = Callable[[float, Sequence[float]], Sequence[float]]


class Ros2:
    """Fixed-step ROS2 with a lagged finite-difference Jacobian.

    scales: typical magnitude of each state component, for the difference increments.
    """

    def __init__(self, scales: Sequence[float], jacobian_interval: int = 10,
                 jacobian_key: Callable[[], object] | None = None):
        if jacobian_interval < 1:
            raise ValueError(f'jacobian_interval must be >= 1, got {jacobian_interval!r}')
        self.scales = np.asarray(scales, dtype=float)
        self.jacobian_interval = jacobian_interval
        self.jacobian_key = jacobian_key
        self._key = None
        self.rhs_calls = 0
        self.jacobians = 0
        self._inverse = None
        self._inverse_h = None
        self._age = 0

    def reset(self) -> None:
        """Forget the Jacobian (after a discontinuity the caller knows of)."""
        self._inverse = None

    def _jacobian(self, fun: Rhs, t: float, y: np.ndarray, f0: np.ndarray) -> np.ndarray:
        n = y.size
        jac = np.empty((n, n))
        increments = np.sqrt(np.finfo(float).eps) * np.maximum(np.abs(y), self.scales)
        for j in range(n):
            shifted = y.copy()
            shifted[j] += increments[j]
            jac[:, j] = (np.asarray(fun(t, shifted)) - f0) / increments[j]
        self.rhs_calls += n
        self.jacobians += 1
        return jac

    def step(self, fun: Rhs, t: float, y: np.ndarray, h: float) -> np.ndarray:
        f0 = np.asarray(fun(t, y))
        self.rhs_calls += 1
        key = self.jacobian_key() if self.jacobian_key is not None else None
        if (self._inverse is None or self._age >= self.jacobian_interval or self._inverse_h != h
                or key != self._key):
            self._key = key
            jac = self._jacobian(fun, t, y, f0)
            self._inverse = np.linalg.inv(np.eye(y.size) - GAMMA * h * jac)
            self._inverse_h = h
            self._age = 0
        self._age += 1
        k1 = self._inverse @ f0
        f1 = np.asarray(fun(t + h, y + h * k1))
        self.rhs_calls += 1
        k2 = self._inverse @ (f1 - 2.0 * k1)
        return y + h * (1.5 * k1 + 0.5 * k2)
