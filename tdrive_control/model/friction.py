"""The friction laws of each regime (paper eq. 3, 10-15, 31-34, 40, 42-47), read dimensionally.

Each term (`mu_static` ... `mu_elastic_rolling`) takes a float or an array and the `RubberModel`, and
returns an array of the input's shape; `friction_coefficient` combines them per regime (eq. 44-47).
`FrictionLaw` is the same law on Python floats, the one the plant and the detector evaluate every
sample (a test holds the two equal). The traction-creep law of steady rolling (eq. 31-33) is
`traction_from_creep` with its inverse `creep_from_traction`.

Contract: every coefficient is dimensionless, every pressure (Pa) is the mean Hertz contact pressure
and is compared with `RubberModel.reference_pressure`; the power laws are held below
`PRESSURE_FLOOR` p_ref, so they stay finite at zero pressure. The readings of the paper's equations
and the constants' origin: docs/model.md, "Friction laws".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from tdrive_control.model.contact import HertzContact, fit_table1
from tdrive_control.model.regimes import Regime

TABLE1_E_STAR = fit_table1('point').e_star
"""E* of the point law fitted to Table 1 (about 0.866 MPa)."""
PRESSURE_FLOOR = 1e-3
"""Share of p_ref below which the power laws in p^-n and p^-r are held (finite at zero pressure)."""


@dataclass(frozen=True)
class RubberModel:
    """Constants of the wheel's rubber and surface; the defaults and their origin: docs/model.md, "The constants".

    Every constant must be finite and >= 0, `poisson` in [0, 0.5], `modulus_ratio` >= 1 and `e_star`,
    `reference_pressure`, `kappa`, `micro_contact_size` > 0; otherwise ValueError names it.
    """

    e_star: float = TABLE1_E_STAR
    """Effective contact modulus E* (Pa), eq. 12; fitted to Table 1."""
    poisson: float = 0.5
    """Poisson's ratio nu; rubber is nearly incompressible."""
    relaxation_time: float = 0.05
    """tau = eta / G_inf (s), eq. 40 and the Zener model."""
    modulus_ratio: float = 3.0
    """G_0 / G_inf of the Zener model: short-time over long-time shear modulus."""
    loss_modulus: float = 0.2e6
    """E'' (Pa), the loss modulus in eq. 42-43."""
    mu0: float = 0.41
    """Reference static coefficient of eq. 3 (the paper: about 0.41)."""
    static_exponent: float = 1.0 / 3.0
    """n of eq. 3's ``(p / p_ref)^(-n)``: the paper's 1/3 (a plant of another form may differ)."""
    reference_pressure: float = 5.5e3
    """p_ref (Pa): mean contact pressure at which mu_s = mu0 and mu_a = K_a E''/E*."""
    k_adhesion: float = 2.46
    """K_a of eq. 42 (dimensionless in our reading)."""
    adhesion_exponent: float = 0.2
    """r of eq. 42."""
    k_hysteresis: float = 15.0
    """K_h of eq. 43."""
    surface_slope: float = 0.02
    """grad z, the tube wall's micro-slope (eq. 13 reading)."""
    kappa: float = 2.0
    """kappa of the elastomer-friction estimate (the paper: about 2)."""
    micro_contact_size: float = 50e-6
    """r of eq. 11 (m): the micro-contacts' characteristic size."""

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f'{field.name} must be a finite number >= 0, got {value!r}')
        if not 0.0 <= self.poisson < 0.5 + 1e-12:
            raise ValueError(f'poisson must be in [0, 0.5], got {self.poisson!r}')
        if self.modulus_ratio < 1.0:
            raise ValueError(f'modulus_ratio must be >= 1 (G_0 >= G_inf), got {self.modulus_ratio!r}')
        for name in ('e_star', 'reference_pressure', 'kappa', 'micro_contact_size'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)!r}')

    @property
    def shear_modulus(self) -> float:
        """G_inf (Pa) from E* = 2 G / (1 - nu), exact form of eq. 12 (about E*/4 at nu = 0.5)."""
        return self.e_star * (1.0 - self.poisson) / 2.0

    def complex_shear_modulus(self, omega):
        """(G', G'') of the Zener model at angular frequency omega (rad/s)."""
        wt = np.asarray(omega, dtype=float) * self.relaxation_time
        g_inf = self.shear_modulus
        delta = g_inf * (self.modulus_ratio - 1.0)
        denominator = 1.0 + wt * wt
        return g_inf + delta * wt * wt / denominator, delta * wt / denominator


def mu_static(pressure, rubber: RubberModel):
    """Eq. 3, the static coefficient mu0 (p / p_ref)^(-n) at the pressure p (Pa); n = 1/3 in the paper."""
    ratio = np.maximum(np.asarray(pressure, dtype=float) / rubber.reference_pressure, PRESSURE_FLOOR)
    return rubber.mu0 * ratio ** (-rubber.static_exponent)


def mu_adhesion(pressure, rubber: RubberModel):
    """Eq. 42 as read, the adhesion coefficient K_a (E''/E*) (p_ref / p)^r at the pressure p (Pa)."""
    ratio = np.maximum(np.asarray(pressure, dtype=float) / rubber.reference_pressure, PRESSURE_FLOOR)
    return rubber.k_adhesion * rubber.loss_modulus / rubber.e_star * ratio ** (-rubber.adhesion_exponent)


def mu_hysteresis(pressure, rubber: RubberModel):
    """Eq. 43 as read, the hysteresis coefficient K_h (E''/E*) (p / E*) at the pressure p (Pa); 0 below 0 Pa."""
    p = np.maximum(np.asarray(pressure, dtype=float), 0.0)
    return rubber.k_hysteresis * rubber.loss_modulus / rubber.e_star * p / rubber.e_star


def mu_sliding_viscous(slip_speed, rubber: RubberModel):
    """Eq. 10-15 as read, (grad_z / kappa) G''(w) / |G(w)| at w = |v_slip| / r, the slip speed in m/s."""
    omega = np.abs(np.asarray(slip_speed, dtype=float)) / rubber.micro_contact_size
    storage, loss = rubber.complex_shear_modulus(omega)
    return rubber.surface_slope / rubber.kappa * loss / np.hypot(storage, loss)


def mu_rolling_resistance(speed, rubber: RubberModel, radius: float):
    """Eq. 40, the rolling-resistance coefficient 3/4 |v| tau / R at the speed v (m/s), radius R (m)."""
    return 0.75 * np.abs(np.asarray(speed, dtype=float)) * rubber.relaxation_time / radius


def mu_elastic_rolling(pressure, rubber: RubberModel):
    """Eq. 34 at critical traction, 6 (1 - nu) / (4 - 3 nu) mu_s at the pressure p (Pa) (docs/model.md, "Each term")."""
    nu = rubber.poisson
    return 6.0 * (1.0 - nu) / (4.0 - 3.0 * nu) * mu_static(pressure, rubber)


def friction_coefficient(regime: Regime | str, *, pressure, speed=0.0, slip_speed=0.0,
                         rubber: RubberModel, radius: float = 0.025):
    """The combined coefficient of a regime, eq. 44-47 (zero when unloaded).

    Parameters
    ----------
    regime : Regime or str
        The regime, or its name.
    pressure : float or array_like
        Mean contact pressure p (Pa).
    speed : float or array_like
        Rolling speed (m/s); used by transitional rolling.
    slip_speed : float or array_like
        Sliding speed in the contact (m/s); used by sliding.
    rubber : RubberModel
        The rubber and surface constants.
    radius : float
        Wheel radius (m).

    Returns
    -------
    numpy.ndarray
        The coefficient (dimensionless), broadcast over the inputs.

    """
    regime = Regime(regime)
    if regime is Regime.UNLOADED:
        return np.zeros_like(np.asarray(pressure, dtype=float))
    viscoelastic = mu_adhesion(pressure, rubber) + mu_hysteresis(pressure, rubber)
    if regime is Regime.STATIC:
        return viscoelastic + mu_static(pressure, rubber)
    if regime is Regime.SLIDING:
        return viscoelastic + mu_sliding_viscous(slip_speed, rubber)
    if regime is Regime.STEADY_ROLLING:
        return viscoelastic + mu_elastic_rolling(pressure, rubber)
    return viscoelastic + mu_rolling_resistance(speed, rubber, radius)


def friction_coefficient_at_preload(regime: Regime | str, *, preload, contact: HertzContact,
                                    rubber: RubberModel, speed=0.0, slip_speed=0.0):
    """`friction_coefficient` at the mean pressure of the Hertz contact under a radial preload.

    Parameters
    ----------
    regime : Regime or str
        The regime, or its name.
    preload : float or array_like
        Radial preload, the contact's normal force (N).
    contact : HertzContact
        The contact law; its radius is the wheel's.
    rubber : RubberModel
        The rubber and surface constants.
    speed : float or array_like
        Rolling speed (m/s).
    slip_speed : float or array_like
        Sliding speed in the contact (m/s).

    Returns
    -------
    numpy.ndarray
        The coefficient (dimensionless).

    """
    return friction_coefficient(regime, pressure=contact.mean_pressure_at_force(preload), speed=speed,
                                slip_speed=slip_speed, rubber=rubber, radius=contact.radius)


class FrictionLaw:
    """The combined coefficients of eq. 44-47 on scalars: the one law the plant and the detector
    evaluate every sample (the vectorized functions above are its reference; a test holds them equal).

    Parameters
    ----------
    rubber : RubberModel
        The rubber and surface constants.
    radius : float
        Wheel radius R (m), for eq. 40's rolling term.

    """

    def __init__(self, rubber: RubberModel, radius: float = 0.025):
        self.rubber = rubber
        self.radius = radius
        loss_ratio = rubber.loss_modulus / rubber.e_star
        self.p_floor = PRESSURE_FLOOR * rubber.reference_pressure
        self.adhesion = rubber.k_adhesion * loss_ratio * rubber.reference_pressure ** rubber.adhesion_exponent
        self.adhesion_exponent = rubber.adhesion_exponent
        self.hysteresis = rubber.k_hysteresis * loss_ratio / rubber.e_star
        self.static = rubber.mu0 * rubber.reference_pressure ** rubber.static_exponent
        self.static_exponent = rubber.static_exponent
        nu = rubber.poisson
        self.elastic_rolling = 6.0 * (1.0 - nu) / (4.0 - 3.0 * nu)
        self.rolling = 0.75 * rubber.relaxation_time / radius
        self.slope_over_kappa = rubber.surface_slope / rubber.kappa
        self.micro_contact_size = rubber.micro_contact_size
        self.relaxation_time = rubber.relaxation_time
        self.g_inf = rubber.shear_modulus
        self.g_delta = self.g_inf * (rubber.modulus_ratio - 1.0)

    def coefficients(self, pressure: float, speed: float, slip_speed: float) -> tuple[float, float, float, float]:
        """The four combined coefficients of eq. 44-47 at one operating point.

        Parameters
        ----------
        pressure : float
            Mean contact pressure (Pa).
        speed : float
            Rolling speed (m/s).
        slip_speed : float
            Sliding speed in the contact (m/s).

        Returns
        -------
        tuple of float
            (static, sliding, steady rolling, transitional rolling).

        """
        p = pressure if pressure > self.p_floor else self.p_floor
        viscoelastic = self.adhesion * p ** (-self.adhesion_exponent) + self.hysteresis * max(pressure, 0.0)
        mu_s = self.static * p ** (-self.static_exponent)
        wt = abs(slip_speed) / self.micro_contact_size * self.relaxation_time
        wt2 = wt * wt
        storage = self.g_inf + self.g_delta * wt2 / (1.0 + wt2)
        loss = self.g_delta * wt / (1.0 + wt2)
        mu_v = self.slope_over_kappa * loss / math.hypot(storage, loss)
        return (viscoelastic + mu_s, viscoelastic + mu_v, viscoelastic + self.elastic_rolling * mu_s,
                viscoelastic + self.rolling * abs(speed))


def creep_saturation(mu, normal_force, half_width, rubber: RubberModel):
    """The creep |s| at which the adhesion zone vanishes and the contact slides whole (eq. 32 at F_x = mu F_N).

    Parameters
    ----------
    mu : float or array_like
        Friction coefficient of the contact.
    normal_force : float or array_like
        Normal force F_N (N).
    half_width : float or array_like
        Contact radius or half-width a (m).
    rubber : RubberModel
        The rubber and surface constants.

    Returns
    -------
    numpy.ndarray
        s_sat = 3 (4 - 3 nu) mu F_N / (32 G a^2); +inf where there is no contact force, so that the
        traction is zero there rather than undefined.

    """
    nu, g = rubber.poisson, rubber.shear_modulus
    a2 = np.square(np.asarray(half_width, dtype=float))
    numerator = 3.0 * (4.0 - 3.0 * nu) * np.asarray(mu, dtype=float) * np.asarray(normal_force, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        saturation = numerator / (32.0 * g * a2)
    return np.where(saturation > 0.0, saturation, np.inf)


def traction_from_creep(creep, *, mu, normal_force, half_width, rubber: RubberModel):
    """Eq. 31-32 inverted: the traction F_x from the creep s = 1 - Omega R / v.

    Parameters
    ----------
    creep : float or array_like
        The creep s; a driving wheel (Omega R > v) has s < 0.
    mu, normal_force, half_width, rubber
        As in `creep_saturation`.

    Returns
    -------
    numpy.ndarray
        F_x (N) = -sign(s) mu F_N [1 - (1 - min(|s| / s_sat, 1))^3]: smooth through zero creep with
        eq. 33's slope, saturating at mu F_N (docs/model.md, "Traction and creep").

    """
    creep = np.asarray(creep, dtype=float)
    ratio = np.minimum(np.abs(creep) / creep_saturation(mu, normal_force, half_width, rubber), 1.0)
    return -np.sign(creep) * np.asarray(mu, dtype=float) * np.asarray(normal_force, dtype=float) * (
        1.0 - (1.0 - ratio) ** 3)


def creep_from_traction(traction, *, mu, normal_force, half_width, rubber: RubberModel):
    """Eq. 32, the creep s that carries the traction F_x.

    Parameters
    ----------
    traction : float or array_like
        Traction F_x (N), |F_x| <= mu F_N.
    mu, normal_force, half_width, rubber
        As in `creep_saturation`.

    Returns
    -------
    numpy.ndarray
        The creep s (0 where there is no contact force).

    Raises
    ------
    ValueError
        |F_x| exceeds mu F_N: the contact slides whole and no creep carries it.

    """
    traction = np.asarray(traction, dtype=float)
    limit = np.asarray(mu, dtype=float) * np.asarray(normal_force, dtype=float)
    if np.any(np.abs(traction) > limit * (1.0 + 1e-12)):
        raise ValueError('traction exceeds mu * normal_force: the contact slides whole (no creep solution)')
    with np.errstate(divide='ignore', invalid='ignore'):
        used = np.where(limit > 0.0, np.abs(traction) / limit, 0.0)
    saturation = creep_saturation(mu, normal_force, half_width, rubber)
    return -np.sign(traction) * np.where(np.isfinite(saturation), saturation, 0.0) * (
        1.0 - np.cbrt(1.0 - np.minimum(used, 1.0)))
