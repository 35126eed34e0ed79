"""Baselines the benchmarks hold the device's controller against; they live in the lab, not on it."""
from __future__ import annotations

from tdrive_control.controller import ControllerParams, ControlStatus, PreloadController
from tdrive_control.model.regimes import Regime


class ConstantPreloadController(PreloadController):
    """The same loop (equilibrium feedforward, preload feedback, limits) holding one preload target
    in every regime: what a drive without a regime detector would do."""

    def __init__(self, preload: float, params: ControllerParams | None = None):
        self.constant_preload = preload
        super().__init__(params)

    def preload_target(self, regime: Regime, speed: float, beta: float,
                       floor: float = 0.0) -> tuple[float, ControlStatus]:
        return self.constant_preload, ControlStatus.OK
