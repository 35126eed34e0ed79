"""Hertz contact of the rubber wheel on the tube wall (paper eq. 1, 4-9, 12), and its fit to Table 1.

`HertzContact` gives force, size and pressure as functions of the embedment depth d for two laws:
``point`` (the paper's sphere on a plane, F = 4/3 E* R^(1/2) d^(3/2)) and ``line`` (a cylinder of
width L, linearised: F = pi/4 E* L d). `fit_table1` fits E* (or the exponent too) to Table 1's wall
stages 2, 3, 4 and 6 by least squares in log space and reports stage 5, which bears on the step's
edge, as the outlier. E* is an effective stiffness of the wheel, about 0.87 MPa for the point law.

The laws, the fit and its figures: docs/model.md, "Hertz contact".
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tdrive_control.model.reference import TABLE1, TABLE1_FIT_STAGES

CONTACT_LAWS = ('point', 'line')


@dataclass(frozen=True)
class HertzContact:
    """Normal contact of the wheel: force, size and pressure as functions of the embedment depth.

    All methods take scalars or numpy arrays (depth in m, force in N) and clip negative depths or
    forces to zero: no contact, no force.
    """

    e_star: float
    """Effective contact modulus E* in Pa (eq. 12)."""
    radius: float = 0.025
    """Wheel radius R in m."""
    width: float = 0.028
    """Wheel width L in m (used by the line law)."""
    law: str = 'point'
    """'point' (sphere, eq. 8) or 'line' (cylinder)."""

    def __post_init__(self) -> None:
        if self.law not in CONTACT_LAWS:
            raise ValueError(f"law must be one of {CONTACT_LAWS}, got {self.law!r}")
        for name in ('e_star', 'radius', 'width'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a finite number > 0, got {value!r}')

    @property
    def exponent(self) -> float:
        """The exponent n in F = k d^n."""
        return 1.5 if self.law == 'point' else 1.0

    @property
    def coefficient(self) -> float:
        """The coefficient k in F = k d^n (N / m^n)."""
        if self.law == 'point':
            return 4.0 / 3.0 * self.e_star * math.sqrt(self.radius)
        return math.pi / 4.0 * self.e_star * self.width

    def force(self, depth):
        """Normal force F(d) in N (eq. 8 for the point law)."""
        return self.coefficient * np.maximum(depth, 0.0) ** self.exponent

    def depth(self, force):
        """Embedment depth d(F) in m: the inverse of `force`."""
        return (np.maximum(force, 0.0) / self.coefficient) ** (1.0 / self.exponent)

    def stiffness(self, depth):
        """Contact stiffness dF/dd in N/m."""
        return self.exponent * self.coefficient * np.maximum(depth, 0.0) ** (self.exponent - 1.0)

    def half_width(self, depth):
        """Contact radius (point) or half-width (line) a = sqrt(R d) in m (eq. 6)."""
        return np.sqrt(self.radius * np.maximum(depth, 0.0))

    def area(self, depth):
        """Contact area in m^2: pi a^2 (point) or 2 a L (line)."""
        a = self.half_width(depth)
        return np.pi * a * a if self.law == 'point' else 2.0 * a * self.width

    def peak_pressure(self, depth):
        """Peak (centre) pressure p0 in Pa (eq. 7 for the point law)."""
        root = np.sqrt(np.maximum(depth, 0.0) / self.radius)
        scale = 2.0 / math.pi if self.law == 'point' else 0.5
        return scale * self.e_star * root

    def mean_pressure(self, depth):
        """Mean contact pressure F / A in Pa: 2/3 p0 (point) or pi/4 p0 (line)."""
        ratio = 2.0 / 3.0 if self.law == 'point' else math.pi / 4.0
        return ratio * self.peak_pressure(depth)

    def mean_pressure_at_force(self, force):
        """Mean contact pressure in Pa at a normal force in N."""
        return self.mean_pressure(self.depth(force))


@dataclass(frozen=True)
class ContactFit:
    """A fit of F = k d^n to Table 1's preload against embedment."""

    law: str
    """'point', 'line' or 'free' (exponent fitted too)."""
    exponent: float
    coefficient: float
    e_star: float
    """E* in Pa for the point and line laws; for 'free' the point-law E* at the mean fitted depth."""
    residuals: dict[int, float]
    """Relative residual (F_fit / F_paper - 1) per fitted stage."""
    rms: float
    outlier_residual: dict[int, float]
    """Relative residual of the stages left out of the fit (stage 5)."""


def fit_table1(law: str = 'point', radius: float = 0.025, width: float = 0.028) -> ContactFit:
    """Fit the contact law to Table 1 (stages 2, 3, 4, 6) by least squares in log space.

    Log space weighs every stage by its relative error, which is how the table's values compare.

    Parameters
    ----------
    law : str
        'point', 'line', or 'free' (the exponent fitted as well: a check on the point law's 3/2).
    radius : float
        Wheel radius R (m).
    width : float
        Wheel width L (m), used by the line law.

    Returns
    -------
    ContactFit
        The fitted law, its E*, the residual of each fitted stage and of stage 5.

    Raises
    ------
    ValueError
        `law` is none of the three.

    """
    depth = np.array([TABLE1[s].embedment_mm * 1e-3 for s in TABLE1_FIT_STAGES])
    force = np.array([TABLE1[s].preload_N for s in TABLE1_FIT_STAGES])
    log_d, log_f = np.log(depth), np.log(force)
    if law == 'free':
        exponent, log_k = np.polyfit(log_d, log_f, 1)
    elif law in CONTACT_LAWS:
        exponent = HertzContact(1.0, radius, width, law).exponent
        log_k = float(np.mean(log_f - exponent * log_d))
    else:
        raise ValueError(f"law must be one of {CONTACT_LAWS + ('free',)}, got {law!r}")
    coefficient = float(np.exp(log_k))
    if law == 'line':
        e_star = coefficient / (math.pi / 4.0 * width)
    elif law == 'point':
        e_star = coefficient / (4.0 / 3.0 * math.sqrt(radius))
    else:
        mean_depth = float(np.exp(np.mean(log_d)))
        secant = coefficient * mean_depth ** exponent / mean_depth ** 1.5
        e_star = secant / (4.0 / 3.0 * math.sqrt(radius))

    def residual(stage: int) -> float:
        row = TABLE1[stage]
        return float(coefficient * (row.embedment_mm * 1e-3) ** exponent / row.preload_N - 1.0)

    residuals = {s: residual(s) for s in TABLE1_FIT_STAGES}
    outliers = {s: residual(s) for s in TABLE1 if s not in TABLE1_FIT_STAGES}
    rms = float(np.sqrt(np.mean(np.square(list(residuals.values())))))
    return ContactFit(law, float(exponent), coefficient, float(e_star), residuals, rms, outliers)
