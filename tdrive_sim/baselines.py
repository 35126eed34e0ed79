"""Baselines the benchmarks hold the device's controller and detector against; they live in the lab,
not on the device, and their parameters are their own."""
from __future__ import annotations

from dataclasses import dataclass

from tdrive_control.controller import ControllerParams, ControlStatus, PreloadController
from tdrive_control.detector import Detection, Reading, paper_stage
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import TABLE1_E_STAR
from tdrive_control.model.regimes import Regime
from tdrive_control.parameters import param


class ConstantPreloadController(PreloadController):
    """The same loop (equilibrium feedforward, preload feedback, limits) holding one preload target
    in every regime: what a drive without a regime detector would do."""

    def __init__(self, preload: float, params: ControllerParams | None = None):
        self.constant_preload = preload
        super().__init__(params)

    def preload_target(self, regime: Regime, speed: float, beta: float,
                       floor: float = 0.0) -> tuple[float, ControlStatus]:
        return self.constant_preload, ControlStatus.OK


@dataclass(frozen=True)
class ThresholdParams:
    """The plain classifier's thresholds: the stage detector's on-thresholds, and two of its own."""

    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'wheel radius R (for the wheel surface speed)')
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, "the model's E* for d_flat(F)")
    contact_on: float = param(0.8, 'N', 0.0, 1e3, 'preload above which the wheel is loaded')
    moving_on: float = param(0.55e-3, 'm/s', 0.0, 1.0, 'rolling speed above which the wheel moves')
    slip_ratio_on: float = param(0.35, '1', 0.0, 100.0, 'slip ratio of a slide')
    step_enter: float = param(0.045, '1', 0.0, 1.0, '|residual| above step_enter d_flat: a step')


class ThresholdClassifier:
    """The plain alternative to the stage detector: raw readings, on-thresholds only, no filter,
    hysteresis, dwell, damping correction or learning."""

    def __init__(self, params: ThresholdParams | None = None):
        self.params = params or ThresholdParams()
        self.contact = HertzContact(e_star=self.params.contact_modulus, radius=self.params.wheel_radius)
        self.steps_crossed = 0
        self._in_step = False

    def update(self, reading: Reading) -> Detection:
        p = self.params
        surface = reading.wheel_velocity * p.wheel_radius
        rolling = 0.5 * (abs(surface) + abs(reading.axial_velocity))
        flat = float(self.contact.depth(reading.preload))
        residual = reading.embedment - flat
        if reading.preload < p.contact_on:
            regime = Regime.UNLOADED
        elif rolling < p.moving_on:
            regime = Regime.STATIC
        elif abs(surface - reading.axial_velocity) / max(rolling, 1e-4) > p.slip_ratio_on:
            regime = Regime.SLIDING
        elif abs(residual) > p.step_enter * flat:
            regime = Regime.TRANSITIONAL_ROLLING
        else:
            regime = Regime.STEADY_ROLLING
        if regime is Regime.TRANSITIONAL_ROLLING:
            self._in_step = True
        elif self._in_step and regime is Regime.STEADY_ROLLING:
            self._in_step = False
            self.steps_crossed += 1
        return Detection(reading.stamp, regime, paper_stage(regime, self.steps_crossed), 1.0)
