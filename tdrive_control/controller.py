"""Preload control with the paper's model: the thrust that keeps a traction margin in every regime.

Each sample, from the detected regime and the readings:

1. The traction the wheel must transmit, D: its share of the load, the moving mass's weight where
   there is gravity, and the rolling resistance of eq. 40.
2. The radial preload that transmits D with the margin m (`traction_margin`), using the model's
   combined friction coefficient of the regime (eq. 44-47) at that preload (eq. 55's coupling, solved
   by a bracketed root finder):
   - static and rolling on a wall: ``mu(F) F = m D``;
   - sliding: the same with the sliding coefficient (the contact must get its grip back);
   - transitional rolling over a step whose reaction leans back by beta:
     ``F (mu cos(beta) - sin(beta)) = m D``, and no more than the drive's torque can roll over the
     step: ``(D + F sin(beta)) / cos(beta) <= torque_max / R / jam_margin``.
   It is bounded to [preload_min, preload_max]; preload_max keeps the embedment under
   `embedment_max` through the model's Hertz law.
3. The thrust for that preload from the model's inverse equilibrium (eq. 50 on a wall, eq. 54 over a
   step), with alpha from the arm angle, the arm's return spring as F_t at the clamping angle gamma,
   the arm's weight as F_gz, and the friction the contact actually transmits (D over the preload) as
   eq. 49's coefficient.
4. A PI correction on the measured preload, a rate limit and the thrust limits.

The target rises at once when the regime asks for more grip, but falls by at most
`preload_release_rate_max`: the preload that carried the wheel over a step is let go over a couple
of seconds, while the wheel settles on the next tube and the regime may still flip back. Limiting
the target, not the command, keeps the PI correction tracking it (a release-limited command would
run past the falling target and undershoot it). A jam limit at a step acts at once.

In a transition, beta follows the model of the step: it rises and falls as ``beta_max sin(pi s / L)``
with s the axial travel since the transition was detected and L the transit length (the inclination
of the reaction itself is not observable from these sensors: the displacement sensor reads the
deepest compression, not the contact's direction), and gamma is the arm's rotation since the
transition began. The demand follows the stage: the load falls by `stage_load_ratio` at each
transition completed. After a slip (the wheel sliding once it had rolled, or the carriage running back) every preload target is
raised by `slip_boost`, a factor that relaxes back to 1 over `slip_boost_decay` of slip-free running:
the controller learns grip back where the device has less friction or more load than its model.

Safe on bad input: a non-finite reading or a stale one holds the last safe thrust; an infeasible
equilibrium is reported and the last thrust held - never a NaN command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from tdrive_control.model.contact import HertzContact
from tdrive_control.model.equilibrium import InfeasibleEquilibrium, required_thrust
from tdrive_control.model.friction import TABLE1_E_STAR, RubberModel, friction_coefficient_at_preload
from tdrive_control.model.regimes import Regime
from tdrive_control.parameters import ParameterError, param

DEG = math.pi / 180.0


@dataclass(frozen=True)
class ControllerParams:
    # --- what the controller knows of the device (its model; the device may differ) -------------
    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'wheel radius R')
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, 'model E* (Table 1 fit)')
    load: float = param(60.0, 'N', 0.0, 1e5, 'axial load on the device')
    load_share: float = param(1.0 / 6.0, '1', 0.0, 1.0, "this wheel's share of the load")
    stage_load_ratio: float = param(0.8, '1', 0.0, 1.0, 'load of each next stage over the previous one')
    moving_mass: float = param(0.5, 'kg', 0.0, 1e3, 'axially moving mass carried by this wheel')
    arm_mass: float = param(0.1, 'kg', 0.0, 10.0, 'arm and wheel mass (F_gz of eq. 48)')
    gravity: float = param(9.81, 'm/s^2', -100.0, 100.0, 'gravity along -x; 0 in orbit')
    arm_length: float = param(0.145, 'm', 0.02, 1.0, 'drive arm length')
    arm_angle_nominal: float = param(30 * DEG, 'rad', 0.0, 80 * DEG, 'arm angle at hub height 0')
    thrust_angle: float = param(15 * DEG, 'rad', 0.0, 80 * DEG, 'alpha at the nominal arm angle')
    hub_retracted: float = param(-0.010, 'm', -0.2, 0.0, 'hub height with the rod retracted')
    return_stiffness: float = param(200.0, 'N/m', 0.0, 1e5, 'arm return spring')
    return_preload: float = param(1.0, 'N', 0.0, 100.0, 'return spring force, rod retracted')
    motor_torque_max: float = param(1.0, 'N m', 0.0, 100.0, 'drive torque limit at the wheel')
    thrust_max: float = param(120.0, 'N', 0.0, 1e5, 'largest thrust of the preload motor')
    relaxation_time: float = param(0.05, 's', 1e-7, 10.0, 'rubber relaxation time (eq. 40)')
    # --- the control law -------------------------------------------------------------------------
    traction_margin: float = param(1.9, '1', 1.0, 10.0, 'available over needed traction')
    jam_margin: float = param(1.3, '1', 1.0, 10.0, 'torque limit over the torque a step needs')
    engage_preload: float = param(30.0, 'N', 0.0, 1e4, 'preload target before the wheel moves')
    preload_min: float = param(10.0, 'N', 0.0, 1e4, 'lowest preload target (keeps the contact)')
    embedment_max: float = param(0.006, 'm', 1e-4, 0.05, 'deepest embedment allowed (over-compression)')
    step_inclination: float = param(14 * DEG, 'rad', 0.0, 80 * DEG,
                                    "largest inclination beta of the contact's reaction over a step (the model "
                                    "of the step: a 60 deg face enveloped by the 25 mm wheel)")
    step_transit: float = param(0.021, 'm', 1e-4, 1.0, 'axial travel from the start to the end of a transition')
    slip_boost: float = param(1.15, '1', 1.0, 10.0, 'preload factor added after each slip (grip learned back)')
    slip_boost_max: float = param(1.8, '1', 1.0, 10.0, 'largest accumulated slip factor')
    slip_boost_decay: float = param(20.0, 's', 0.1, 1e4, 'time constant of the slip factor back to 1')
    backslide_speed: float = param(2e-3, 'm/s', 1e-5, 1.0,
                                   'the carriage running back faster than this is a slip too (the wheel may roll '
                                   'back with it, not slide)')
    feedback_gain: float = param(0.5, '1', 0.0, 100.0, 'proportional gain on the preload error (N/N)')
    integral_time: float = param(0.2, 's', 1e-3, 100.0, 'integral time of the preload correction')
    thrust_rate_max: float = param(400.0, 'N/s', 1.0, 1e6, 'largest rate of change of the command')
    preload_release_rate_max: float = param(7.5, 'N/s', 0.01, 1e6,
                                            'largest rate at which the preload target falls')
    stale_timeout: float = param(0.05, 's', 1e-3, 10.0, 'a reading older than this is stale')
    regime_wait: float = param(0.0, 's', 0.0, 1.0,
                               "node: wait up to this long (wall time) for the regime of a sample's own stamp "
                               'before using the latest one (0: never wait; lockstep runs wait, to be deterministic)')

    def check(self) -> None:
        if self.slip_boost > self.slip_boost_max:
            raise ParameterError(f'slip_boost: must not exceed slip_boost_max ({self.slip_boost_max:g}), '
                                 f'got {self.slip_boost!r}')


@dataclass(frozen=True)
class ControlInput:
    stamp: float
    regime: Regime
    axial_position: float
    axial_velocity: float
    arm_angle: float
    embedment: float
    preload: float


@dataclass(frozen=True)
class Command:
    stamp: float
    thrust: float
    preload_target: float
    mu: float
    beta: float
    gamma: float
    demand: float
    status: str
    """'ok', 'held: <reason>' (bad or stale input, infeasible equilibrium), 'limited: <which>'."""


class PreloadController:
    def __init__(self, params: ControllerParams | None = None):
        self.reset()
        self.set_params(params or ControllerParams())

    def set_params(self, params: ControllerParams) -> None:
        """New parameters at run time (gains, margins, the device model), keeping the loop's state."""
        self.params = params
        self.contact = HertzContact(e_star=params.contact_modulus, radius=params.wheel_radius)
        self.rubber = RubberModel(e_star=params.contact_modulus, relaxation_time=params.relaxation_time)
        self.preload_max = float(self.contact.force(params.embedment_max))
        self.pivot_height = -params.arm_length * math.sin(params.arm_angle_nominal)
        self._targets = {}

    def reset(self) -> None:
        self.thrust = 0.0
        self.integral = 0.0
        self.last_stamp: float | None = None
        self.stage_index = 0
        """Transitions completed: the stage of the tube the wheel is in (0 = the first)."""
        self._targets: dict[tuple, tuple[float, str]] = {}
        self.boost = 1.0
        self._rolled = False
        self._slipping = False
        self._last_regime: Regime | None = None
        self._transition_start: tuple[float, float] | None = None
        self._last_target = 0.0

    # --- the model ---------------------------------------------------------------------------------
    def demand(self, preload: float, speed: float) -> float:
        p = self.params
        rolling = 0.75 * abs(speed) * p.relaxation_time / p.wheel_radius * preload
        load = p.load * p.load_share * p.stage_load_ratio ** self.stage_index
        return load + p.moving_mass * p.gravity + rolling

    def mu(self, regime: Regime, preload: float, speed: float) -> float:
        return float(friction_coefficient_at_preload(regime, preload=max(preload, 1e-3), contact=self.contact,
                                                     rubber=self.rubber, speed=speed, slip_speed=speed))

    def preload_target(self, regime: Regime, speed: float, beta: float, floor: float = 0.0) -> tuple[float, str]:
        """The preload that carries the demand with the margin (see module docstring), and a note;
        at least `floor` (the release limit), unless the drive's torque at a step needs less."""
        p = self.params
        if regime is Regime.UNLOADED:
            return max(p.engage_preload, floor), 'engaging'
        law = Regime.STEADY_ROLLING if regime is Regime.STATIC else regime
        transitional = regime is Regime.TRANSITIONAL_ROLLING
        # The root depends on the speed only through the small rolling-resistance term, and beta varies
        # slowly: solved once per 0.1 mm/s of speed and 1 mrad of beta, and remembered.
        key = (law, self.stage_index, round(speed, 4), round(beta, 3) if transitional else 0.0)
        cached = self._targets.get(key)
        if cached is None:
            cached = self._targets[key] = self._carrying_preload(law, key[2], key[3])
        target, note = cached
        high = self.preload_max
        if regime is Regime.STATIC:
            target = max(target, p.engage_preload)
        target = max(min(target * self.boost, high), floor)
        if transitional and beta > 0.0:
            # the drive must roll the wheel over the step: (D(F) + F sin b) / cos b <= torque / R / jam_margin,
            # with D(F) = D0 + rho F linear in the preload (rho: the rolling resistance of eq. 40)
            base = self.demand(0.0, speed)
            rho = self.demand(1.0, speed) - base
            torque_room = p.motor_torque_max / p.wheel_radius / p.jam_margin * math.cos(beta) - base
            jam_limit = torque_room / (math.sin(beta) + rho)
            if target > jam_limit:
                target, note = max(jam_limit, p.preload_min), 'limited: drive torque (jam) at the step'
        return target, note

    def _carrying_preload(self, law: Regime, speed: float, beta: float) -> tuple[float, str]:
        """The smallest preload in [preload_min, preload_max] whose available traction (less the
        step's lean-back) covers the margin times the demand: eq. 55's coupling, by Brent's method."""
        p = self.params
        sin_b, cos_b = math.sin(beta), math.cos(beta)

        def surplus(preload: float) -> float:
            return preload * (self.mu(law, preload, speed) * cos_b - sin_b) - p.traction_margin * self.demand(
                preload, speed)

        low, high = p.preload_min, self.preload_max
        if surplus(high) < 0.0:
            return high, 'limited: traction margin not reachable below preload_max'
        if surplus(low) >= 0.0:
            return low, ''
        return brentq(surplus, low, high, xtol=1e-6), ''

    def thrust_for(self, preload: float, arm_angle: float, regime: Regime, speed: float, beta: float,
                   gamma: float) -> float:
        """Eq. 50 / 54 inverted for the thrust that gives `preload` (raises InfeasibleEquilibrium)."""
        p = self.params
        alpha = p.thrust_angle + arm_angle - p.arm_angle_nominal
        hub = self.pivot_height + p.arm_length * math.sin(arm_angle)
        f_t = p.return_preload + p.return_stiffness * max(hub - p.hub_retracted, 0.0)
        mobilised = min(self.demand(preload, speed) / max(preload, 1e-9), self.mu(regime, preload, speed))
        transitional = regime is Regime.TRANSITIONAL_ROLLING
        return float(required_thrust(preload=preload, alpha=alpha, mu=mobilised, f_t=f_t, f_z2=0.0,
                                     f_gz=p.arm_mass * p.gravity, beta=beta if transitional else 0.0,
                                     gamma=gamma if transitional else 0.0))

    # --- one control step ----------------------------------------------------------------------------
    def _track(self, sample: ControlInput, dt: float) -> tuple[float, float]:
        """Follow the regime sequence: stage count, slip factor, and (beta, gamma) in a transition."""
        p = self.params
        regime, last = sample.regime, self._last_regime
        if regime is Regime.STEADY_ROLLING:
            self._rolled = True
            # a transition counts as done only if the wheel got over the step, not if it fell back from it
            if (last is Regime.TRANSITIONAL_ROLLING and self._transition_start is not None
                    and sample.axial_position - self._transition_start[0] >= 0.5 * p.step_transit):
                self.stage_index += 1
        slipping = regime is Regime.SLIDING or sample.axial_velocity < -p.backslide_speed
        if slipping and not self._slipping and self._rolled:
            self.boost = min(self.boost * p.slip_boost, p.slip_boost_max)
        elif not slipping:
            self.boost = 1.0 + (self.boost - 1.0) * math.exp(-dt / p.slip_boost_decay)
        self._slipping = slipping
        self._last_regime = regime
        if regime is not Regime.TRANSITIONAL_ROLLING:
            self._transition_start = None
            return 0.0, 0.0
        if self._transition_start is None:
            self._transition_start = (sample.axial_position, sample.arm_angle)
        x0, arm0 = self._transition_start
        progress = min(max((sample.axial_position - x0) / p.step_transit, 0.0), 1.0)
        return p.step_inclination * math.sin(math.pi * progress), abs(sample.arm_angle - arm0)

    def hold(self, stamp: float, reason: str) -> Command:
        return Command(stamp, self.thrust, math.nan, math.nan, 0.0, 0.0, math.nan, f'held: {reason}')

    def update(self, sample: ControlInput, now: float | None = None) -> Command:
        """The thrust command for a sample; `now` (the controller's clock) detects stale samples."""
        p = self.params
        values = (sample.stamp, sample.axial_position, sample.axial_velocity, sample.arm_angle, sample.embedment,
                  sample.preload)
        if not all(math.isfinite(v) for v in values):
            return self.hold(sample.stamp, 'non-finite reading')
        if now is not None and now - sample.stamp > p.stale_timeout:
            return self.hold(sample.stamp, f'stale reading ({now - sample.stamp:.3f} s old)')
        first = self.last_stamp is None
        dt = 0.0 if first else max(sample.stamp - self.last_stamp, 0.0)
        self.last_stamp = sample.stamp
        speed = sample.axial_velocity
        beta, gamma = self._track(sample, dt)
        target, note = self.preload_target(sample.regime, speed, beta,
                                           self._last_target - p.preload_release_rate_max * dt)
        self._last_target = target
        law = Regime.STEADY_ROLLING if sample.regime in (Regime.STATIC, Regime.UNLOADED) else sample.regime
        try:
            feedforward = self.thrust_for(target, sample.arm_angle, law, speed, beta, gamma)
        except InfeasibleEquilibrium as error:
            return self.hold(sample.stamp, f'infeasible equilibrium: {error}')
        except ValueError as error:  # the arm angle puts alpha outside the model's [0, 90) deg
            return self.hold(sample.stamp, f'outside the model: {error}')
        error = target - sample.preload
        if sample.regime is not Regime.UNLOADED:
            self.integral += error * dt / p.integral_time
        else:
            self.integral = 0.0
        wanted = feedforward + p.feedback_gain * (error + self.integral)
        step = p.thrust_rate_max * dt
        # the rate limit holds from the second sample on (a repeated stamp allows no change at all)
        limited = wanted if first else min(max(wanted, self.thrust - step), self.thrust + step)
        command = min(max(limited, 0.0), p.thrust_max)
        if command != wanted:
            note = note or 'limited: thrust rate or range'
            # anti-windup: do not integrate an error the actuator cannot act on
            self.integral -= error * dt / p.integral_time
        self.thrust = command
        mu = self.mu(law, target, speed)
        return Command(sample.stamp, command, target, mu, beta, gamma, self.demand(target, speed), note or 'ok')
