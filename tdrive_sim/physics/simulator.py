"""The plant stepped at the control period: what the plant node and the offline loop drive.

`PlantSimulator.step(thrust_command)` advances the plant by one control period with the thrust
command held (zero-order hold), with one of `steppers.STEPPERS`: the fixed-step ROS2 method or, for
comparison, a scipy solver restarted every tick or carried across the ticks. It never raises and never
lets a NaN out: a step whose result is not finite leaves the last finite state in place and sets
`failure`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tdrive_control.model.regimes import Regime
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.plant import OMEGA, THETA, THRUST, V, X, Observation, PlantModel
from tdrive_sim.physics.sensors import SensorModel, SensorParams, SensorSample
from tdrive_sim.physics.steppers import STEPPERS, StepperOptions

STATE_SCALES = (1e-3, 1e-3, 1.0, 0.1, 1e-3, 1e-3, 1.0, 1e-4, 0.1)
"""Typical magnitude of each state, for the finite-difference Jacobian's increments."""

INTEGRATORS = tuple(STEPPERS)
_STAGES = {Regime.UNLOADED: 1, Regime.STATIC: 2, Regime.SLIDING: 3, Regime.TRANSITIONAL_ROLLING: 5}
"""The paper's stage of each regime that has one stage (steady rolling is 4 or 6, see `Truth.stage`)."""


class Truth(NamedTuple):
    """Ground truth of one sample, for scoring only (never read by the control nodes)."""

    stamp: float
    regime: Regime
    stage: int
    """The paper's stage number (1-6): steady rolling is 4 before the wheel got over the first step
    (its centre past the step's edge), 6 after."""
    position: float
    velocity: float
    preload: float
    normal_force: float
    traction: float
    mu: float
    thrust: float
    embedment: float
    torque_saturated: bool


class PlantSimulator:
    def __init__(self, plant: PlantParams, sensors: SensorParams | None = None, *, period: float = 1e-3,
                 integrator: str = 'ros2', substeps: int = 1, jacobian_interval: int = 20,
                 rtol: float = 1e-6, atol: float | None = None):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f'period must be a finite number of seconds > 0, got {period!r}')
        self.model = PlantModel(plant)
        self.sensor_model = SensorModel(sensors or SensorParams(noise=False))
        self.period = period
        self.integrator = integrator
        self.substeps = substeps
        # the plant's right-hand side never reads the wheel angle: its Jacobian column is zero
        self.stepper = STEPPERS[integrator](StepperOptions(
            STATE_SCALES, rtol, atol, jacobian_interval, jacobian_key=lambda: self.model.jacobian_key,
            zero_columns=(THETA,), list_rhs=True))
        self.time = 0.0
        self.ticks = 0
        self.state = self.model.initial_state()
        self.thrust_command = 0.0
        self.failure: str | None = None
        self.transitions_done = 0
        self._edges = self.model.params.step_edges if self.model.params.step_height > 0.0 else ()
        self._observation: Observation | None = None

    @property
    def state(self) -> np.ndarray:
        """The plant's state vector, in the order of `plant.STATE_NAMES`."""
        return self._state

    @state.setter
    def state(self, values) -> None:
        self._state = np.array(values, dtype=float)
        self._values = self._state.tolist()  # the same as plain floats, for the step and the observation

    @property
    def deployed(self) -> bool:
        return not self.model.drive_enabled

    @property
    def rhs_calls(self) -> int:
        return self.stepper.rhs_calls

    def hold_drive(self, hold: bool) -> None:
        """Stop the drive (speed set point zero) while `hold`; resume the scene's profile after."""
        if hold != self.model.drive_held:
            self.model.drive_held = hold
            self.stepper.reset()  # the set point jumps: a lagged Jacobian or a history no longer describes the step

    def _advance(self, command: float) -> list[float]:
        model = self.model

        def fun(t, s):
            return model.rhs(t, s, command)
        y, sub = self._values, self.period / self.substeps
        for k in range(self.substeps):
            y = self.stepper.advance(fun, self.time + k * sub, y, sub)
        return y

    def step(self, thrust_command: float) -> None:
        """Advance one control period with the thrust command held. Non-finite commands are the
        caller's to reject; here they count as zero thrust, so nothing non-finite enters the state."""
        if self.failure is not None:
            return
        command = float(thrust_command) if math.isfinite(thrust_command) else 0.0
        self.thrust_command = command
        try:
            with np.errstate(all='ignore'):
                new_state = self._advance(command)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
            new_state, reason = None, f'integration failed at t = {self.time:.4f} s: {error}'
        else:
            reason = f'state not finite at t = {self.time + self.period:.4f} s'
        if new_state is None or not all(map(math.isfinite, new_state)):
            self.failure = reason
            return
        self._values, self._state = new_state, np.array(new_state)
        self.ticks += 1
        self.time = self.ticks * self.period
        self._observation = None
        x = new_state[X]
        if self.model.drive_enabled and x >= self.model.params.travel:
            self.model.drive_enabled = False  # deployment complete: the speed set point returns to zero
            self.stepper.reset()
        # steps the wheel has got over (its centre past the edge), not merely tried: a wheel that
        # falls back from a step is not in the next stage
        while self.transitions_done < len(self._edges) and x > self._edges[self.transitions_done]:
            self.transitions_done += 1

    def observation(self) -> Observation:
        if self._observation is None:
            self._observation = self.model.observe(self.time, self._values)
        return self._observation

    def sensors(self) -> SensorSample:
        o, s = self.observation(), self._values
        return self.sensor_model.read(self.time, (s[X], s[V], s[THETA], s[OMEGA], o.arm_angle, o.embedment,
                                                  o.preload))

    def truth(self) -> Truth:
        o, s = self.observation(), self._values
        stage = _STAGES.get(o.regime, 6 if self.transitions_done else 4)
        return Truth(self.time, o.regime, stage, s[X], s[V], o.preload, o.normal_force, o.traction,
                     o.mu, s[THRUST], o.embedment, o.torque_saturated)
