"""Equations of motion of one drive component: the plant's truth.

State (SI units), in this order:

====  ==========  ===============================================================================
 0    x           axial position of the carriage (m), positive in the deployment direction
 1    v           axial velocity (m/s)
 2    theta       wheel angle (rad)
 3    omega       wheel spin (rad/s), positive rolling the carriage forward
 4    y           radial height of the hub (m), see `params`; embedment is a result, not a state
 5    u           radial velocity of the hub (m/s)
 6    thrust      preload-motor thrust F_p (N): first-order lag to the command, limited
 7    q           tangential deflection of the contact (m): the relaxation-length state
 8    e           integral of the speed-loop error (rad)
====  ==========  ===============================================================================

Forces (the wheel's contact from `contact`; n = (sin b, cos b) points from the wheel centre to
the wall, t = (cos b, -sin b) along it):

- Normal: the radial-spring force F_el plus Kelvin-Voigt damping ``tau_c K(F) v_n`` (K the contact
  stiffness, v_n the closing speed along n, tau_c from the rubber's Zener model), never tensile.
- Tangential: the traction-creep law of eq. 31-32 (`tdrive_control.model.friction`) with the creep
  read from the relaxation state, ``s = -q / sigma``, and
  ``dq/dt = v_slip - v_roll q / sigma - |v_slip| q (|q| / q_sat)^4 / q_sat`` (q_sat = sigma s_sat, the
  deflection at full sliding): at rest (v_roll = 0) the contact is an elastic spring (static
  friction) that saturates at q_sat (break-away); rolling, q relaxes to the steady creep
  ``sigma v_slip / v_roll`` (the saturation term is negligible until |q| nears q_sat); spinning in
  place it holds at q_sat (sliding). No switch at zero slip, no division by the speed: start from rest
  is regular. The rubber's damping acts on dq/dt with the local tangential stiffness, so it vanishes
  at saturation; the total never exceeds mu F_N.
- The friction coefficient available to the creep law is the model's law of the regime the contact is
  in (eq. 44-47), blended smoothly by the rolling speed (static -> rolling), the share of the force on
  the step (steady -> transitional) and the slip ratio (-> sliding); scaled by `friction_scale`.
- Rolling resistance, eq. 40, as a torque on the wheel: ``3/4 tau F_N R omega``.
- Preload: the shoe's force ``P = cos(alpha) F_p`` carries both the radial push on the hub and the
  contact's axial reaction F_q (plus the arm's weight F_gz), as in eq. 48: the radial push is
  ``sqrt(P^2 - F_q^2)``. The arm's return spring (F_t) pulls the hub in; the rod's stroke ends are
  stiff, damped stops.
- Drive: a PI speed loop with a torque limit and back-calculation anti-windup.
- Axial: load share and gravity (only where the scene has gravity) against the contact's axial force;
  a stiff stop at x = 0 (the stowed position) holds the carriage before the wheel bears.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from tdrive_control.model.friction import RubberModel
from tdrive_control.model.regimes import Regime
from tdrive_sim.physics.contact import ContactForce, FlatWallContact, SteppedWallContact
from tdrive_sim.physics.params import PlantParams

STATE_NAMES = ('x', 'v', 'theta', 'omega', 'y', 'u', 'thrust', 'q', 'e')
N_STATES = len(STATE_NAMES)
X, V, THETA, OMEGA, Y, U, THRUST, Q, E = range(N_STATES)

SPEED_EPS = 1e-5
"""m/s: regularises |.| of speeds so the equations stay smooth through zero."""
SLIP_RATIO_SLIDING = 0.5
"""Slip ratio at which the friction coefficient is half-way from rolling to sliding."""
STILL_SPEED = 2e-4
"""m/s: below this rolling speed the static coefficient dominates (the blend's half-way point)."""


class PlantFriction:
    """The model's friction laws (eq. 3, 15, 34, 40, 42-47) on scalars, as the plant evaluates them
    thousands of times a second. Identical to `tdrive_control.model.friction` (a test checks it),
    with the constant factors computed once."""

    def __init__(self, rubber: RubberModel, radius: float, scale: float):
        self.rubber = rubber
        self.radius = radius
        self.scale = scale
        loss_ratio = rubber.loss_modulus / rubber.e_star
        self.p_floor = 1e-3 * rubber.reference_pressure
        self.adhesion = rubber.k_adhesion * loss_ratio * rubber.reference_pressure ** rubber.adhesion_exponent
        self.hysteresis = rubber.k_hysteresis * loss_ratio / rubber.e_star
        self.static = rubber.mu0 * rubber.reference_pressure ** (1.0 / 3.0)
        nu = rubber.poisson
        self.elastic_rolling = 6.0 * (1.0 - nu) / (4.0 - 3.0 * nu)
        self.rolling = 0.75 * rubber.relaxation_time / radius
        self.slope_over_kappa = rubber.surface_slope / rubber.kappa
        self.g_inf = rubber.shear_modulus
        self.g_delta = self.g_inf * (rubber.modulus_ratio - 1.0)

    def coefficients(self, pressure: float, speed: float, slip_speed: float):
        """(static, sliding, steady rolling, transitional rolling) combined coefficients, eq. 44-47."""
        p = max(pressure, self.p_floor)
        viscoelastic = self.adhesion * p ** (-self.rubber.adhesion_exponent) + self.hysteresis * p
        mu_s = self.static * p ** (-1.0 / 3.0)
        wt = abs(slip_speed) / self.rubber.micro_contact_size * self.rubber.relaxation_time
        storage = self.g_inf + self.g_delta * wt * wt / (1.0 + wt * wt)
        loss = self.g_delta * wt / (1.0 + wt * wt)
        mu_v = self.slope_over_kappa * loss / math.hypot(storage, loss)
        return (viscoelastic + mu_s, viscoelastic + mu_v, viscoelastic + self.elastic_rolling * mu_s,
                viscoelastic + self.rolling * abs(speed))


@dataclass
class Observation:
    """Everything derived from one state: forces, sensor quantities and the ground-truth regime."""

    t: float
    contact: ContactForce
    normal_force: float
    traction: float
    preload: float
    """Radial force at the wheel, F_y (N): what the pressure sensor reads."""
    embedment: float
    arm_angle: float
    mu: float
    creep: float
    creep_saturation: float
    slip_speed: float
    rolling_speed: float
    motor_torque: float
    torque_saturated: bool
    regime: Regime


class PlantModel:
    """The right-hand side of the plant's ODE, assembled from the terms its parameters need."""

    def __init__(self, params: PlantParams):
        self.params = p = params
        # Only the terms a scene needs: a continuous tube has no step contact, orbit has no gravity.
        if p.step_count == 0 or p.step_height == 0.0:
            self.contact = FlatWallContact(p.wheel_radius, p.contact_modulus)
        else:
            self.contact = SteppedWallContact(p.wheel_radius, p.contact_modulus, p.step_edges, p.step_height,
                                              p.step_angle)
        self.has_gravity = p.gravity != 0.0
        rubber = RubberModel(e_star=p.contact_modulus, relaxation_time=p.relaxation_time,
                             modulus_ratio=p.modulus_ratio)
        self.rubber = rubber
        self.friction = PlantFriction(rubber, p.wheel_radius, p.friction_scale)
        self.hertz_k = 4.0 / 3.0 * p.contact_modulus * math.sqrt(p.wheel_radius)
        self.pivot_height = -p.arm_length * math.sin(p.arm_angle_nominal)
        self.resistance = p.axial_load + (p.carriage_mass * p.gravity if self.has_gravity else 0.0)
        self.arm_weight = p.hub_mass * p.gravity if self.has_gravity else 0.0
        self.stop_damping = 2.0 * 0.7 * math.sqrt(p.stop_stiffness * p.hub_mass)
        self.carriage_stop_damping = 2.0 * 0.7 * math.sqrt(p.stop_stiffness * p.carriage_mass)
        self._cache_key = None
        self._cache_value = None
        self.jacobian_key = None
        """Label of the stiff structure of the state of the last `rhs` call (see integrators.Ros2)."""
        self.drive_enabled = True
        """Cleared when the deployment completes: the speed set point then returns to zero."""
        self.drive_held = False
        """Set by the plant node while thrust commands are stale: the speed set point is zero."""

    # --- pieces shared by the right-hand side and the observation ---------------------------------
    def arm_angle(self, y: float) -> float:
        p = self.params
        ratio = min(max((y - self.pivot_height) / p.arm_length, -1.0), 1.0)
        return math.asin(ratio)

    def speed_reference(self, t: float) -> float:
        """Wheel spin set point (rad/s): a smooth ramp from drive_start over drive_ramp."""
        p = self.params
        if not self.drive_enabled or self.drive_held or t <= p.drive_start:
            return 0.0
        r = min((t - p.drive_start) / p.drive_ramp, 1.0)
        return p.drive_speed / p.wheel_radius * r * r * (3.0 - 2.0 * r)

    def initial_state(self) -> list[float]:
        """At rest on both stops, wheel retracted and unloaded, in exact static equilibrium."""
        p = self.params
        state = [0.0] * N_STATES
        state[X] = -self.resistance / p.stop_stiffness
        state[Y] = p.hub_retracted - p.return_preload / p.stop_stiffness
        return state

    def _forces(self, t, s):
        # One-entry cache: a step's last state is observed, then becomes the next step's first stage.
        key = (t, *s)
        if key == self._cache_key:
            return self._cache_value
        value = self._compute_forces(t, s)
        self._cache_key, self._cache_value = key, value
        return value

    def _compute_forces(self, t, s):
        p = self.params
        x, v, _theta, omega, y, u, thrust, q, e = s
        R = p.wheel_radius
        contact = self.contact.evaluate(x, y)
        sb, cb = contact.sin_beta, contact.cos_beta
        # normal force with Kelvin-Voigt damping, never tensile
        f_el = contact.normal_force
        if f_el > 0.0:
            stiffness = 1.5 * self.hertz_k ** (2.0 / 3.0) * f_el ** (1.0 / 3.0)
            closing = v * sb + u * cb
            f_n = max(f_el + p.contact_damping_time * stiffness * closing, 0.0)
        else:
            f_n = 0.0
        # kinematics of the contact
        v_t = v * cb - u * sb
        surface = omega * R
        v_slip = surface - v_t
        v_roll = 0.5 * (math.sqrt(surface * surface + SPEED_EPS ** 2) + math.sqrt(v_t * v_t + SPEED_EPS ** 2))
        # friction coefficient and traction
        if f_n > 0.0:
            depth = (f_n / self.hertz_k) ** (2.0 / 3.0)
            pressure = (4.0 / (3.0 * math.pi)) * p.contact_modulus * math.sqrt(depth / R)
            mu_static, mu_sliding, mu_steady, mu_transitional = self.friction.coefficients(pressure, v_roll, v_slip)
            w_roll = v_roll * v_roll / (v_roll * v_roll + STILL_SPEED ** 2)
            w_step = contact.step_fraction
            mu_rolling = (1.0 - w_step) * mu_steady + w_step * mu_transitional
            mu_stick = (1.0 - w_roll) * mu_static + w_roll * mu_rolling
            ratio = abs(v_slip) / v_roll
            w_slide = ratio * ratio / (ratio * ratio + SLIP_RATIO_SLIDING ** 2)
            mu = self.friction.scale * ((1.0 - w_slide) * mu_stick + w_slide * mu_sliding)
            g = self.rubber.shear_modulus
            saturation = 3.0 * (4.0 - 3.0 * self.rubber.poisson) * mu * f_n / (32.0 * g * R * depth)
        else:
            mu, saturation = 0.0, math.inf
        # traction: eq. 31-32 on the relaxation state, with the rubber's damping on its rate
        creep = -q / p.relaxation_length
        if mu > 0.0 and math.isfinite(saturation):
            q_sat = p.relaxation_length * saturation
            used = min(abs(q) / q_sat, 1.0)
            q_rate = v_slip - v_roll * q / p.relaxation_length - abs(v_slip) * q * used ** 4 / q_sat
            limit = mu * f_n
            elastic = math.copysign(limit * (1.0 - (1.0 - used) ** 3), q)
            local_stiffness = 3.0 * limit / q_sat * (1.0 - used) ** 2
            traction = min(max(elastic + p.contact_damping_time * local_stiffness * q_rate, -limit), limit)
        else:
            q_rate = v_slip - v_roll * q / p.relaxation_length
            traction = 0.0
        # preload actuator through the shoe (eq. 48): the radial push left after the axial reaction
        wheel_fx = -f_n * sb + traction * cb
        wheel_fy = -f_n * cb - traction * sb
        arm = self.arm_angle(y)
        alpha = p.thrust_angle + arm - p.arm_angle_nominal
        shoe = max(math.cos(alpha), 0.0) * thrust
        axial_reaction = wheel_fx + self.arm_weight
        radial_push = math.sqrt(max(shoe * shoe - axial_reaction * axial_reaction, 0.0))
        # drive motor: PI speed loop with a torque limit and back-calculation anti-windup
        error = self.speed_reference(t) - omega
        command = p.speed_gain * (error + e / p.speed_integral_time)
        torque = min(max(command, -p.motor_torque_max), p.motor_torque_max)
        return (contact, f_n, traction, wheel_fx, wheel_fy, radial_push, torque, command, error, q_rate, v_roll,
                mu, creep, saturation, arm)

    def rhs(self, t: float, s, thrust_command: float) -> list[float]:
        """ds/dt with the thrust command held over the step (zero-order hold, as the controller's)."""
        p = self.params
        x, v, _theta, omega, y, u, thrust, q, e = s
        (_contact, f_n, traction, wheel_fx, wheel_fy, radial_push, torque, command, error, q_rate, _v_roll,
         _mu, _creep, _sat, _arm) = self._forces(t, s)
        R = p.wheel_radius
        # carriage: contact's axial force against load and gravity; stowed stop at x = 0
        axial = wheel_fx - self.resistance - p.carriage_damping * v
        if x < 0.0:
            axial += -p.stop_stiffness * x - self.carriage_stop_damping * v
        # hub: radial push, contact, return spring, stroke stops
        radial = radial_push + wheel_fy - p.return_preload - p.return_stiffness * (y - p.hub_retracted) \
            - p.hub_damping * u
        if y < p.hub_retracted:
            radial += p.stop_stiffness * (p.hub_retracted - y) - self.stop_damping * u
        elif y > p.hub_extended:
            radial -= p.stop_stiffness * (y - p.hub_extended) + self.stop_damping * u
        # wheel: motor torque against traction and rolling resistance (eq. 40)
        rolling_torque = 0.75 * p.relaxation_time * f_n * R * omega
        spin = (torque - traction * R - rolling_torque) / p.wheel_inertia
        used = abs(traction) >= 0.999 * _mu * f_n if f_n > 0.0 else False
        self.jacobian_key = (x < 0.0, y < p.hub_retracted, y > p.hub_extended, abs(torque) >= p.motor_torque_max,
                             used, round(4.0 * math.log2(f_n)) if f_n > 1e-3 else None)
        target = min(max(thrust_command, 0.0), p.thrust_max)
        return [
            v,
            axial / p.carriage_mass,
            omega,
            spin,
            u,
            radial / p.hub_mass,
            (target - thrust) / p.thrust_time_constant,
            q_rate,
            error + (torque - command) / p.speed_gain,
        ]

    def observe(self, t: float, s) -> Observation:
        """Forces, sensor quantities and the true regime of a state."""
        p = self.params
        (contact, f_n, traction, _fx, wheel_fy, _push, torque, _command, _error, _q_rate, v_roll,
         mu, creep, saturation, arm) = self._forces(t, s)
        v_slip = s[OMEGA] * p.wheel_radius - (s[V] * contact.cos_beta - s[U] * contact.sin_beta)
        regime = self.true_regime(contact, f_n, creep, saturation, v_roll, s)
        return Observation(t=t, contact=contact, normal_force=f_n, traction=traction, preload=-wheel_fy,
                           embedment=contact.penetration, arm_angle=arm, mu=mu, creep=creep,
                           creep_saturation=saturation, slip_speed=v_slip, rolling_speed=v_roll,
                           motor_torque=torque, torque_saturated=abs(torque) >= p.motor_torque_max,
                           regime=regime)

    def true_regime(self, contact: ContactForce, normal_force: float, creep: float, saturation: float,
                    rolling_speed: float, s) -> Regime:
        """Ground truth (MODEL.md section 2) from the plant's state; thresholds in `TruthThresholds`."""
        if normal_force < TruthThresholds.contact_force:
            return Regime.UNLOADED
        if abs(creep) >= TruthThresholds.saturated_creep * saturation:
            return Regime.SLIDING
        moving = abs(s[V]) > TruthThresholds.moving_speed or rolling_speed > TruthThresholds.moving_speed
        if not moving:
            return Regime.STATIC
        if contact.step_fraction > TruthThresholds.step_fraction:
            return Regime.TRANSITIONAL_ROLLING
        return Regime.STEADY_ROLLING


class TruthThresholds:
    """Regime boundaries of the plant's ground truth (MODEL.md section 7)."""

    contact_force = 0.5
    """N: below this normal force the wheel is unloaded."""
    saturated_creep = 0.9
    """Share of the saturation creep at which the adhesion zone is gone: the contact slides."""
    moving_speed = 5e-4
    """m/s: rolling or carriage speed above which the wheel counts as moving."""
    step_fraction = 0.03
    """Share of the contact force off the single flat stretch of wall that makes it transitional."""
