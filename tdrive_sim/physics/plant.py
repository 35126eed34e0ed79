"""Equations of motion of one drive component: the plant's truth.

`PlantModel.rhs(t, s, thrust_command)` is ds/dt of the nine-component state named by `STATE_NAMES`
(SI units): the carriage's axial position and speed (x, v), the wheel's angle and spin (theta,
omega), the hub's radial height and speed (y, u), the preload motor's lagged thrust, the contact's
tangential deflection q and the speed loop's integral e. The command is held over the step and
clipped to [0, thrust_max]. `observe` gives a state's forces, sensor quantities and true regime
(boundaries in `TruthThresholds`).

The friction coefficients are the model's `FrictionLaw`, the one law the detector also uses. Each
force (normal contact with Kelvin-Voigt damping, traction from the relaxation state, the friction
blend, rolling resistance, preload through the shoe, the PI drive, the axial load and stops) is
derived in docs/model.md, "The plant's forces", the state in docs/model.md, "The plant's state".
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tdrive_control.model.friction import FrictionLaw, RubberModel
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
LOAD_BLEND_WIDTH = 0.01
"""m: axial distance over which the load changes to the next stage's, centred on the step's edge."""
STILL_SPEED = 2e-4
"""m/s: below this rolling speed the static coefficient dominates (the blend's half-way point)."""
_SPEED_EPS_2 = SPEED_EPS ** 2
_STILL_SPEED_2 = STILL_SPEED ** 2
_SLIP_RATIO_SLIDING_2 = SLIP_RATIO_SLIDING ** 2


def _floats(s) -> list:
    """A state as a list of plain floats: the right-hand side's scalar arithmetic is several times
    faster on them than on numpy scalars, with the same results."""
    if type(s) is list:
        return s
    tolist = getattr(s, 'tolist', None)
    return tolist() if tolist is not None else [float(value) for value in s]


class Observation(NamedTuple):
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
                                              p.step_angle, p.step_fillet_radius)
        self.has_gravity = p.gravity != 0.0
        rubber = RubberModel(e_star=p.contact_modulus, relaxation_time=p.relaxation_time,
                             modulus_ratio=p.modulus_ratio, static_exponent=p.static_pressure_exponent,
                             k_adhesion=RubberModel.k_adhesion * p.adhesion_weight,
                             k_hysteresis=RubberModel.k_hysteresis * p.hysteresis_weight)
        self.rubber = rubber
        self.friction = FrictionLaw(rubber, p.wheel_radius)
        self.friction_scale = p.friction_scale
        self.hertz_k = 4.0 / 3.0 * p.contact_modulus * math.sqrt(p.wheel_radius)
        self.pivot_height = -p.arm_length * math.sin(p.arm_angle_nominal)
        self.weight = p.carriage_mass * p.gravity if self.has_gravity else 0.0
        # the load falls by stage_load_ratio at each step the wheel passes (a smooth change across the
        # step's edge, over LOAD_BLEND_WIDTH, so the right-hand side stays continuous)
        self.stage_loads = [] if isinstance(self.contact, FlatWallContact) else [
            (edge, p.axial_load * p.stage_load_ratio ** k * (p.stage_load_ratio - 1.0))
            for k, edge in enumerate(p.step_edges)]
        self.arm_weight = p.hub_mass * p.gravity if self.has_gravity else 0.0
        self.stop_damping = 2.0 * 0.7 * math.sqrt(p.stop_stiffness * p.hub_mass)
        self.carriage_stop_damping = 2.0 * 0.7 * math.sqrt(p.stop_stiffness * p.carriage_mass)
        # Constant factors of the right-hand side, computed once (each as the expression it replaces
        # evaluates it, so the results are the same to the last bit).
        self._stiffness_factor = 1.5 * self.hertz_k ** (2.0 / 3.0)
        self._pressure_factor = (4.0 / (3.0 * math.pi)) * p.contact_modulus
        self._saturation_numerator = 3.0 * (4.0 - 3.0 * rubber.poisson)
        self._saturation_denominator = 32.0 * rubber.shear_modulus * p.wheel_radius
        self._damping_time = p.contact_damping_time
        self._hub_extended = p.hub_extended
        self._cache_key = None
        self._cache_value = None
        # Two-entry cache of the wall contact, a function of (x, y) alone: the finite-difference
        # Jacobian's columns other than x and y reuse the contact of the unshifted state.
        self._contact_keys = [None, None]
        self._contact_values = [None, None]
        self.jacobian_key = None
        """Label of the stiff structure of the state of the last `rhs` call (docs/numerics.md, "The ROS2 step")."""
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

    def resistance(self, x: float) -> float:
        """Axial load on this wheel at carriage position x, gravity included (N)."""
        load = self.params.axial_load + self.weight
        for edge, change in self.stage_loads:
            r = (x - edge) / LOAD_BLEND_WIDTH + 0.5
            if r <= 0.0:
                break
            load += change * (1.0 if r >= 1.0 else r * r * (3.0 - 2.0 * r))
        return load

    def initial_state(self) -> list[float]:
        """At rest on both stops, wheel retracted and unloaded, in exact static equilibrium."""
        p = self.params
        state = [0.0] * N_STATES
        state[X] = -self.resistance(0.0) / p.stop_stiffness
        # on the retracted stop: the stop's spring balances the return spring, which relaxes as it yields
        state[Y] = p.hub_retracted - p.return_preload / (p.stop_stiffness + p.return_stiffness)
        return state

    def _forces(self, t, s):
        return self._forces_of(t, _floats(s), s)

    def _forces_of(self, t, values, s):
        """The forces of the state `values` (plain floats) of `s` (as the caller passed it)."""
        # One-entry cache: a step's last state is observed, then becomes the next step's first stage.
        # The speed set point is part of the key: `hold_drive` between two steps changes it.
        key = (t, self.drive_enabled, self.drive_held, *values)
        if key == self._cache_key:
            return self._cache_value
        try:
            value = self._compute_forces(t, values)
        except (ZeroDivisionError, OverflowError):
            # Plain floats raise where numpy scalars give inf or nan: compute on numpy scalars, as an
            # array state always was (the integrator's guard then sees the inf and splits the step).
            value = self._compute_forces(t, np.asarray(s, dtype=float))
        self._cache_key, self._cache_value = key, value
        return value

    def _contact(self, x, y):
        keys, values = self._contact_keys, self._contact_values
        key = (x, y)
        if key == keys[0]:
            return values[0]
        if key == keys[1]:
            keys.reverse()
            values.reverse()
            return values[0]
        contact = self.contact.evaluate(x, y)
        keys[1], keys[0] = keys[0], key
        values[1], values[0] = values[0], contact
        return contact

    def _compute_forces(self, t, s):
        # Hot path (thousands of calls per simulated second): locals for attributes, and
        # `b if b > a else a` for max(a, b) (which returns a unless b > a), `b if b < a else a` for min(a, b).
        p = self.params
        x, v, _theta, omega, y, u, thrust, q, e = s
        R = p.wheel_radius
        contact = self._contact(x, y)
        sb, cb = contact.sin_beta, contact.cos_beta
        damping_time = self._damping_time
        # normal force with Kelvin-Voigt damping, never tensile
        f_el = contact.normal_force
        if f_el > 0.0:
            stiffness = self._stiffness_factor * f_el ** (1.0 / 3.0)
            closing = v * sb + u * cb
            f_n = f_el + damping_time * stiffness * closing
            if 0.0 > f_n:
                f_n = 0.0
        else:
            f_n = 0.0
        # kinematics of the contact
        v_t = v * cb - u * sb
        surface = omega * R
        v_slip = surface - v_t
        v_roll = 0.5 * (math.sqrt(surface * surface + _SPEED_EPS_2) + math.sqrt(v_t * v_t + _SPEED_EPS_2))
        # friction coefficient and traction
        if f_n > 0.0:
            depth = (f_n / self.hertz_k) ** (2.0 / 3.0)
            pressure = self._pressure_factor * math.sqrt(depth / R)
            mu_static, mu_sliding, mu_steady, mu_transitional = self.friction.coefficients(pressure, v_roll, v_slip)
            w_roll = v_roll * v_roll / (v_roll * v_roll + _STILL_SPEED_2)
            w_step = contact.step_fraction
            mu_rolling = (1.0 - w_step) * mu_steady + w_step * mu_transitional
            mu_stick = (1.0 - w_roll) * mu_static + w_roll * mu_rolling
            ratio = abs(v_slip) / v_roll
            w_slide = ratio * ratio / (ratio * ratio + _SLIP_RATIO_SLIDING_2)
            mu = self.friction_scale * ((1.0 - w_slide) * mu_stick + w_slide * mu_sliding)
            saturation = self._saturation_numerator * mu * f_n / (self._saturation_denominator * depth)
        else:
            mu, saturation = 0.0, math.inf
        # traction: eq. 31-32 on the relaxation state, with the rubber's damping on its rate
        length = p.relaxation_length
        creep = -q / length
        if mu > 0.0 and math.isfinite(saturation):
            q_sat = length * saturation
            used = abs(q) / q_sat
            if used > 1.0:
                used = 1.0
            q_rate = v_slip - v_roll * q / length - abs(v_slip) * q * used ** 4 / q_sat
            limit = mu * f_n
            elastic = math.copysign(limit * (1.0 - (1.0 - used) ** 3), q)
            local_stiffness = 3.0 * limit / q_sat * (1.0 - used) ** 2
            traction = elastic + damping_time * local_stiffness * q_rate
            if -limit > traction:
                traction = -limit
            if limit < traction:
                traction = limit
        else:
            q_rate = v_slip - v_roll * q / length
            traction = 0.0
        # preload actuator through the shoe (eq. 48): the radial push left after the axial reaction
        wheel_fx = -f_n * sb + traction * cb
        wheel_fy = -f_n * cb - traction * sb
        arm = self.arm_angle(y)
        alpha = p.thrust_angle + arm - p.arm_angle_nominal
        shoe = math.cos(alpha)
        if 0.0 > shoe:
            shoe = 0.0
        shoe = shoe * thrust
        axial_reaction = wheel_fx + self.arm_weight
        push = shoe * shoe - axial_reaction * axial_reaction
        radial_push = math.sqrt(0.0 if 0.0 > push else push)
        # drive motor: PI speed loop with a torque limit and back-calculation anti-windup
        error = self.speed_reference(t) - omega
        command = p.speed_gain * (error + e / p.speed_integral_time)
        torque_max = p.motor_torque_max
        torque = command
        if -torque_max > torque:
            torque = -torque_max
        if torque_max < torque:
            torque = torque_max
        return (contact, f_n, traction, wheel_fx, wheel_fy, radial_push, torque, command, error, q_rate, v_roll,
                mu, creep, saturation, arm)

    def rhs(self, t: float, s, thrust_command: float) -> list[float]:
        """ds/dt with the thrust command held over the step (zero-order hold, as the controller's)."""
        p = self.params
        values = _floats(s)
        x, v, _theta, omega, y, u, thrust, q, e = values
        (_contact, f_n, traction, wheel_fx, wheel_fy, radial_push, torque, command, error, q_rate, _v_roll,
         _mu, _creep, _sat, _arm) = self._forces_of(t, values, s)
        R = p.wheel_radius
        # carriage: contact's axial force against load and gravity; stowed stop at x = 0
        axial = wheel_fx - self.resistance(x) - p.carriage_damping * v
        if x < 0.0:
            axial += -p.stop_stiffness * x - self.carriage_stop_damping * v
        # hub: radial push, contact, return spring, stroke stops
        radial = radial_push + wheel_fy - p.return_preload - p.return_stiffness * (y - p.hub_retracted) \
            - p.hub_damping * u
        if y < p.hub_retracted:
            radial += p.stop_stiffness * (p.hub_retracted - y) - self.stop_damping * u
        elif y > self._hub_extended:
            radial -= p.stop_stiffness * (y - self._hub_extended) + self.stop_damping * u
        # wheel: motor torque against traction and rolling resistance (eq. 40)
        rolling_torque = 0.75 * p.relaxation_time * f_n * R * omega
        spin = (torque - traction * R - rolling_torque) / p.wheel_inertia
        used = abs(traction) >= 0.999 * _mu * f_n if f_n > 0.0 else False
        self.jacobian_key = (x < 0.0, y < p.hub_retracted, y > self._hub_extended, abs(torque) >= p.motor_torque_max,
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
        """Ground truth (docs/model.md, "The plant's ground truth") of a state; thresholds in `TruthThresholds`."""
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
    """Regime boundaries of the plant's ground truth: physics choices the paper leaves open.

    Each sits where the physics changes, not where a detector does well; the detector bench scores
    the step share at 1, 3, 5 and 10 % too, with the detector unchanged.
    """

    contact_force = 0.5
    """N: below this normal force the wheel is unloaded (a hundredth of the working preload, well
    above the load cell's 0.2 N noise)."""
    saturated_creep = 0.9
    """Share of the saturation creep at which the contact slides: there eq. 31-32 give a traction of
    ``1 - (1 - 0.9)^3 = 99.9 %`` of mu F_N and an adhesion zone of a tenth of the contact
    (``c/a = (1 - 0.999)^(1/3)``): the contact carries all it can, and more slip is sliding."""
    moving_speed = 5e-4
    """m/s: rolling or carriage speed above which the wheel counts as moving (a twelfth of the
    drive's speed, 25 times the axial speed sensor's noise)."""
    step_fraction = 0.03
    """Share of the contact force off the single flat stretch of wall that makes the rolling
    transitional: twenty times what the share reads rolling on a flat wall with the sensors' noise
    (0.15 %), so that a crossing begins where the step takes force, not where the noise reaches."""
