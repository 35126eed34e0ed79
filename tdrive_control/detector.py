"""Friction-regime detection from the prototype's sensors alone (MODEL.md section 2).

Features, each from readings only (first-order low-pass filtered over `filter_time`):

- contact: the measured radial preload F;
- motion: the rolling speed ``(|Omega R| + |v|) / 2`` from wheel spin and axial speed;
- gross slip: the contact's creep estimated from the slip history with the model's relaxation-length
  law, ``dq/dt = (Omega R - v) - v_roll q / sigma``, against the creep at which eq. 32 says the
  adhesion zone vanishes, ``s_sat = 3 (4 - 3 nu) mu F / (32 G a^2)`` (mu the model's rolling
  coefficient at the measured preload): the contact slides when |q| / sigma reaches s_sat. The
  kinematic slip ratio alone would call every spin-up a slide, since the contact's elastic
  deflection takes up the first slip;
- the step: the embedment residual ``r = d - c d_flat(F)``, where d_flat(F) is the Hertz depth the
  model gives for the measured preload on a flat wall and c a ratio learned online while rolling
  steadily (it absorbs a device whose rubber differs from the model's). On a flat wall r is noise. As
  the wheel meets a step its load spreads onto the step and the deepest compression falls below the
  flat-wall value (r < 0); as it rolls over the edge the compression swings above it (r > 0) and
  decays as the wheel settles on the next stage's wall. A step crossing is that sequence, followed
  by a state machine: approach (r below -step_enter d_flat), leaving (r above +step_exit d_flat after
  an approach), done when r falls back below +step_exit d_flat.

Decisions go through hysteresis (separate on and off thresholds) and a dwell time (a new regime must
persist before it is published), so the output does not chatter on noise. `ThresholdClassifier`
is the plain alternative: the same features, raw readings, on-thresholds only, no state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import TABLE1_E_STAR, RubberModel, friction_coefficient_at_preload
from tdrive_control.model.regimes import PAPER_STAGES, Regime
from tdrive_control.parameters import param


@dataclass(frozen=True)
class DetectorParams:
    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'wheel radius R (for the wheel surface speed)')
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, "the model's E* for d_flat(F)")
    filter_time: float = param(0.004, 's', 0.0, 1.0, 'low-pass time constant of every feature')
    dwell_time: float = param(0.003, 's', 0.0, 1.0, 'a new regime must persist this long to be published')
    contact_on: float = param(0.8, 'N', 0.0, 1e3, 'preload above which the wheel is loaded')
    contact_off: float = param(0.4, 'N', 0.0, 1e3, 'preload below which it is unloaded again')
    moving_on: float = param(0.6e-3, 'm/s', 0.0, 1.0, 'rolling speed above which the wheel moves')
    moving_off: float = param(0.4e-3, 'm/s', 0.0, 1.0, 'rolling speed below which it stands')
    relaxation_length: float = param(0.009, 'm', 1e-5, 0.1, "the model's tangential relaxation length sigma")
    slip_on: float = param(0.95, '1', 0.0, 1.0, 'share of s_sat at which the contact slides')
    slip_off: float = param(0.85, '1', 0.0, 1.0, 'share of s_sat below which it holds again')
    slip_ratio_on: float = param(0.35, '1', 0.0, 100.0, 'threshold classifier: slip ratio of a slide')
    step_enter: float = param(0.045, '1', 0.0, 1.0, 'step approach: residual below -step_enter d_flat')
    step_exit: float = param(0.08, '1', 0.0, 1.0, 'step left: residual back below +step_exit d_flat')
    calibration_time: float = param(1.0, 's', 1e-3, 100.0,
                                    'learning of the embedment ratio: free over this much steady rolling '
                                    '(time constant a fifth of it), then gated with this time constant')

    def check(self) -> None:
        from tdrive_control.parameters import ParameterError
        for on, off in (('contact_on', 'contact_off'), ('moving_on', 'moving_off'), ('slip_on', 'slip_off')):
            if getattr(self, off) > getattr(self, on):
                raise ParameterError(f'{off}: must not exceed {on} ({getattr(self, on):g}), got {getattr(self, off)!r}')


@dataclass(frozen=True)
class Reading:
    """The sensor values the detector uses (SI units), one sample."""

    stamp: float
    axial_velocity: float
    wheel_velocity: float
    arm_angle: float
    embedment: float
    preload: float


@dataclass(frozen=True)
class Detection:
    stamp: float
    regime: Regime
    stage: int
    confidence: float
    features: dict = field(default_factory=dict)


def _stage(regime: Regime, steps_crossed: int) -> int:
    stages = PAPER_STAGES[regime]
    return stages[-1] if (regime is Regime.STEADY_ROLLING and steps_crossed) else stages[0]


def _margin(value: float, threshold: float) -> float:
    """Confidence from the distance to the deciding threshold, 0.5 at it, towards 1 far from it."""
    scale = max(abs(threshold), 1e-12)
    return 0.5 + 0.5 * math.tanh(abs(value - threshold) / scale)


class StageDetector:
    """The regime classifier; `update(reading)` once per sample, in stamp order."""

    APPROACH, LEAVING = 'approach', 'leaving'

    def __init__(self, params: DetectorParams | None = None):
        self.params = params or DetectorParams()
        self.contact = HertzContact(e_star=self.params.contact_modulus, radius=self.params.wheel_radius)
        self.rubber = RubberModel(e_star=self.params.contact_modulus)
        self.reset()

    def reset(self) -> None:
        self._last_stamp: float | None = None
        self._filtered: dict[str, float] = {}
        self.ratio = 1.0
        self.rolling_time = 0.0
        self.deflection = 0.0
        self.regime = Regime.UNLOADED
        self._candidate = Regime.UNLOADED
        self._candidate_since = 0.0
        self.step_phase: str | None = None
        self.steps_crossed = 0

    def _filter(self, name: str, value: float, dt: float) -> float:
        tau = self.params.filter_time
        previous = self._filtered.get(name)
        if previous is None or tau <= 0.0:
            self._filtered[name] = value
        else:
            self._filtered[name] = previous + (value - previous) * (1.0 - math.exp(-dt / tau))
        return self._filtered[name]

    def features(self, reading: Reading, dt: float) -> dict[str, float]:
        p = self.params
        surface = self._filter('surface', reading.wheel_velocity * p.wheel_radius, dt)
        axial = self._filter('axial', reading.axial_velocity, dt)
        preload = self._filter('preload', reading.preload, dt)
        embedment = self._filter('embedment', reading.embedment, dt)
        rolling = 0.5 * (abs(surface) + abs(axial))
        flat = float(self.contact.depth(preload))
        sigma = p.relaxation_length
        if preload > 0.0:
            mu = float(friction_coefficient_at_preload(Regime.STEADY_ROLLING, preload=preload, contact=self.contact,
                                                       rubber=self.rubber, speed=rolling))
            a2 = p.wheel_radius * flat
            saturation = 3.0 * (4.0 - 3.0 * self.rubber.poisson) * mu * preload / (32.0 * self.rubber.shear_modulus * a2)
        else:
            saturation = 0.0
        limit = sigma * saturation
        self.deflection += dt * ((surface - axial) - rolling * self.deflection / sigma)
        self.deflection = min(max(self.deflection, -limit), limit)
        used = abs(self.deflection) / limit if limit > 0.0 else 0.0
        return {'preload': preload, 'rolling_speed': rolling, 'creep_used': used, 'embedment': embedment,
                'flat_depth': flat, 'residual': embedment - self.ratio * flat}

    def _step_regime(self, residual: float, flat: float) -> bool:
        """Advance the step state machine; True while a step is being crossed. It starts only once
        the embedment ratio has been learned (the residual means nothing before)."""
        p = self.params
        if self.step_phase is None:
            if self.rolling_time >= p.calibration_time and residual < -p.step_enter * flat:
                self.step_phase = self.APPROACH
        elif self.step_phase == self.APPROACH:
            if residual > p.step_exit * flat:
                self.step_phase = self.LEAVING
        elif residual < p.step_exit * flat:
            self.step_phase = None
            self.steps_crossed += 1
        return self.step_phase is not None

    def _classify(self, f: dict[str, float]) -> tuple[Regime, float]:
        p = self.params
        loaded = self.regime is not Regime.UNLOADED
        if f['preload'] < (p.contact_off if loaded else p.contact_on):
            self.step_phase = None
            return Regime.UNLOADED, _margin(f['preload'], p.contact_on)
        moving = self.regime not in (Regime.UNLOADED, Regime.STATIC)
        if f['rolling_speed'] < (p.moving_off if moving else p.moving_on):
            return Regime.STATIC, _margin(f['rolling_speed'], p.moving_on)
        sliding = self.regime is Regime.SLIDING
        if f['creep_used'] >= (p.slip_off if sliding else p.slip_on):
            return Regime.SLIDING, _margin(f['creep_used'], p.slip_on)
        if self._step_regime(f['residual'], f['flat_depth']):
            return Regime.TRANSITIONAL_ROLLING, _margin(f['residual'], 0.0) if f['flat_depth'] > 0 else 0.5
        return Regime.STEADY_ROLLING, _margin(f['creep_used'], p.slip_on)

    def update(self, reading: Reading) -> Detection:
        p = self.params
        dt = 0.0 if self._last_stamp is None else max(reading.stamp - self._last_stamp, 0.0)
        self._last_stamp = reading.stamp
        f = self.features(reading, dt)
        candidate, confidence = self._classify(f)
        if candidate != self._candidate:
            self._candidate, self._candidate_since = candidate, reading.stamp
        if candidate != self.regime and reading.stamp - self._candidate_since >= p.dwell_time - 1e-12:
            self.regime = candidate
        # Learn the device's embedment-preload ratio on the flat wall (see module docstring): freely
        # over the first calibration_time of steady rolling (a deployment starts on a stretch of one
        # stage's wall), then only where the residual is well inside the step threshold, so that an
        # approaching step is not learned away. Not at rest: loading, the preload carries the
        # rubber's damping force and the ratio would be wrong.
        if self.regime is Regime.STEADY_ROLLING and f['flat_depth'] > 0.0 and self.step_phase is None:
            learning = self.rolling_time < p.calibration_time
            self.rolling_time += dt
            if learning or abs(f['residual']) < 0.5 * p.step_enter * f['flat_depth']:
                gain = 1.0 - math.exp(-dt / (0.2 * p.calibration_time if learning else p.calibration_time))
                self.ratio += (f['embedment'] / f['flat_depth'] - self.ratio) * gain
        if self.regime != candidate:
            confidence = 0.5
        f['ratio'] = self.ratio
        return Detection(reading.stamp, self.regime, _stage(self.regime, self.steps_crossed), confidence, f)


class ThresholdClassifier:
    """The plain alternative: raw readings, on-thresholds only, no hysteresis, dwell or learning."""

    def __init__(self, params: DetectorParams | None = None):
        self.params = params or DetectorParams()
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
        return Detection(reading.stamp, regime, _stage(regime, self.steps_crossed), 1.0)
