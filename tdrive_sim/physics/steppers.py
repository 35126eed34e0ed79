"""The plant's integrators by name (`STEPPERS`, as scipy's `METHODS`): each advances the state by one
control period with the thrust held, and counts its work.

- ``ros2``: the fixed-step Rosenbrock-W method (`integrators.Ros2`), the plant's default.
- ``RK45`` ... ``LSODA``: `scipy.integrate.solve_ivp` restarted every tick (its history lost each time).
- ``LSODA-carried``: one `scipy.integrate.ode` LSODA carried across the ticks, the held thrust changed
  between calls; each tick is a critical time (LSODA's itask 4, tcrit = the tick's end, as scipy's own
  `LSODA` solver sets it), so no evaluation reaches past the tick with the old thrust.
- ``BDF-carried``, ``Radau-carried``: one solve_ivp `OdeSolver` stepped across the ticks, its
  `t_bound` moved to each tick's end (the solvers clip their steps to it), history and Jacobian kept;
  Radau's derivative at the tick's start evaluated again with the tick's input.

`reset` is for a discontinuity the caller knows of (the drive's set point jumping): ROS2 forgets its
Jacobian, the carried solvers start again from the current state. docs/numerics.md has the figures.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import BDF, Radau, ode, solve_ivp

from tdrive_sim.physics.integrators import Ros2, Rhs


@dataclass(frozen=True)
class StepperOptions:
    """What a stepper may need; each reads its own (scipy's solvers the tolerances, ROS2 the rest)."""

    scales: Sequence[float]
    """Typical magnitude of each state component."""
    rtol: float = 1e-6
    atol: Sequence[float] | float | None = None
    """None: scales x 1e-6."""
    jacobian_interval: int = 20
    jacobian_key: Callable[[], object] | None = None
    zero_columns: Sequence[int] = ()
    list_rhs: bool = False
    """The rhs takes the state as a list of plain floats (see `integrators.Ros2`)."""

    @property
    def absolute(self) -> np.ndarray:
        return np.asarray(self.scales, dtype=float) * 1e-6 if self.atol is None else np.asarray(self.atol)


class Ros2Stepper(Ros2):
    """`Ros2` taking one fixed step a tick."""

    def __init__(self, options: StepperOptions):
        super().__init__(options.scales, options.jacobian_interval, jacobian_key=options.jacobian_key,
                         zero_columns=options.zero_columns, list_rhs=options.list_rhs)

    def advance(self, fun: Rhs, t: float, y: list, h: float) -> list:
        return self.step_values(fun, t, y, h)


class _Counted:
    """The counters every stepper has, and the rhs of the current tick behind a fixed callable."""

    def __init__(self):
        self.rhs_calls = self.jacobians = self.splits = 0
        self._fun: Rhs | None = None

    def _call(self, t, y):
        self.rhs_calls += 1
        return self._fun(t, y)


class RestartedIvp(_Counted):
    """`solve_ivp` from the tick's start to its end, every tick anew."""

    def __init__(self, method: str, options: StepperOptions):
        super().__init__()
        self.method, self.rtol, self.atol = method, options.rtol, options.absolute

    def advance(self, fun: Rhs, t: float, y: list, h: float) -> list:
        self._fun = fun
        result = solve_ivp(self._call, (t, t + h), y, method=self.method, rtol=self.rtol, atol=self.atol)
        self.jacobians += int(result.njev)
        if not result.success:
            raise ArithmeticError(result.message)
        return result.y[:, -1].tolist()

    def reset(self) -> None:
        """Nothing is carried from one tick to the next."""


class CarriedLsoda(_Counted):
    """One LSODA (`scipy.integrate.ode`) across the ticks, a critical time at each tick's end."""

    ITASK_TO_TCRIT = 4
    """LSODA's itask: the solution at tout, never stepping past tcrit (its rwork[0])."""

    def __init__(self, options: StepperOptions):
        super().__init__()
        self.rtol, self.atol = options.rtol, options.absolute
        self._solver = None
        self._earlier_jacobians = 0
        """Jacobians of the solvers before the current one (LSODA counts its own from each start)."""

    def advance(self, fun: Rhs, t: float, y: list, h: float) -> list:
        self._fun = fun
        if self._solver is None or not _continues(self._solver.t, self._solver.y, t, y):
            self.reset()
            self._solver = ode(self._call).set_integrator('lsoda', rtol=self.rtol, atol=self.atol, nsteps=100_000)
            self._solver.set_initial_value(y, t)
            self._solver._integrator.call_args[2] = self.ITASK_TO_TCRIT
        integrator = self._solver._integrator
        integrator.rwork[0] = t + h
        result = self._solver.integrate(t + h)
        if not self._solver.successful():
            self.reset()
            raise ArithmeticError(f'LSODA failed between t = {t:.6f} s and {t + h:.6f} s')
        self.jacobians = self._earlier_jacobians + int(integrator.iwork[12])  # LSODA's NJE
        return result.tolist()

    def reset(self) -> None:
        self._earlier_jacobians = self.jacobians
        self._solver = None


class CarriedIvp(_Counted):
    """A solve_ivp `OdeSolver` (BDF or Radau) stepped across the ticks, `t_bound` at each tick's end."""

    def __init__(self, solver_class, options: StepperOptions):
        super().__init__()
        self.solver_class, self.rtol, self.atol = solver_class, options.rtol, options.absolute
        self._solver = None
        self._earlier_jacobians = 0

    def advance(self, fun: Rhs, t: float, y: list, h: float) -> list:
        self._fun = fun
        solver = self._solver
        if solver is None or not _continues(solver.t, solver.y, t, y):
            self.reset()
            solver = self._solver = self.solver_class(self._call, t, np.array(y), t + h, rtol=self.rtol,
                                                      atol=self.atol)
        elif hasattr(solver, 'f'):
            # Radau keeps the derivative at its step's start: evaluated again with this tick's input
            solver.f = solver.fun(t, solver.y)
        solver.t_bound, solver.status = t + h, 'running'
        while solver.t < t + h:
            message = solver.step()
            if solver.status == 'failed':
                self.reset()
                raise ArithmeticError(message)
        self.jacobians = self._earlier_jacobians + solver.njev
        return solver.y.tolist()

    def reset(self) -> None:
        self._earlier_jacobians = self.jacobians
        self._solver = None


def _continues(solver_time: float, solver_state: np.ndarray, t: float, y: list) -> bool:
    """The caller's tick starts where the solver stands (to rounding of the tick's time)."""
    return abs(solver_time - t) <= 1e-9 * max(1.0, abs(t)) and solver_state.tolist() == y


STEPPERS: dict[str, Callable[[StepperOptions], object]] = {
    'ros2': Ros2Stepper,
    **{method: partial(RestartedIvp, method) for method in ('RK45', 'DOP853', 'Radau', 'BDF', 'LSODA')},
    'LSODA-carried': CarriedLsoda,
    'BDF-carried': partial(CarriedIvp, BDF),
    'Radau-carried': partial(CarriedIvp, Radau),
}
"""Name -> the stepper's constructor, taking `StepperOptions`."""
