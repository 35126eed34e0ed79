"""Preload control with the paper's model: the thrust that keeps a traction margin in every regime.

`PreloadController.update(sample)` answers each sensor sample, with the detected regime, by a
thrust command: the traction the wheel must carry, the preload that carries it with the margin under
the regime's friction law (eq. 44-47, eq. 55's coupling), the thrust for that preload from the
inverse equilibrium (eq. 50, 54), a PI correction on the measured preload and the actuator's limits.
It learns the device as it goes (`tdrive_control.estimator`: contact stiffness, traction, friction),
each estimate bounded and falling back to the model. A bad or stale reading, an infeasible
equilibrium or an arm outside the model holds the last thrust: never a NaN command. Each command's
`ControlStatus` says which. The law in full: docs/controller.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from scipy.optimize import brentq

from tdrive_control.estimator import DeviceEstimator, Estimate, EstimateSource, EstimatorSettings
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.equilibrium import InfeasibleEquilibrium, required_thrust
from tdrive_control.model.friction import TABLE1_E_STAR, FrictionLaw, RubberModel
from tdrive_control.model.regimes import Regime
from tdrive_control.parameters import ParameterError, param

DEG = math.pi / 180.0
LAW_INDEX = {Regime.STATIC: 0, Regime.SLIDING: 1, Regime.STEADY_ROLLING: 2, Regime.TRANSITIONAL_ROLLING: 3}
"""Where each regime's coefficient stands in `FrictionLaw.coefficients`."""


@dataclass(frozen=True)
class ControllerParams:
    # --- what the controller knows of the device (its model; the device may differ) -------------
    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'wheel radius R')
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, 'model E* (Table 1 fit)')
    load: float = param(60.0, 'N', 0.0, 1e5, 'axial load on the device')
    load_share: float = param(1.0 / 6.0, '1', 0.0, 1.0, "this wheel's share of the load")
    stage_load_ratio: float = param(0.8, '1', 0.0, 1.0, 'load of each next stage over the previous one')
    carriage_mass: float = param(0.5, 'kg', 0.0, 1e3, 'axially moving mass carried by this wheel')
    hub_mass: float = param(0.1, 'kg', 0.0, 10.0, 'wheel, hub and arm mass (F_gz of eq. 48)')
    gravity: float = param(9.81, 'm/s^2', -100.0, 100.0, 'gravity along -x; 0 in orbit')
    arm_length: float = param(0.145, 'm', 0.02, 1.0, 'drive arm length')
    arm_angle_nominal: float = param(30 * DEG, 'rad', 0.0, 80 * DEG, 'arm angle at hub height 0')
    thrust_angle: float = param(15 * DEG, 'rad', 0.0, 80 * DEG, 'alpha at the nominal arm angle')
    hub_retracted: float = param(-0.010, 'm', -0.2, 0.0, 'hub height with the rod retracted')
    return_stiffness: float = param(200.0, 'N/m', 0.0, 1e5, 'arm return spring')
    return_preload: float = param(1.0, 'N', 0.0, 100.0, 'return spring force, rod retracted')
    motor_torque_max: float = param(1.0, 'N m', 0.0, 100.0, 'drive torque limit at the wheel')
    thrust_max: float = param(120.0, 'N', 0.0, 1e5, 'largest thrust of the preload motor')
    thrust_time_constant: float = param(0.02, 's', 1e-5, 10.0, 'first-order lag of the thrust (the traction observer)')
    relaxation_time: float = param(0.05, 's', 1e-7, 10.0, 'rubber relaxation time (eq. 40)')
    relaxation_length: float = param(0.009, 'm', 1e-5, 0.1, "the contact's tangential relaxation length sigma")
    # --- the control law -------------------------------------------------------------------------
    traction_margin: float = param(1.9, '1', 1.0, 10.0, 'available over needed traction')
    jam_margin: float = param(1.3, '1', 1.0, 10.0, 'torque limit over the torque a step needs')
    slip_floor_margin: float = param(1.25, '1', 1.0, 10.0,
                                     'where the drive cannot roll the full margin over a step, the least preload '
                                     'still carries this margin over the demand (a slip back down the step is '
                                     'worse than a slow climb)')
    engage_preload: float = param(30.0, 'N', 0.0, 1e4,
                                  'preload held from engagement until the device has shown its friction (the '
                                  "estimate's first reading while rolling) or the wheel has rolled steadily for "
                                  'engage_hold_time, then released at the release rate')
    engage_hold_time: float = param(1.5, 's', 0.0, 100.0,
                                    'steady rolling after which the engagement preload goes even if the estimate '
                                    'has read nothing: the friction then carried the load at it with the margin '
                                    'its creep law shows')
    preload_min: float = param(10.0, 'N', 0.0, 1e4, 'lowest preload target (keeps the contact)')
    embedment_max: float = param(0.006, 'm', 1e-4, 0.05, 'deepest embedment allowed (over-compression)')
    step_inclination: float = param(14 * DEG, 'rad', 0.0, 80 * DEG,
                                    "largest inclination beta of the contact's reaction over a step (the model "
                                    "of the step: a 60 deg face enveloped by the 25 mm wheel)")
    step_transit: float = param(0.021, 'm', 1e-4, 1.0, 'axial travel from the start to the end of a transition')
    slip_boost: float = param(1.15, '1', 1.0, 10.0, 'preload factor added after each slip (grip learned back)')
    slip_boost_max: float = param(1.8, '1', 1.0, 10.0, 'largest accumulated slip factor')
    slip_boost_time: float = param(0.2, 's', 1e-3, 100.0,
                                   'while a slip lasts, the factor grows by slip_boost every this long')
    slip_boost_decay: float = param(20.0, 's', 0.1, 1e4, 'time constant of the slip factor back to 1')
    backslide_speed: float = param(2e-3, 'm/s', 1e-5, 1.0,
                                   'the carriage running back faster than this is a slip too (the wheel may roll '
                                   'back with it, not slide)')
    stall_slip_travel: float = param(1.5e-3, 'm', 1e-6, 1.0,
                                     'the wheel\'s surface travelling this much further than a standing carriage '
                                     'is a slip too (the drive stalled on a grip short of the model\'s: twice the '
                                     '0.73 mm the prototype\'s start takes before the carriage moves)')
    stall_speed: float = param(5e-4, 'm/s', 1e-6, 1.0, 'carriage speed below which it counts as standing')
    feedback_gain: float = param(0.5, '1', 0.0, 100.0, 'proportional gain on the preload error (N/N)')
    integral_time: float = param(0.2, 's', 1e-3, 100.0, 'integral time of the preload correction')
    thrust_rate_max: float = param(400.0, 'N/s', 1.0, 1e6, 'largest rate of change of the command')
    preload_release_rate_max: float = param(7.5, 'N/s', 0.01, 1e6,
                                            'largest rate at which the preload target falls')
    stale_timeout: float = param(0.05, 's', 1e-3, 10.0, 'a reading older than this is stale')
    # --- what the controller learns of the device (docs/estimation.md) ------------------------------
    adapt: bool = param(True, '', doc='use the detected contact stiffness and the online friction and traction '
                                      'estimate (false: the model alone)')
    modulus_ratio_min: float = param(0.3, '1', 0.01, 1.0,
                                     'an identified E* below this times the model is refused (the model holds)')
    modulus_ratio_max: float = param(3.0, '1', 1.0, 100.0,
                                     'an identified E* above this times the model is refused (the model holds)')
    friction_prior: float = param(1.0, '1', 0.01, 10.0,
                                  'friction believed, over the model, before the device has shown its own (and when '
                                  'the estimate is out of date)')
    friction_ratio_min: float = param(0.5, '1', 0.01, 1.0,
                                      'least friction believed, over the model (bounds the preload it asks for)')
    friction_ratio_max: float = param(1.3, '1', 1.0, 10.0,
                                      'most friction believed, over the model (bounds the preload it saves)')
    demand_ratio_max: float = param(2.0, '1', 1.0, 10.0, 'most traction believed, over the modelled demand')
    estimate_filter_time: float = param(0.5, 's', 1e-3, 10.0,
                                        'low-pass of creep, traction and preload for the estimate (sensor noise)')
    estimate_settle_time: float = param(1.0, 's', 0.0, 10.0,
                                        'steady rolling before the estimate learns (transients of a regime change)')
    estimate_update_time: float = param(1.0, 's', 1e-3, 100.0, 'time constant of the estimate')
    estimate_lifetime: float = param(60.0, 's', 0.1, 1e4,
                                     'an estimate not refreshed for this long falls back to the model')
    estimate_min_speed: float = param(2e-3, 'm/s', 1e-5, 1.0, 'slowest rolling the creep is read at')
    estimate_max_loading_rate: float = param(10.0, 'N/s', 0.0, 1e4,
                                             'no learning while the preload moves faster than this (the hub and '
                                             'the contact are not in their steady state; the release after a '
                                             'step is slower)')
    estimate_creep_tolerance: float = param(0.03, '1', 0.0, 10.0,
                                            'learning only while the creep q / sigma is within this share of the '
                                            'slip ratio: the deflection has relaxed to its steady state (after a '
                                            'step it takes a few sigma / v)')
    estimate_relaxations: float = param(3.0, '1', 0.0, 100.0,
                                        'steady rolling, in relaxation times sigma / v of the contact\'s '
                                        'deflection, before the estimate learns (at least estimate_settle_time)')
    estimate_min_utilisation: float = param(0.6, '1', 0.0, 1.0,
                                            'below this share of the friction in use the creep law is too '
                                            'nearly linear to show the limit (a 10 % error of the creep is a 30 % '
                                            'error of the utilisation there): only a lower bound is learned')
    saturation_filter_time: float = param(0.1, 's', 1e-3, 10.0,
                                          'low-pass of the slip ratio read for the end of the grip (a creep of '
                                          'full sliding bounds the friction at once): short against the 0.5-1 s '
                                          'a release takes from there to a slip')
    regime_wait: float = param(0.0, 's', 0.0, 10.0,
                               'node: wait up to this long (wall time) for the regime a sample is paired with '
                               'before using the latest one (0: never wait; lockstep runs wait 5 s, to be '
                               'deterministic on a loaded machine)')

    def estimator_settings(self) -> EstimatorSettings:
        return EstimatorSettings(
            relaxation_length=self.relaxation_length, filter_time=self.estimate_filter_time,
            settle_time=self.estimate_settle_time, update_time=self.estimate_update_time,
            lifetime=self.estimate_lifetime, min_speed=self.estimate_min_speed,
            min_utilisation=self.estimate_min_utilisation, max_loading_rate=self.estimate_max_loading_rate,
            creep_tolerance=self.estimate_creep_tolerance, relaxations=self.estimate_relaxations,
            friction_prior=self.friction_prior, friction_ratio_min=self.friction_ratio_min,
            friction_ratio_max=self.friction_ratio_max, demand_ratio_max=self.demand_ratio_max,
            saturation_filter_time=self.saturation_filter_time)

    def check(self) -> None:
        if not self.friction_ratio_min <= self.friction_prior <= self.friction_ratio_max:
            raise ParameterError(f'friction_prior: must be within [friction_ratio_min, friction_ratio_max] '
                                 f'([{self.friction_ratio_min:g}, {self.friction_ratio_max:g}]), '
                                 f'got {self.friction_prior!r}')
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
    wheel_velocity: float = math.nan
    """rad/s; NaN: no creep reading, so no friction estimate."""
    device_modulus: float = math.nan
    """E* the detector identified (Pa); NaN: none, the model's holds."""


class ControlStatus(str, Enum):
    """What a command is: computed, limited by the model or the actuator, or the last thrust held."""

    OK = 'ok'
    ENGAGING = 'engaging'
    LIMITED_TRACTION = 'limited: traction margin not reachable below preload_max'
    LIMITED_JAM = 'limited: drive torque (jam) at the step'
    LIMITED_ACTUATOR = 'limited: thrust rate or range'
    HELD_BAD_READING = 'held: non-finite reading'
    HELD_STALE = 'held: stale reading'
    HELD_INFEASIBLE = 'held: infeasible equilibrium'
    HELD_OUTSIDE_MODEL = 'held: outside the model'
    HELD_ERROR = 'held: controller error'

    @property
    def held(self) -> bool:
        return self.value.startswith('held')

    @property
    def model_limit(self) -> bool:
        """A limit of the model's own (traction or torque), not of the actuator."""
        return self in (ControlStatus.LIMITED_TRACTION, ControlStatus.LIMITED_JAM)

    @property
    def severe(self) -> bool:
        """A hold that means the loop is broken (ERROR on /diagnostics), not a moment's limit."""
        return self in (ControlStatus.HELD_STALE, ControlStatus.HELD_ERROR)


@dataclass(frozen=True)
class Command:
    stamp: float
    thrust: float
    preload_target: float
    mu: float
    beta: float
    gamma: float
    demand: float
    status: ControlStatus
    detail: str = ''
    """Why, for a hold (the reading's age, the equilibrium's reason)."""
    estimate: Estimate | None = None
    """What the controller believed of the device for this command."""
    contact_modulus: float = math.nan
    """E* of the contact the command was computed with (Pa)."""

    @property
    def text(self) -> str:
        """The status as one line: its value, and the detail if any."""
        return f'{self.status.value} ({self.detail})' if self.detail else self.status.value


class PreloadController:
    def __init__(self, params: ControllerParams | None = None):
        self.params = params or ControllerParams()
        self.reset()
        self.set_params(self.params)

    def set_params(self, params: ControllerParams) -> None:
        """New parameters at run time (gains, margins, the device model), keeping the loop's state."""
        self.params = params
        self.estimator.settings = params.estimator_settings()
        self._use_contact(params.contact_modulus)
        self.pivot_height = -params.arm_length * math.sin(params.arm_angle_nominal)

    def _use_contact(self, e_star: float) -> None:
        """Compute with a contact of modulus `e_star` (the model's, or the device's identified one)."""
        p = self.params
        self._coefficients_key: tuple | None = None
        self._coefficients: tuple = ()
        self.contact = HertzContact(e_star=e_star, radius=p.wheel_radius)
        self.rubber = RubberModel(e_star=e_star, relaxation_time=p.relaxation_time)
        self.law = FrictionLaw(self.rubber, p.wheel_radius)
        self.preload_max = float(self.contact.force(p.embedment_max))
        self._targets = {}

    def reset(self) -> None:
        self.thrust = 0.0
        self.integral = 0.0
        self.last_stamp: float | None = None
        self.stage_index = 0
        """Transitions completed: the stage of the tube the wheel is in (0 = the first)."""
        self._targets: dict[tuple, tuple[float, ControlStatus]] = {}
        self.boost = 1.0
        self._rolled = False
        self._slipping = False
        self._stall_travel = 0.0
        """How much further the wheel's surface has travelled than the carriage since it last moved (m)."""
        self._last_regime: Regime | None = None
        self._transition_start: tuple[float, float] | None = None
        self._last_target = 0.0
        self.actuator = 0.0
        """The thrust the actuator gives (N): the commands through its first-order lag."""
        self.estimator = DeviceEstimator(self.params.estimator_settings())
        self.estimate: Estimate = self.estimator.estimate(0.0)
        self._learned = False
        """The estimate has read the device once: the engagement preload may go."""
        self._steady_time = 0.0
        self._carried = 0.0
        """The traction the equilibrium observer reads, low-passed over estimate_filter_time (N)."""
        self._friction_ratio = self.estimate.friction_ratio
        self._demand_ratio = 1.0

    # --- the model ---------------------------------------------------------------------------------
    def traction_demand(self) -> float:
        """The traction the model expects the wheel to carry on a wall (N): its share of the stage's
        load and the carriage's weight."""
        p = self.params
        return p.load * p.load_share * p.stage_load_ratio ** self.stage_index + p.carriage_mass * p.gravity

    def demand(self, preload: float, speed: float) -> float:
        """What the contact must carry (N): the traction, scaled by what the estimate says the device
        carries over the model, and the rolling resistance of eq. 40."""
        p = self.params
        rolling = 0.75 * abs(speed) * p.relaxation_time / p.wheel_radius * preload
        return self.traction_demand() * self._demand_ratio + rolling

    def depth(self, preload: float) -> float:
        """The Hertz depth of the contact in use at a preload (m), on scalars."""
        return (max(preload, 0.0) / self.contact.coefficient) ** (2.0 / 3.0)

    def model_mu(self, regime: Regime, preload: float, speed: float) -> float:
        """The model's combined coefficient on the contact in use (eq. 44-47 at its mean pressure)."""
        if regime is Regime.UNLOADED:
            return 0.0
        key = (preload, speed)  # reset with the contact (`_use_contact`)
        if key != self._coefficients_key:  # a sample asks for the same point three to four times
            contact = self.contact
            pressure = (4.0 / (3.0 * math.pi) * contact.e_star
                        * math.sqrt(self.depth(max(preload, 1e-3)) / contact.radius))
            self._coefficients_key = key
            self._coefficients = self.law.coefficients(pressure, speed, speed)
        return self._coefficients[LAW_INDEX[regime]]

    def mu(self, regime: Regime, preload: float, speed: float) -> float:
        """The coefficient the controller counts on: the model's times the estimated friction ratio."""
        return self.model_mu(regime, preload, speed) * self._friction_ratio

    def preload_target(self, regime: Regime, speed: float, beta: float,
                       floor: float = 0.0) -> tuple[float, ControlStatus]:
        """The preload that carries the demand with the margin (see module docstring), and its status;
        at least `floor` (the release limit), unless the drive's torque at a step needs less."""
        p = self.params
        if regime is Regime.UNLOADED:
            return max(p.engage_preload, floor), ControlStatus.ENGAGING
        law = Regime.STEADY_ROLLING if regime is Regime.STATIC else regime
        transitional = regime is Regime.TRANSITIONAL_ROLLING
        target, status = self._cached(law, speed, beta if transitional else 0.0, p.traction_margin)
        high = self.preload_max
        if regime is Regime.STATIC or (p.adapt and not self._learned):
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
                # Never below the preload that carries the demand with slip_floor_margin: a slip back down
                # the step is worse than a slow climb, and the torque model is the cautious one of the two.
                # The margin is the friction belief's own uncertainty at a step: a belief learned from a
                # slip is the device's sliding friction over the model's, read here through the
                # transitional law, whose ratio to the device's may differ by the law's shape; 1.25 is
                # about what the model's steady-rolling coefficient exceeds its sliding one by (1.16-1.24
                # over 20-70 N on the model's rubber), the margin the belief read against the rolling
                # coefficient gave this floor implicitly.
                bare = self._cached(law, speed, beta, p.slip_floor_margin)[0]
                target = max(jam_limit, min(bare * self.boost, high), p.preload_min)
                status = ControlStatus.LIMITED_JAM
        return target, status

    def _cached(self, law: Regime, speed: float, beta: float, margin: float) -> tuple[float, ControlStatus]:
        """`_carrying_preload`, solved once per 0.1 mm/s of speed, 1 mrad of beta and 0.5 % of each
        ratio (the root depends on the speed only through the small rolling-resistance term, and beta
        and the estimate vary slowly), and remembered."""
        key = (law, self.stage_index, round(speed, 4), round(beta, 3), self._friction_ratio, self._demand_ratio,
               margin)
        cached = self._targets.get(key)
        if cached is None:
            cached = self._targets[key] = self._carrying_preload(law, key[2], key[3], margin)
        return cached

    def _carrying_preload(self, law: Regime, speed: float, beta: float,
                          margin: float) -> tuple[float, ControlStatus]:
        """The smallest preload in [preload_min, preload_max] whose available traction (less the
        step's lean-back) covers the margin times the demand: eq. 55's coupling, by Brent's method."""
        p = self.params
        sin_b, cos_b = math.sin(beta), math.cos(beta)

        def surplus(preload: float) -> float:
            return preload * (self.mu(law, preload, speed) * cos_b - sin_b) - margin * self.demand(preload, speed)

        low, high = p.preload_min, self.preload_max
        if surplus(high) < 0.0:
            return high, ControlStatus.LIMITED_TRACTION
        if surplus(low) >= 0.0:
            return low, ControlStatus.OK
        return brentq(surplus, low, high, xtol=1e-6), ControlStatus.OK

    def shoe_geometry(self, arm_angle: float) -> tuple[float, float]:
        """(alpha, F_t) at an arm angle: the thrust's angle to the arm and the return spring's force."""
        p = self.params
        alpha = p.thrust_angle + arm_angle - p.arm_angle_nominal
        hub = self.pivot_height + p.arm_length * math.sin(arm_angle)
        return alpha, p.return_preload + p.return_stiffness * max(hub - p.hub_retracted, 0.0)

    def thrust_for(self, preload: float, arm_angle: float, regime: Regime, speed: float, beta: float,
                   gamma: float) -> float:
        """Eq. 50 / 54 inverted for the thrust that gives `preload` (raises InfeasibleEquilibrium)."""
        p = self.params
        alpha, f_t = self.shoe_geometry(arm_angle)
        mobilised = min(self.demand(preload, speed) / max(preload, 1e-9), self.mu(regime, preload, speed))
        transitional = regime is Regime.TRANSITIONAL_ROLLING
        return float(required_thrust(preload=preload, alpha=alpha, mu=mobilised, f_t=f_t, f_z2=0.0,
                                     f_gz=p.hub_mass * p.gravity, beta=beta if transitional else 0.0,
                                     gamma=gamma if transitional else 0.0))

    # --- what the controller learns of the device ---------------------------------------------------
    def observed_traction(self, sample: ControlInput) -> float:
        """Eq. 48 read as an observer: the shoe's force cos(alpha) F_p carries the radial push F_y + F_t
        and the contact's axial reaction F_x + F_gz, so ``F_x = sqrt(P^2 - (F_y + F_t)^2) - F_gz``
        with F_p the actuator's thrust (its lag modelled) and F_y the measured preload (N)."""
        p = self.params
        alpha, f_t = self.shoe_geometry(sample.arm_angle)
        shoe = max(math.cos(alpha), 0.0) * self.actuator
        push = sample.preload + f_t
        return math.sqrt(max(shoe * shoe - push * push, 0.0)) - p.hub_mass * p.gravity

    def creep_stiffness(self, preload: float) -> float:
        """Eq. 33's C = 32 G a^2 / (4 - 3 nu) of the contact in use at a preload (N)."""
        rubber = self.rubber
        a2 = self.contact.radius * self.depth(preload)
        return 32.0 * rubber.shear_modulus * a2 / (4.0 - 3.0 * rubber.poisson)

    def _learn(self, sample: ControlInput, dt: float, observed: float) -> None:
        """Contact stiffness from the detector's identification, and the friction and traction ratios
        from the estimator: each bounded, each falling back to the model when refused or stale."""
        p = self.params
        e_star = p.contact_modulus
        identified = sample.device_modulus
        if p.adapt and math.isfinite(identified) and \
                p.modulus_ratio_min <= identified / p.contact_modulus <= p.modulus_ratio_max:
            e_star = identified
        if abs(e_star / self.contact.e_star - 1.0) > 0.005:
            self._use_contact(e_star)
        if p.adapt and math.isfinite(sample.wheel_velocity):
            surface = sample.wheel_velocity * p.wheel_radius
            rolling = 0.5 * (abs(surface) + abs(sample.axial_velocity))
            self.estimator.update(sample.stamp, sample.regime is Regime.STEADY_ROLLING, rolling,
                                  surface - sample.axial_velocity, sample.preload, observed,
                                  self.creep_stiffness(sample.preload),
                                  self.model_mu(Regime.STEADY_ROLLING, sample.preload, rolling),
                                  self.traction_demand())
        self.estimate = self.estimator.estimate(sample.stamp)
        if sample.regime is Regime.STEADY_ROLLING:
            self._steady_time += dt
        self._learned |= self.estimate.friction_source is EstimateSource.ESTIMATED or \
            self._steady_time >= p.engage_hold_time
        if p.adapt:
            # rounded, so that the preload roots are solved again only when the belief really moves
            self._friction_ratio = round(self.estimate.friction_ratio / 0.005) * 0.005
            self._demand_ratio = round(self.estimate.demand_ratio / 0.005) * 0.005
        else:
            self._friction_ratio = self._demand_ratio = 1.0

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
        surface = sample.wheel_velocity * p.wheel_radius
        if abs(sample.axial_velocity) < p.stall_speed and math.isfinite(surface) and regime is not Regime.UNLOADED:
            self._stall_travel += max(surface - sample.axial_velocity, 0.0) * dt
        else:
            self._stall_travel = 0.0
        stalled = self._stall_travel > p.stall_slip_travel
        slipping = regime is Regime.SLIDING or sample.axial_velocity < -p.backslide_speed or stalled
        if slipping and (self._rolled or stalled):
            if not self._slipping:
                self.boost = min(self.boost * p.slip_boost, p.slip_boost_max)
                if p.adapt:
                    # what the contact could not carry is what it carried: the observer's reading, with
                    # the demand believed as its floor (the reading is noisy, the demand a lower bound).
                    # It carried it sliding (a stall too: the carriage stands while the wheel turns, a
                    # slip of the whole rolling), so the device falls short of the sliding coefficient.
                    carried = max(self.traction_demand() * self._demand_ratio, self._carried)
                    self.estimator.grip_limit(sample.stamp, carried, sample.preload,
                                              self.model_mu(Regime.SLIDING, sample.preload, 0.0))
            else:  # a slip that lasts: the grip is not back yet, raise the preload on
                self.boost = min(self.boost * p.slip_boost ** (dt / p.slip_boost_time), p.slip_boost_max)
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

    def hold(self, stamp: float, status: ControlStatus, detail: str = '') -> Command:
        """The last thrust again, with the reason (never a NaN command)."""
        return Command(stamp, self.thrust, math.nan, math.nan, 0.0, 0.0, math.nan, status, detail, self.estimate,
                       self.contact.e_star)

    def update(self, sample: ControlInput, now: float | None = None) -> Command:
        """The thrust command for a sample; `now` (the controller's clock) detects stale samples."""
        p = self.params
        values = (sample.stamp, sample.axial_position, sample.axial_velocity, sample.arm_angle, sample.embedment,
                  sample.preload)
        if not all(math.isfinite(v) for v in values):
            return self.hold(sample.stamp, ControlStatus.HELD_BAD_READING)
        if now is not None and now - sample.stamp > p.stale_timeout:
            return self.hold(sample.stamp, ControlStatus.HELD_STALE, f'{now - sample.stamp:.3f} s old')
        first = self.last_stamp is None
        dt = 0.0 if first else max(sample.stamp - self.last_stamp, 0.0)
        self.last_stamp = sample.stamp
        # the actuator's response to the command held since the last sample (first-order lag, exact)
        self.actuator = self.thrust + (self.actuator - self.thrust) * math.exp(-dt / p.thrust_time_constant)
        # the observer's traction is read only by what the controller learns (`adapt`)
        observed = self.observed_traction(sample) if p.adapt else math.nan
        if sample.regime is Regime.UNLOADED:
            self._carried = 0.0
        elif p.adapt:
            self._carried += (observed - self._carried) * (1.0 - math.exp(-dt / p.estimate_filter_time))
        beta, gamma = self._track(sample, dt)
        self._learn(sample, dt, observed)
        speed = sample.axial_velocity
        target, status = self.preload_target(sample.regime, speed, beta,
                                             self._last_target - p.preload_release_rate_max * dt)
        self._last_target = target
        law = Regime.STEADY_ROLLING if sample.regime in (Regime.STATIC, Regime.UNLOADED) else sample.regime
        try:
            feedforward = self.thrust_for(target, sample.arm_angle, law, speed, beta, gamma)
        except InfeasibleEquilibrium as error:
            return self.hold(sample.stamp, ControlStatus.HELD_INFEASIBLE, str(error))
        except ValueError as error:  # the arm angle puts alpha outside the model's [0, 90) deg
            return self.hold(sample.stamp, ControlStatus.HELD_OUTSIDE_MODEL, str(error))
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
            if status is ControlStatus.OK:
                status = ControlStatus.LIMITED_ACTUATOR
            # anti-windup: do not integrate an error the actuator cannot act on
            self.integral -= error * dt / p.integral_time
        self.thrust = command
        mu = self.mu(law, target, speed)
        return Command(sample.stamp, command, target, mu, beta, gamma, self.demand(target, speed), status, '',
                       self.estimate, self.contact.e_star)
