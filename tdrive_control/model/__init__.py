"""The paper's model, pure Python (numpy/scipy, no rclpy): Hertz contact, the friction law of each
regime, and the radial-preload equilibrium with its inverse (docs/model.md)."""
from tdrive_control.model.equilibrium import (
    InfeasibleEquilibrium,
    minimum_thrust,
    radial_preload,
    radial_preload_coupled,
    required_thrust,
)
from tdrive_control.model.regimes import PAPER_STAGES, REGIMES, Regime, regime_of_stage

__all__ = ['PAPER_STAGES', 'REGIMES', 'Regime', 'regime_of_stage']
__all__ += ['InfeasibleEquilibrium', 'minimum_thrust', 'radial_preload', 'radial_preload_coupled',
            'required_thrust']
