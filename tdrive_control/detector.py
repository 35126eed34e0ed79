"""Friction-regime detection from the prototype's sensors alone (the paper's stages 1-6).

`StageDetector.update(reading)` classifies every sensor sample, in stamp order, into one of the
five regimes, with the paper's stage number, a confidence and the features it used. It knows the
device's model (the Hertz law, the friction laws, the relaxation length, the rubber's Zener
constants), never where the steps are, and learns online what differs: the contact's stiffness
and damping while the preload comes up at rest (`device_modulus`, `damping_time`), the embedment
ratio while rolling. Decisions in the truth's order (unloaded, sliding, static, then the step state
machine or steady rolling), each with hysteresis and a dwell. The features, the calibration, the
step machine and each threshold's reason: docs/detector.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from tdrive_control.interfaces import IDENTIFICATION_KEYS
from tdrive_control.model.contact import HertzContact
import dataclasses

from tdrive_control.model.friction import TABLE1_E_STAR, FrictionLaw, RubberModel
from tdrive_control.model.regimes import PAPER_STAGES, Regime
from tdrive_control.parameters import param
from tdrive_control.wall import FootTracker, wall_height

_RUBBER = RubberModel()
MODEL_DAMPING_TIME = (_RUBBER.modulus_ratio - 1.0) * _RUBBER.relaxation_time
"""The model rubber's Kelvin-Voigt time (s): the Zener model's (G_0 - G_inf) tau / G_inf."""
LAW_GRID = 0.005
"""Relative step of the grid the detector's friction law is rebuilt on (E*, relaxation time)."""
SHARE_SCALE = 0.01
"""Confidence scale of the step share: 1 % of the force (about five times its noise after the filters)."""


STEP_EXIT_LAW = (0.8501, -6.59, 0.312, 14.37, 5.144, -0.7634, -1.778, 15.67, 13.29, 0.2991, 6.014, 1.118, -40.43,
                 -20.72, -19.34)
"""`step_exit_law`'s default: the fit of `tdrive bench exit` (docs/bench/exit.md)."""


def exit_law_terms(k: float, e: float, m: float, f: float) -> tuple[float, ...]:
    """The terms `step_exit_law` weighs: 1, the four features, and their products and squares.

    k: the step's height over the depth at the foot (capped at 1.2: a step lower than the rubber is deep
    leaves the stretch behind the foot in reach); e: the entry excess; m: 1 - the approach's lowest
    embedment ratio; f: the ratio at the foot less 1 (`StageDetector._exit_travel`)."""
    v = (min(k, 1.2), e, m, f)
    return (1.0, *v, *(v[i] * v[j] for i in range(4) for j in range(i, 4)))


@dataclass(frozen=True)
class DetectorParams:
    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'wheel radius R (for the wheel surface speed)')
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, "the model's E* for d_flat(F)")
    filter_time: float = param(0.003, 's', 0.0, 1.0, 'low-pass time constant of every channel')
    rate_filter_time: float = param(0.015, 's', 0.0, 1.0, 'smoothing of the embedment rate (damping correction)')
    dwell_time: float = param(0.002, 's', 0.0, 1.0, 'a new regime must persist this long to be published')
    contact_on: float = param(0.8, 'N', 0.0, 1e3, 'preload above which the wheel is loaded')
    contact_off: float = param(0.4, 'N', 0.0, 1e3, 'preload below which it is unloaded again')
    moving_on: float = param(0.55e-3, 'm/s', 0.0, 1.0, 'rolling or axial speed above which the wheel moves')
    moving_off: float = param(0.45e-3, 'm/s', 0.0, 1.0, 'rolling and axial speed below which it stands')
    relaxation_length: float = param(0.009, 'm', 1e-5, 0.1, "the model's tangential relaxation length sigma")
    damping_time: float = param(MODEL_DAMPING_TIME, 's', 0.0, 10.0,
                                "the model rubber's Kelvin-Voigt time, until identified from the loading")
    still_speed: float = param(2e-4, 'm/s', 1e-6, 1.0,
                               'rolling speed half-way from the static to the rolling friction law')
    sliding_slip_ratio: float = param(0.5, '1', 1e-3, 100.0,
                                      'slip ratio half-way from the rolling to the sliding friction law')
    slip_deadband: float = param(6e-5, 'm/s', 0.0, 1.0, 'slip speed taken as noise (3 sigma of the filtered slip)')
    slip_on: float = param(0.9, '1', 0.0, 1.0, 'share of q_sat at which the contact slides')
    slip_off: float = param(0.8, '1', 0.0, 1.0, 'share of q_sat below which it holds again')
    step_share_on: float = param(0.03, '1', 0.0, 1.0, 'step approach: share of the force off the flat wall')
    step_share_off: float = param(0.01, '1', 0.0, 1.0,
                                  'share back below this (at least noise_band times its measured noise): the '
                                  'approach may be abandoned')
    step_entry_noise: float = param(4.0, '1', 0.0, 100.0,
                                    'the approach starts at step_share_on, or at this many of the share\'s '
                                    'measured noise if that is higher (a noise spike at a low rate or on soft '
                                    'rubber is no step: 3e-5 of the samples)')
    noise_band: float = param(3.0, '1', 0.0, 100.0,
                              'the share\'s noise bands (abandon share, ratio learning band) are at least '
                              'this many of its measured noise')
    noise_time: float = param(1.0, 's', 1e-3, 100.0,
                              'the features\' noise is averaged over this much steady rolling (spread about '
                              'their mean over a tenth of it)')
    step_entry_time: float = param(0.005, 's', 0.0, 1.0,
                                   'the approach starts once the share has stayed above its threshold this long '
                                   '(on a slow rise the share\'s first crossing is early by its noise over its slope)')
    step_leave_ratio: float = param(1.03, '1', 1.0, 10.0,
                                    'embedment ratio of the edge under the wheel (20 times the ratio\'s noise '
                                    'above 1; the edge lifts it to 1.15 at a 2 mm step, 1.5 at 6 mm)')
    arm_length: float = param(0.145, 'm', 0.02, 1.0,
                              'drive arm length, pivot to hub (the hub height from the arm angle)')
    foot_window: float = param(0.003, 'm', 1e-5, 0.1,
                               'travel over which the wall height\'s slope is fitted to find a step\'s foot')
    foot_arm_slope: float = param(0.1, '1', 0.0, 10.0,
                                  'the foot is looked for once the wall under the wheel falls this steeply (a '
                                  'corner; the flat wall\'s noise gives under 0.01)')
    step_exit_law: tuple = param(STEP_EXIT_LAW, '1', -1000.0, 1000.0,
                                 'travel past the foot after which the step is left, in half-widths sqrt(R d): '
                                 'these coefficients times exit_law_terms of the step\'s four features (a '
                                 'quadratic; fitted by tdrive bench exit, docs/detector.md)')
    step_correction_limit: float = param(0.3, '1', 0.0, 10.0,
                                         'no step approach while the damping correction exceeds this share')
    step_abort_travel: float = param(0.001, 'm', 0.0, 1.0, 'travel near flat after which an approach is abandoned')
    learn_band: float = param(0.006, '1', 0.0, 1.0,
                              'ratio learning after calibration: only within this of 1 (at least noise_band '
                              'times the ratio\'s measured noise)')
    identification_depth: float = param(0.5, '1', 0.0, 1.0,
                                        'loading fit used once its depths span this share of the deepest')
    calibration_time: float = param(1.0, 's', 1e-3, 100.0,
                                    'learning of the embedment ratio: free over this much steady rolling '
                                    '(time constant a fifth of it), then gated (time constant twice it)')

    def check(self) -> None:
        from tdrive_control.parameters import ParameterError
        for on, off in (('contact_on', 'contact_off'), ('moving_on', 'moving_off'), ('slip_on', 'slip_off'),
                        ('step_share_on', 'step_share_off')):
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


@dataclass(frozen=True)
class StepGeometry:
    """What a step showed the detector of itself, once its foot was passed (m unless stated)."""

    foot: float
    """Travel at which the wheel passed the foot."""
    height: float
    """The wall's fall from the approach to the foot: the step's height."""
    depth: float
    """The embedment at the foot."""
    entry_excess: float
    """(Travel from the approach to the foot, less a sharp foot's from its first touch) / height (1)."""
    approach_low: float
    """The lowest embedment ratio of the approach (1)."""
    foot_ratio: float
    """The embedment ratio at the foot (1)."""
    exit_travel: float
    """Travel past the foot after which the step is left."""


def paper_stage(regime: Regime, steps_crossed: int) -> int:
    """The paper's stage of a regime: steady rolling is stage 4 before the first step crossed, 6 after."""
    stages = PAPER_STAGES[regime]
    return stages[-1] if (regime is Regime.STEADY_ROLLING and steps_crossed) else stages[0]


def _margin(value: float, threshold: float, scale: float | None = None) -> float:
    """Confidence from the distance to the deciding threshold: 0.5 at it, towards 1 far from it
    (distance measured in `scale`, by default the threshold itself)."""
    scale = max(abs(threshold) if scale is None else scale, 1e-12)
    return 0.5 + 0.5 * math.tanh(abs(value - threshold) / scale)


class NoiseLevel:
    """The running noise of one feature: its spread about its own mean (over a tenth of `time`), as a
    root mean square over `time` (weighted from the first update on, so it holds from the start). Zero
    until the second update; the caller decides when it updates (steady rolling, where the features
    sit still)."""

    def __init__(self):
        self._mean: float | None = None
        self._square = 0.0
        self._weight = 0.0

    def update(self, value: float, dt: float, time: float) -> None:
        if self._mean is None:
            self._mean = value
            return
        self._mean += (value - self._mean) * (1.0 - math.exp(-10.0 * dt / time))
        gain = 1.0 - math.exp(-dt / time)
        self._square += ((value - self._mean) ** 2 - self._square) * gain
        self._weight += (1.0 - self._weight) * gain

    @property
    def sigma(self) -> float:
        return math.sqrt(self._square / self._weight) if self._weight > 0.0 else 0.0


class StageDetector:
    """The regime classifier; `update(reading)` once per sample, in stamp order."""

    APPROACH, LEAVING = 'approach', 'leaving'

    def __init__(self, params: DetectorParams | None = None):
        self.set_params(params or DetectorParams())
        self.reset()

    def set_params(self, params: DetectorParams) -> None:
        """New parameters at run time, keeping what was learned and the state (as the controller's)."""
        self.params = params
        self.contact = HertzContact(e_star=params.contact_modulus, radius=params.wheel_radius)
        self.rubber = RubberModel(e_star=params.contact_modulus)
        self._law_key: tuple | None = None
        self._law_value: FrictionLaw | None = None
        if hasattr(self, '_foot'):  # a step being crossed keeps its fit
            self._foot.window, self._foot.arm_slope = params.foot_window, params.foot_arm_slope

    def reset(self) -> None:
        self._last_stamp: float | None = None
        self._filtered: dict[str, float] = {}
        self._gains: dict[float, tuple[float, float]] = {}
        """The filter gain last used for each time constant, with its period."""
        self._previous_embedment: float | None = None
        self.embedment_rate = 0.0
        self.ratio = 1.0
        self.damping = None
        """Identified Kelvin-Voigt time tau_c (s); None until identified (the parameter's value holds)."""
        self._fit = [0.0] * 5  # sums of the loading fit: xx11, xx12, xx22, xy1, xy2
        self._fit_depths = [math.inf, 0.0]
        self.identified = False
        self.rolled = False
        self.rolling_time = 0.0
        self.deflection = 0.0
        self.regime = Regime.UNLOADED
        self._candidate = Regime.UNLOADED
        self._candidate_since = 0.0
        self.step_phase: str | None = None
        self.step_armed = True
        """False after a loss of contact or a slide until the ratio reads a flat wall again."""
        self._abort_travel = 0.0
        self._entry_time = 0.0
        self.travel = 0.0
        """Axial travel since the start (m), the step geometry's coordinate."""
        self._wall_level = 0.0
        """The wall height while rolling steadily (low-passed over a tenth of noise_time), the level a step
        starts from."""
        self._foot = FootTracker(self.params.foot_window, self.params.foot_arm_slope)
        self.step: StepGeometry | None = None
        """What the last step crossed showed of its geometry (None until a foot is found)."""
        self._approach_start = (0.0, 0.0, 0.0)
        """Travel, embedment and wall level where the approach started."""
        self._leaving_start = 0.0
        self._exit_at = math.inf
        self._approach_low = 1.0
        """The lowest embedment ratio of the approach: how much of the load the face took on the way in."""
        self.steps_crossed = 0
        self.share_noise = NoiseLevel()
        """The measured noise of the step share, from steady rolling: the sensors' noise after the filters
        grows as the rate falls (twice at 250 Hz what it is at 1 kHz) and with softer rubber."""

    def band(self, floor: float, noise: NoiseLevel, scale: float = 1.0) -> float:
        """A noise band: `floor`, or `noise_band` times the measured noise (times `scale`) if larger."""
        return max(floor, self.params.noise_band * noise.sigma * scale)

    # --- features ----------------------------------------------------------------------------
    def _filter(self, name: str, value: float, dt: float, tau: float | None = None) -> float:
        tau = self.params.filter_time if tau is None else tau
        previous = self._filtered.get(name)
        if previous is None or tau <= 0.0:
            self._filtered[name] = value
        else:
            last = self._gains.get(tau)
            if last is not None and last[0] == dt:
                gain = last[1]  # the period repeats: one exp per time constant and period, not per channel
            else:
                gain = 1.0 - math.exp(-dt / tau)
                self._gains[tau] = (dt, gain)
            self._filtered[name] = previous + (value - previous) * gain
        return self._filtered[name]

    @property
    def damping_time(self) -> float:
        return self.params.damping_time if self.damping is None else self.damping

    def flat_depth(self, force: float) -> float:
        """The model's flat-wall Hertz depth at `force` (m)."""
        return (max(force, 0.0) / self.contact.coefficient) ** (2.0 / 3.0)

    def features(self, reading: Reading, dt: float) -> dict[str, float]:
        p = self.params
        surface = self._filter('surface', reading.wheel_velocity * p.wheel_radius, dt)
        axial = self._filter('axial', reading.axial_velocity, dt)
        preload = self._filter('preload', reading.preload, dt)
        embedment = self._filter('embedment', reading.embedment, dt)
        # the step features: force, embedment and embedment rate smoothed alike (the rate needs the
        # smoothing; the same on all three keeps them in step, so a preload change does not read as
        # a step while the rate lags it)
        slow = p.rate_filter_time
        force_s = self._filter('preload_s', preload, dt, slow)
        depth_s = self._filter('embedment_s', embedment, dt, slow)
        if self._previous_embedment is not None and dt > 0.0:
            self.embedment_rate = (depth_s - self._previous_embedment) / dt
        self._previous_embedment = depth_s
        rolling = 0.5 * (abs(surface) + abs(axial))
        # elastic part of the contact force (Kelvin-Voigt correction, module docstring)
        correction = 1.5 * self.damping_time * self.embedment_rate / max(depth_s, 1e-9)
        damping_factor = min(max(1.0 + correction, 0.2), 5.0)
        elastic = force_s / damping_factor if force_s > 0.0 else 0.0
        flat = self.flat_depth(elastic)
        rho = depth_s / (self.ratio * flat) if flat > 0.0 else 1.0
        share = 1.0 - max(rho, 0.0) ** 1.5
        # creep against saturation, with the device's stiffness
        slip = surface - axial
        slip_used = math.copysign(max(abs(slip) - p.slip_deadband, 0.0), slip)
        used, q_sat = self._creep(slip_used, rolling, preload, dt)
        return {'preload': preload, 'rolling_speed': rolling, 'creep_used': used, 'embedment': embedment,
                'flat_depth': flat, 'residual': depth_s - self.ratio * flat, 'ratio': self.ratio,
                'axial_speed': axial, 'slip_speed': slip, 'elastic_force': elastic, 'smoothed_embedment': depth_s,
                'smoothed_preload': force_s,
                'embedment_rate': self.embedment_rate, 'embedment_ratio': rho, 'step_share': share,
                'saturation_deflection': q_sat, 'damping_time': self.damping_time, 'damping_correction': correction,
                'wall_height': wall_height(p.arm_length, reading.arm_angle, reading.embedment)}

    def device_modulus(self) -> float:
        """The device's E* implied by the learned embedment ratio: d = c d_flat with d ~ E*^(-2/3)."""
        return self.params.contact_modulus * max(self.ratio, 1e-6) ** -1.5

    def _creep(self, slip: float, rolling: float, force: float, dt: float) -> tuple[float, float]:
        """Advance the deflection estimate; (|q| / q_sat, q_sat)."""
        p = self.params
        sigma = p.relaxation_length
        if force <= 0.0:
            self.deflection = 0.0
            return 0.0, 0.0
        rubber = self.rubber
        e_star = self.device_modulus()
        depth = self.ratio * self.flat_depth(force)  # the device's flat-wall depth at this force
        a2 = p.wheel_radius * depth
        pressure = force / (math.pi * a2)
        relaxation_time = self.damping_time / max(rubber.modulus_ratio - 1.0, 1e-9)
        mu_static, mu_sliding, mu_rolling, _ = self._law(e_star, relaxation_time).coefficients(pressure, 0.0, slip)
        w_roll = rolling * rolling / (rolling * rolling + p.still_speed ** 2)
        slip_ratio = abs(slip) / max(rolling, 1e-5)
        w_slide = slip_ratio ** 2 / (slip_ratio ** 2 + p.sliding_slip_ratio ** 2)
        mu = (1.0 - w_slide) * ((1.0 - w_roll) * mu_static + w_roll * mu_rolling) + w_slide * mu_sliding
        g = e_star * (1.0 - rubber.poisson) / 2.0
        saturation = 3.0 * (4.0 - 3.0 * rubber.poisson) * mu * force / (32.0 * g * a2)
        q_sat = sigma * saturation
        q = self.deflection
        used = min(abs(q) / q_sat, 1.0)
        q += dt * (slip - rolling * q / sigma - abs(slip) * q * used ** 4 / q_sat)
        self.deflection = q = min(max(q, -q_sat), q_sat)
        return abs(q) / q_sat, q_sat

    def _law(self, e_star: float, relaxation_time: float) -> FrictionLaw:
        """The model's friction law with the device's identified E* and relaxation time, each on a grid
        of 0.5 % steps (as the controller rounds its beliefs): the identification moves E* a little
        every sample, and a new law every sample would cost more than the rest of the detector."""
        key = (round(math.log(e_star) / LAW_GRID), round(math.log(max(relaxation_time, 1e-12)) / LAW_GRID))
        if key != self._law_key:
            self._law_key = key
            self._law_value = FrictionLaw(dataclasses.replace(self.rubber, e_star=math.exp(key[0] * LAW_GRID),
                                                              relaxation_time=math.exp(key[1] * LAW_GRID)),
                                          self.params.wheel_radius)
        return self._law_value

    # --- calibration ---------------------------------------------------------------------------
    def _identify(self, f: dict[str, float]) -> None:
        """Loading at rest: accumulate the least-squares fit of F = A d^1.5 + B 1.5 d^0.5 d_dot."""
        d, force = f['smoothed_embedment'], f['smoothed_preload']
        if d <= 0.0 or force <= self.params.contact_on:
            return
        x1, x2 = d ** 1.5, 1.5 * math.sqrt(d) * self.embedment_rate
        w = 1.0  # the preload sensor's noise is absolute: ordinary least squares
        s = self._fit
        s[0] += w * x1 * x1
        s[1] += w * x1 * x2
        s[2] += w * x2 * x2
        s[3] += w * x1 * force
        s[4] += w * x2 * force
        self._fit_depths[0] = min(self._fit_depths[0], d)
        self._fit_depths[1] = max(self._fit_depths[1], d)
        low, high = self._fit_depths
        if high - low < self.params.identification_depth * high:
            return
        det = s[0] * s[2] - s[1] * s[1]
        if det <= 1e-9 * s[0] * s[2] or s[0] <= 0.0:
            a, b = s[3] / s[0], None  # no rate excitation: the stiffness alone
        else:
            a = (s[3] * s[2] - s[4] * s[1]) / det
            b = (s[0] * s[4] - s[1] * s[3]) / det
        if a <= 0.0:
            return
        self.ratio = (self.contact.coefficient / a) ** (2.0 / 3.0)
        if b is not None:
            self.damping = min(max(b / a, 0.0), 10.0 * self.params.damping_time + 1e-3)
        self.identified = True

    def _learn(self, f: dict[str, float], dt: float) -> None:
        p = self.params
        if f['flat_depth'] <= 0.0:
            return
        if self.regime is Regime.STATIC and not self.rolled:
            self._identify(f)
            return
        if self.regime is not Regime.STEADY_ROLLING or self.step_phase is not None:
            return
        learning = self.rolling_time < p.calibration_time
        self.rolling_time += dt
        self.share_noise.update(f['step_share'], dt, p.noise_time)
        measured = f['smoothed_embedment'] / f['flat_depth']
        # rho's noise is the share's over 1.5 (share = 1 - rho^1.5)
        if learning or abs(measured / self.ratio - 1.0) < self.band(p.learn_band, self.share_noise, 1.0 / 1.5):
            tau = 0.2 * p.calibration_time if learning else 2.0 * p.calibration_time
            self.ratio += (measured - self.ratio) * (1.0 - math.exp(-dt / tau))

    # --- decisions -----------------------------------------------------------------------------
    def _step(self, f: dict[str, float], dt: float) -> bool:
        """Advance the step state machine (module docstring); True while a step is being crossed."""
        p = self.params
        rho, share, wall = f['embedment_ratio'], f['step_share'], f['wall_height']
        share_off = self.band(p.step_share_off, self.share_noise)
        if not self.step_armed and abs(share) < share_off:
            self.step_armed = True
        if self.step_phase is None:
            self._wall_level = self._filter('wall_level', wall, dt, 0.1 * p.noise_time)
            share_on = max(p.step_share_on, p.step_entry_noise * self.share_noise.sigma)
            if (self.step_armed and self.rolling_time >= p.calibration_time and share > share_on
                    and abs(f['damping_correction']) < p.step_correction_limit):
                self._entry_time += dt
                if self._entry_time >= p.step_entry_time - 1e-12:
                    self.step_phase, self._abort_travel, self._approach_low = self.APPROACH, 0.0, rho
                    self._approach_start = (self.travel, f['smoothed_embedment'], self._wall_level)
                    self._foot.start(self.travel, self._wall_level)
                    self._exit_at = math.inf
            else:
                self._entry_time = 0.0
            return self.step_phase is not None
        self._entry_time = 0.0
        depth = f['smoothed_embedment']
        foot = self._foot.update(self.travel, wall, p.wheel_radius - depth)
        if foot is not None and not math.isfinite(self._exit_at):
            self._exit_at = foot + self._exit_travel(foot, depth, rho)
        if self.step_phase == self.APPROACH:
            self._approach_low = min(self._approach_low, rho)
            if rho > p.step_leave_ratio:
                self.step_phase, self._leaving_start = self.LEAVING, self.travel
            elif abs(share) < share_off:
                self._abort_travel += abs(f['axial_speed']) * dt
                if self._abort_travel > p.step_abort_travel:
                    self.step_phase = None
        else:
            if foot is None and self.travel - self._leaving_start > 1.5 * math.sqrt(p.wheel_radius * depth):
                # no foot seen in the wall height (a corner too shallow or a trace too noisy): the corner
                # lifts rho near the foot, so a half-width and a half past that the foot is behind
                self._exit_at = self.travel
            if self.travel >= self._exit_at:
                self.step_phase = None
                self.steps_crossed += 1
        return self.step_phase is not None

    def _exit_travel(self, foot: float, depth: float, ratio: float) -> float:
        """Travel past the foot after which the step is left (m), and the step's geometry (`step`).

        ``step_exit_law . exit_law_terms(k, e, m, f)`` half-widths sqrt(R d), with d the depth at the foot,
        k = h / d the step's height h (the wall's fall from the approach to the foot)
        over it, e = (travel from the approach to the foot - D) / h the entry excess, D the travel from the
        first touch of a sharp foot (sqrt(R^2 - (R - d_0 - h)^2), d_0 the depth at the approach) to the
        foot, m = 1 - rho_min how far the face's load pulled the ratio down on the way in, and f = rho - 1
        at the foot, how much of the window behind the foot the face still fills. The truth's step share
        falls below 3 % when the face and the wall behind the foot leave the contact window: k says whether
        the stretch behind is still in reach (a step lower than the rubber is deep), e, m and f how far the
        face leans back towards the wheel (docs/detector.md, "The step's foot")."""
        p = self.params
        start, start_depth, start_level = self._approach_start
        height = max(start_level - self._foot.level, 1e-4)
        radius = p.wheel_radius
        touch = math.sqrt(max(radius ** 2 - (radius - start_depth - height) ** 2, 0.0))
        excess = (foot - start - touch) / height
        terms = exit_law_terms(height / max(depth, 1e-6), excess, 1.0 - min(self._approach_low, 1.0), ratio - 1.0)
        law = sum(c * t for c, t in zip(p.step_exit_law, terms))
        half_width = math.sqrt(radius * max(depth, 0.0))
        self.step = StepGeometry(foot, height, depth, excess, self._approach_low, ratio, max(law, 0.0) * half_width)
        return self.step.exit_travel

    def _classify(self, f: dict[str, float], dt: float) -> tuple[Regime, float]:
        p = self.params
        regime = self.regime
        loaded = regime is not Regime.UNLOADED
        if f['preload'] < (p.contact_off if loaded else p.contact_on):
            self.step_phase, self.step_armed = None, False
            self.deflection = 0.0
            return Regime.UNLOADED, _margin(f['preload'], p.contact_on)
        sliding = regime is Regime.SLIDING
        if f['creep_used'] >= (p.slip_off if sliding else p.slip_on):
            self.step_armed = False
            return Regime.SLIDING, _margin(f['creep_used'], p.slip_on, 1.0 - p.slip_off)
        moving = regime in (Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING, Regime.SLIDING)
        speed = max(f['rolling_speed'], abs(f['axial_speed']))
        if speed < (p.moving_off if moving else p.moving_on):
            return Regime.STATIC, _margin(speed, p.moving_on)
        motion = _margin(speed, p.moving_on)
        if self._step(f, dt):
            if self.step_phase == self.APPROACH:
                confidence = _margin(f['step_share'], p.step_share_on, SHARE_SCALE)
            elif math.isfinite(self._exit_at):
                confidence = _margin(self.travel, self._exit_at, max(self.step.exit_travel, 1e-4))
            else:
                confidence = 0.5
            return Regime.TRANSITIONAL_ROLLING, min(confidence, motion)
        return Regime.STEADY_ROLLING, min(_margin(f['step_share'], p.step_share_on, SHARE_SCALE), motion)

    def update(self, reading: Reading) -> Detection:
        p = self.params
        dt = 0.0 if self._last_stamp is None else max(reading.stamp - self._last_stamp, 0.0)
        self._last_stamp = reading.stamp
        f = self.features(reading, dt)
        self.travel += f['axial_speed'] * dt
        candidate, confidence = self._classify(f, dt)
        if candidate != self._candidate:
            self._candidate, self._candidate_since = candidate, reading.stamp
        if candidate != self.regime and reading.stamp - self._candidate_since >= p.dwell_time - 1e-12:
            self.regime = candidate
        if self.regime in (Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING):
            self.rolled = True
        self._learn(f, dt)
        if self.regime != candidate:
            confidence = 0.5
        f['ratio'] = self.ratio
        f['device_modulus'] = self.device_modulus()
        return Detection(reading.stamp, self.regime, paper_stage(self.regime, self.steps_crossed), confidence, f)


DECISION_FEATURES = ('preload', 'creep_used', 'rolling_speed', 'axial_speed', 'step_share', 'embedment_ratio')
"""The features the regime is decided on (`StageDetector._classify`), in the order it tests them."""
REGIME_FEATURE_SETS = {'identification': IDENTIFICATION_KEYS, 'decision': DECISION_FEATURES + IDENTIFICATION_KEYS}
"""The features a regime message carries, by the stage_detector node's `features` (all: every one of
the detection, in its order); identification is what the controller takes."""
