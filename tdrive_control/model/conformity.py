"""The wheel's contact inside a tube: its conformity with the wall's curvature (docs/paper.md, decision 6).

The paper's Hertz law (eq. 6-9) is a sphere of radius R on a plane. Inside a tube of radius R_t the
wall is straight along the axis (the rolling direction) and concave across it: the relative radii of
curvature are R along and ``R R_t / (R_t - R)`` across. The elliptical Hertz contact is taken as that
of a sphere of their geometric mean, ``R_e = R sqrt(R_t / (R_t - R))`` (the usual equivalent radius).
A narrower tube wraps the wheel more closely: a larger R_e, a larger area and a lower pressure at the
same preload. This is the one way the paper's equations let the sleeve's diameter enter the friction
at equal preload; docs/paper.md works out how much it moves stage 6 against stage 4.
"""
from __future__ import annotations

import dataclasses
import math

from tdrive_control.model.contact import HertzContact

PROTOTYPE_TUBE_RADIUS = 0.150
"""m: the first stage's wall radius in the paper's prototype (the sleeve's 150 mm from the central
pillar; an upper bound of the inner radius, which gives the weakest conformity)."""


def tube_radius(stage_tube: int, first_radius: float = PROTOTYPE_TUBE_RADIUS, step_height: float = 0.004) -> float:
    """Wall radius (m) of stage tube k = 0, 1, 2, ...: each step moves the wall inward by step_height."""
    if stage_tube < 0:
        raise ValueError(f'stage_tube must be an integer >= 0, got {stage_tube!r}')
    radius = first_radius - stage_tube * step_height
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f'first_radius: tube {stage_tube} would have radius {radius!r} m, must be > 0')
    return radius


def conformal_radius(wheel_radius: float, wall_radius: float) -> float:
    """Equivalent Hertz radius R_e (m) of a wheel of crown radius R inside a tube of radius R_t."""
    if not (math.isfinite(wheel_radius) and wheel_radius > 0.0):
        raise ValueError(f'wheel_radius must be a finite number > 0, got {wheel_radius!r}')
    if not (math.isfinite(wall_radius) and wall_radius > wheel_radius):
        raise ValueError(f'wall_radius must exceed the wheel radius ({wheel_radius:g} m), got {wall_radius!r}')
    return wheel_radius * math.sqrt(wall_radius / (wall_radius - wheel_radius))


def conformal_contact(contact: HertzContact, wall_radius: float) -> HertzContact:
    """The point-law contact of `contact`'s wheel inside a tube of radius wall_radius."""
    if contact.law != 'point':
        raise ValueError(f"contact: the conformal radius is a point-law reading, got law {contact.law!r}")
    return dataclasses.replace(contact, radius=conformal_radius(contact.radius, wall_radius))
