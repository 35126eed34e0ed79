"""The true device's parameters: one drive component (1/6 of the device), its tube, drive and load.

These are the plant's own values. A scene may set them apart from the controller's model, as a real
device differs from its theory (e.g. `contact_modulus` or `friction_scale` off by 20 %).

Geometry conventions (REP 103-like, in the plane of the arm): x is axial, positive in the deployment
direction; y is radial, positive outward, measured at the wheel hub from the height at which the
undeformed wheel just touches the first stage's wall. The wall of stage k (k = 0..3) lies at height
-k * step_height: each step moves the wall inward, towards the hub.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from tdrive_control.model.friction import TABLE1_E_STAR
from tdrive_control.parameters import ParameterError, param

DEG = math.pi / 180.0


@dataclass(frozen=True)
class PlantParams:
    # --- wheel and arm -------------------------------------------------------------------------
    wheel_radius: float = param(0.025, 'm', 0.005, 0.2, 'rubber wheel radius R')
    wheel_width: float = param(0.028, 'm', 0.005, 0.2, 'rubber wheel width')
    arm_length: float = param(0.145, 'm', 0.02, 1.0, 'drive arm length, pivot to hub')
    arm_angle_nominal: float = param(30 * DEG, 'rad', 0.0, 80 * DEG,
                                     'arm angle to the axis when the hub is at y = 0')
    thrust_angle: float = param(15 * DEG, 'rad', 0.0, 80 * DEG,
                                'alpha at y = 0: angle between the thrust and the arm (eq. 48); turns with the arm')
    rod_stroke_min: float = param(0.012, 'm', 0.0, 0.5, 'push-rod stroke, fully retracted')
    rod_stroke_max: float = param(0.035, 'm', 0.0, 0.5, 'push-rod stroke, fully extended')
    hub_retracted: float = param(-0.010, 'm', -0.2, 0.0, 'hub height y with the rod fully retracted')
    return_stiffness: float = param(200.0, 'N/m', 0.0, 1e5, 'arm return spring (F_t of eq. 49-53)')
    return_preload: float = param(1.0, 'N', 0.0, 100.0, 'return spring force with the rod retracted')
    hub_mass: float = param(0.1, 'kg', 1e-3, 10.0, 'wheel, hub and arm mass moving radially')
    hub_damping: float = param(2000.0, 'N s/m', 0.0, 1e6,
                               'radial viscous resistance: arm joint and the back-driven preload screw '
                               '(the rod runs at about 25 mm/s under 50 N)')
    stop_stiffness: float = param(1e6, 'N/m', 1e3, 1e9, 'stiffness of the rod end stops')
    # --- tube ----------------------------------------------------------------------------------
    step_count: int = param(3, '1', 0, 10, 'inter-stage steps; 0 is one continuous tube')
    step_height: float = param(0.004, 'm', 0.0, 0.1, 'radial step of the wall at each transition')
    first_step: float = param(0.025, 'm', -1.0, 10.0, 'axial position of the first step edge')
    step_spacing: float = param(0.04, 'm', 1e-3, 10.0, 'axial distance between step edges')
    step_angle: float = param(60 * DEG, 'rad', 1 * DEG, 1.5708,
                              'inclination of the step face to the axis (90 deg: a sharp step)')
    step_fillet_radius: float = param(0.0, 'm', 0.0, 0.05,
                                      "radius of the step face's rounded foot, the corner the wheel rolls over "
                                      '(0: a sharp corner; a radius the face cannot hold rounds all of it)')
    # --- rubber contact (the plant's truth; the controller has its own model) ------------------
    contact_modulus: float = param(TABLE1_E_STAR, 'Pa', 1e3, 1e10, 'effective contact modulus E* (eq. 12)')
    relaxation_time: float = param(0.05, 's', 1e-7, 10.0, 'rubber relaxation time tau (eq. 40)')
    modulus_ratio: float = param(3.0, '1', 1.0, 100.0, 'Zener G_0 / G_inf of the rubber')
    friction_scale: float = param(1.0, '1', 0.0, 10.0, 'multiplies every friction coefficient of the plant')
    # the friction law's form (a plant of another law than the model's, not only of another scale)
    static_pressure_exponent: float = param(1.0 / 3.0, '1', 0.0, 1.0,
                                            "n of eq. 3's static law mu0 (p / p_ref)^(-n); the paper's 1/3")
    adhesion_weight: float = param(1.0, '1', 0.0, 10.0, "multiplies eq. 42's adhesion constant K_a")
    hysteresis_weight: float = param(1.0, '1', 0.0, 10.0, "multiplies eq. 43's hysteresis constant K_h")
    relaxation_length: float = param(0.009, 'm', 1e-5, 0.1, 'tangential relaxation length of the contact')
    # --- carriage, load and gravity ------------------------------------------------------------
    carriage_mass: float = param(0.5, 'kg', 1e-3, 1e3, 'axially moving mass carried by this wheel')
    carriage_damping: float = param(2.0, 'N s/m', 0.0, 1e5, 'viscous friction of the sliding connector')
    load: float = param(60.0, 'N', 0.0, 1e5, 'axial load on the device')
    load_share: float = param(1.0 / 6.0, '1', 0.0, 1.0, "this wheel's share of the load (6 wheels)")
    stage_load_ratio: float = param(0.8, '1', 0.0, 1.0,
                                    'load of each next stage over the previous one (the paper: the load falls '
                                    'as the sleeve narrows; ADAMS peaks 150, 118.4, 96.3 N fall by about 0.8)')
    gravity: float = param(9.81, 'm/s^2', -100.0, 100.0, 'gravity along -x (deployment upward); 0 in orbit')
    # --- preload actuator ----------------------------------------------------------------------
    thrust_max: float = param(120.0, 'N', 0.0, 1e5, 'largest thrust of the preload motor')
    thrust_time_constant: float = param(0.02, 's', 1e-5, 10.0, 'first-order lag of the thrust')
    # --- drive motor ---------------------------------------------------------------------------
    wheel_inertia: float = param(2e-3, 'kg m^2', 1e-7, 10.0, 'wheel with the reflected motor inertia')
    drive_speed: float = param(0.006, 'm/s', 0.0, 1.0, 'wheel surface speed set point')
    drive_start: float = param(0.8, 's', 0.0, 1e4, 'time the drive starts')
    drive_ramp: float = param(0.2, 's', 1e-3, 100.0, 'time the speed set point takes to reach drive_speed')
    motor_torque_max: float = param(1.0, 'N m', 0.0, 100.0, 'torque limit of the drive motor at the wheel')
    # The speed loop is mostly proportional: the wheel slows under the step's load and the slow
    # integral then carries it past the set point once the step is climbed - the ADAMS trace (6 ->
    # 4.8 -> 7.9 mm/s) and Table 1's speeds, to which these two gains are fitted (docs: Table 1).
    speed_gain: float = param(1.5, 'N m s/rad', 1e-4, 1e3, 'proportional gain of the speed loop')
    speed_integral_time: float = param(0.7, 's', 1e-4, 100.0, 'integral time of the speed loop')
    travel: float = param(0.13, 'm', 1e-3, 100.0, 'axial travel at which the deployment is complete')

    def check(self) -> None:
        """Relations between parameters that single ranges cannot state."""
        if self.rod_stroke_max <= self.rod_stroke_min:
            raise ParameterError(f'rod_stroke_max: must exceed rod_stroke_min ({self.rod_stroke_min:g} m), '
                                 f'got {self.rod_stroke_max!r}')
        if self.hub_retracted <= -self.arm_length * (1.0 + math.sin(self.arm_angle_nominal)):
            raise ParameterError('hub_retracted: the arm cannot reach that height')

    @property
    def hub_extended(self) -> float:
        """Hub height with the rod fully extended (the stroke maps one to one onto hub travel)."""
        return self.hub_retracted + self.rod_stroke_max - self.rod_stroke_min

    @property
    def axial_load(self) -> float:
        """The load this wheel pushes against in the first stage (N), without gravity."""
        return self.load * self.load_share

    @property
    def contact_damping_time(self) -> float:
        """Kelvin-Voigt damping time of the contact: the Zener model's low-frequency viscosity
        eta = (G_0 - G_inf) tau over G_inf, i.e. (modulus_ratio - 1) tau."""
        return (self.modulus_ratio - 1.0) * self.relaxation_time

    @property
    def step_edges(self) -> tuple[float, ...]:
        return tuple(self.first_step + k * self.step_spacing for k in range(self.step_count))
