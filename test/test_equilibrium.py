"""Tests of the radial-preload equilibrium, paper eq. 48-55 (tdrive_control/model/equilibrium.py).

The equation is checked in its original form, F_y = sqrt(P^2 - (k F_y + c)^2), through the relative
residual |F_y^2 + (k F_y + c)^2 - P^2| / P^2 (evaluated scaled by P, so tiny thrusts do not underflow;
absolute below the smallest normal float).
Infeasibility is checked independently of the library, in exact rational arithmetic (Fraction) on the
same floating-point coefficients P, k, c.
"""
from __future__ import annotations

import math
import sys
import warnings
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tdrive_control.model.equilibrium import (
    HOLD_RTOL,
    InfeasibleEquilibrium,
    minimum_thrust,
    radial_preload,
    radial_preload_coupled,
    required_thrust,
)

DEG = math.pi / 180
RESIDUAL_TARGET = 1e-9

# The extreme domain of the property tests.
thrusts = st.floats(0.0, 1e4)
alphas = st.floats(0.0, 89.9 * DEG)
mus = st.floats(0.0, 5.0)
angles = st.floats(0.0, 90 * DEG)
gravities = st.floats(-2e3, 2e3)
loads = st.floats(-3e3, 3e3)
preloads = st.floats(0.0, 1e4)
parameters = st.fixed_dictionaries(
    {'alpha': alphas, 'mu': mus, 'f_t': loads, 'f_z2': loads, 'f_gz': gravities, 'beta': angles,
     'gamma': angles})
PROPERTY = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def coefficients(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
    """P, k, c of eq. 54 as floats, computed as the equation reads."""
    k = mu * math.cos(beta)
    return math.cos(alpha) * thrust, k, f_gz - k * (f_t * math.cos(gamma) + f_z2)


def relative_residual(preload, p, k, c) -> float:
    """|F^2 + (k F + c)^2 - P^2| / max(P, m)^2, evaluated scaled. m is the smallest normal float: a
    subnormal force has fewer significant bits than the 1e-9 target needs, so below m the residual is
    absolute, in units of m^2."""
    scale = max(p, sys.float_info.min)
    f, t = preload / scale, (k * preload + c) / scale
    return abs(f * f + t * t - (p / scale) ** 2)


def has_nonnegative_root(p, k, c) -> bool:
    """Whether (1 + k^2) F^2 + 2 k c F + c^2 - P^2 = 0 has a root F >= 0, in exact arithmetic:
    the discriminant must be >= 0 and the larger root >= 0 (k c <= 0, or c^2 <= P^2)."""
    p, k, c = Fraction(p), Fraction(k), Fraction(c)
    discriminant = (1 + k * k) * p * p - c * c
    return discriminant >= 0 and (k * c <= 0 or c * c <= p * p)


def fixed_point(p, k, c, start, iterations=2000):
    """Plain fixed-point iteration F <- g(F) = sqrt(P^2 - (k F + c)^2) of eq. 50 (g clamped at 0 where
    the radicand is negative); the converged F, or None."""
    preload = start
    for _ in range(iterations):
        radicand = p * p - (k * preload + c) ** 2
        following = math.sqrt(radicand) if radicand > 0.0 else 0.0
        if abs(following - preload) <= 1e-12 * p:
            return following
        preload = following
    return None


# ---------------------------------------------------------------------------------------------------
# Values worked by hand


@pytest.mark.parametrize('inputs, expected', [
    # mu = 0, no load: F = sqrt(P^2 - 0) = P = 100.
    (dict(thrust=100.0, alpha=0.0, mu=0.0), 100.0),
    # mu = 1, no load: F^2 = P^2 - F^2, so F = P / sqrt(2) = 70.71067811865476.
    (dict(thrust=100.0, alpha=0.0, mu=1.0), 100.0 / math.sqrt(2.0)),
    # alpha = 60 deg: P = 0.5 * 200 = 100; mu = 0, gravity 60: F = sqrt(100^2 - 60^2) = 80.
    (dict(thrust=200.0, alpha=60 * DEG, mu=0.0, f_gz=60.0), 80.0),
    # Gravity against friction, two positive roots: k = 0.75, c = -120, P = 100:
    # 1.5625 F^2 - 180 F + 4400 = 0, F = (180 +- 70) / 3.125 = 80 or 35.2; the '+' root is 80
    # (check: 80^2 + (60 - 120)^2 = 6400 + 3600 = 100^2).
    (dict(thrust=100.0, alpha=0.0, mu=0.75, f_gz=-120.0), 80.0),
    # Lift-off side (k c > 0): k = 0.5, c = 30 - 0.5 (25 + 15) = 10, P = 50: the 3-4-5 triangle
    # F = 40, T = 0.5 * 40 + 10 = 30, 40^2 + 30^2 = 50^2; the other root is (-10 - 70) / 1.25 < 0.
    (dict(thrust=50.0, alpha=0.0, mu=0.5, f_t=25.0, f_z2=15.0, f_gz=30.0), 40.0),
    # Transitional (eq. 54): beta = gamma = 60 deg, mu = 1: k = cos 60 = 0.5;
    # F_t cos gamma + F_z2 = 40 * 0.5 + 10 = 30, c = 25 - 0.5 * 30 = 10; alpha = 60 deg, thrust 100:
    # P = 50, the same triangle: F = 40.
    (dict(thrust=100.0, alpha=60 * DEG, mu=1.0, f_t=40.0, f_z2=10.0, f_gz=25.0, beta=60 * DEG,
          gamma=60 * DEG), 40.0),
])
def test_radial_preload_worked_by_hand(inputs, expected):
    assert radial_preload(**inputs) == pytest.approx(expected, rel=1e-12)


def test_steady_state_is_the_transitional_equation_at_zero_angles():
    # eq. 54 with beta = gamma = 0 is eq. 50: the same bits, not merely close.
    steady = dict(thrust=321.0, alpha=0.3, mu=1.7, f_t=40.0, f_z2=-5.0, f_gz=12.0)
    assert radial_preload(**steady) == radial_preload(**steady, beta=0.0, gamma=0.0)
    assert radial_preload(**steady, beta=0.2) != radial_preload(**steady)


@pytest.mark.parametrize('inputs, expected', [
    # hypot(80, 0.75 * 80 - 120) = hypot(80, -60) = 100.
    (dict(preload=80.0, alpha=0.0, mu=0.75, f_gz=-120.0), 100.0),
    # hypot(40, 0.5 * 40 + 10) = 50, over cos 60 deg = 0.5: 100.
    (dict(preload=40.0, alpha=60 * DEG, mu=1.0, f_t=40.0, f_z2=10.0, f_gz=25.0, beta=60 * DEG,
          gamma=60 * DEG), 100.0),
    # No preload wanted, no load: no thrust.
    (dict(preload=0.0, alpha=0.4, mu=2.0), 0.0),
])
def test_required_thrust_worked_by_hand(inputs, expected):
    assert required_thrust(**inputs) == pytest.approx(expected, rel=1e-12)


def test_the_unphysical_root_is_refused_by_the_inverse():
    # 35.2 N is the '-' root of the two-root case above; the vertex is -k c / (1 + k^2) = 90 / 1.5625
    # = 57.6 N, reached at the smallest thrust |c| / sqrt(1 + k^2) = 120 / 1.25 = 96 N.
    with pytest.raises(InfeasibleEquilibrium) as error:
        required_thrust(preload=35.2, alpha=0.0, mu=0.75, f_gz=-120.0)
    message = str(error.value)
    assert '\n' not in message and '57.6 N' in message and 'unphysical' in message
    assert required_thrust(preload=57.6, alpha=0.0, mu=0.75, f_gz=-120.0) == pytest.approx(96.0)
    # Below the vertex by more than the margin HOLD_RTOL: refused; by rounding only: answered.
    with pytest.raises(InfeasibleEquilibrium):
        required_thrust(preload=57.6 * (1 - 1e-9), alpha=0.0, mu=0.75, f_gz=-120.0)
    just_below = 57.6 * (1 - 1e-15)
    thrust = required_thrust(preload=just_below, alpha=0.0, mu=0.75, f_gz=-120.0)
    back = radial_preload(thrust=thrust, alpha=0.0, mu=0.75, f_gz=-120.0)
    assert back == pytest.approx(just_below, rel=1e-9)


@pytest.mark.parametrize('inputs, needed', [
    # Tangency: |c| / sqrt(1 + k^2) = 120 / 1.25 = 96 N.
    (dict(alpha=0.0, mu=0.75, f_gz=-120.0), 96.0),
    # Lift-off: c / cos(alpha) = 10 / 0.5 = 20 N.
    (dict(alpha=60 * DEG, mu=0.5, f_t=25.0, f_z2=15.0, f_gz=30.0), 20.0),
    # No load: any thrust holds the wheel.
    (dict(alpha=0.2, mu=3.0), 0.0),
])
def test_minimum_thrust_is_the_feasibility_boundary(inputs, needed):
    assert minimum_thrust(**inputs) == pytest.approx(needed, rel=1e-12)
    # A thrust short of the limit by rounding only (1e-14 < HOLD_RTOL) is answered with the limit's root.
    for thrust in (needed, needed * (1 - 1e-14)):
        p, k, c = coefficients(thrust, **{'f_t': 0.0, 'f_z2': 0.0, 'f_gz': 0.0, 'beta': 0.0,
                                          'gamma': 0.0, **inputs})
        preload = radial_preload(thrust=thrust, **inputs)
        assert preload >= 0.0 and relative_residual(preload, p, k, c) <= 1e-12
    if needed > 0.0:
        with pytest.raises(InfeasibleEquilibrium) as error:
            radial_preload(thrust=needed * 0.999, **inputs)
        message = str(error.value)
        assert '\n' not in message and message.startswith('no equilibrium')
        assert f'needs at least {needed:.6g} N' in message


# ---------------------------------------------------------------------------------------------------
# Array calls


def test_array_call_masks_infeasible_elements_with_finite_data():
    thrust = np.array([0.0, 50.0, 95.0, 96.0, 100.0, 1e4])
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # the P = 0 and infeasible elements must not warn either
        result = radial_preload(thrust=thrust, alpha=0.0, mu=0.75, f_gz=-120.0)
    assert isinstance(result, np.ma.MaskedArray)
    assert np.ma.getmaskarray(result).tolist() == [True, True, True, False, False, False]
    assert np.isfinite(result.data).all() and (result.data[:3] == 0.0).all()
    assert result[4] == pytest.approx(80.0, rel=1e-12)


def test_array_call_broadcasts_and_keeps_its_kind_for_0d_arrays():
    result = radial_preload(thrust=np.array([[50.0], [100.0]]), alpha=0.0, mu=np.array([0.0, 1.0]))
    assert result.shape == (2, 2)
    assert result.data == pytest.approx(np.array([[50.0, 50 / math.sqrt(2)], [100.0, 100 / math.sqrt(2)]]))
    zero_d = radial_preload(thrust=np.array(10.0), alpha=0.0, mu=0.0, f_gz=20.0)
    assert isinstance(zero_d, np.ma.MaskedArray) and np.ma.getmaskarray(zero_d).item()
    # numpy scalars and ints are real numbers: a scalar call.
    assert isinstance(radial_preload(thrust=np.float32(10.0), alpha=0, mu=np.int64(0)), float)
    with pytest.raises(InfeasibleEquilibrium):
        radial_preload(thrust=np.float64(10.0), alpha=0.0, mu=0.0, f_gz=20.0)


def test_array_inverse_masks_preloads_below_the_vertex():
    result = required_thrust(preload=np.array([35.2, 57.6, 80.0]), alpha=0.0, mu=0.75, f_gz=-120.0)
    assert np.ma.getmaskarray(result).tolist() == [True, False, False]
    assert result.data == pytest.approx([0.0, 96.0, 100.0], rel=1e-12)


# ---------------------------------------------------------------------------------------------------
# Bad input: a plain ValueError, one line, naming the parameter and its range


@pytest.mark.parametrize('function, inputs, name, range_text', [
    (radial_preload, dict(thrust=-1.0, alpha=0.0, mu=0.5), 'thrust', '[0, 1e15] N'),
    (radial_preload, dict(thrust=math.nan, alpha=0.0, mu=0.5), 'thrust', '[0, 1e15] N'),
    (radial_preload, dict(thrust=math.inf, alpha=0.0, mu=0.5), 'thrust', '[0, 1e15] N'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=-0.1), 'mu', '[0, 1e6]'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=math.nan), 'mu', '[0, 1e6]'),
    (radial_preload, dict(thrust=1.0, alpha=math.pi / 2, mu=0.5), 'alpha', '[0, 90) deg'),
    (radial_preload, dict(thrust=1.0, alpha=-0.1, mu=0.5), 'alpha', '[0, 90) deg'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=0.5, beta=1.6), 'beta', '[0, 90] deg'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=0.5, gamma=-1.0), 'gamma', '[0, 90] deg'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=0.5, f_gz=math.inf), 'f_gz', '[-1e15, 1e15] N'),
    (radial_preload, dict(thrust=1.0, alpha=0.0, mu=0.5, f_t=math.nan), 'f_t', '[-1e15, 1e15] N'),
    (radial_preload, dict(thrust=np.array([1.0, math.nan]), alpha=0.0, mu=0.5), 'thrust', '[0, 1e15] N'),
    (radial_preload, dict(thrust=1.0, alpha=np.array([0.1, 1.6]), mu=0.5), 'alpha', '[0, 90) deg'),
    (required_thrust, dict(preload=-2.0, alpha=0.0, mu=0.5), 'preload', '[0, 1e15] N'),
    (required_thrust, dict(preload=2.0, alpha=math.pi / 2, mu=0.5), 'alpha', '[0, 90) deg'),
    (required_thrust, dict(preload=np.array([2.0, -2.0]), alpha=0.0, mu=0.5), 'preload', '[0, 1e15] N'),
    (minimum_thrust, dict(alpha=0.0, mu=-1.0), 'mu', '[0, 1e6]'),
])
def test_bad_input_is_a_one_line_value_error(function, inputs, name, range_text):
    with pytest.raises(ValueError) as error:
        function(**inputs)
    assert type(error.value) is ValueError  # invalid input, not an infeasible equilibrium
    message = str(error.value)
    assert '\n' not in message and message.startswith(f'{name} must be') and range_text in message


# ---------------------------------------------------------------------------------------------------
# Properties over the extreme domain


@PROPERTY
@given(thrust=thrusts, inputs=parameters)
def test_scalar_answer_solves_eq54_or_no_root_exists(thrust, inputs):
    p, k, c = coefficients(thrust, **inputs)
    try:
        preload = radial_preload(thrust=thrust, **inputs)
    except InfeasibleEquilibrium:
        assert not has_nonnegative_root(p, k, c)
        return
    assert math.isfinite(preload) and preload >= 0.0
    assert relative_residual(preload, p, k, c) <= RESIDUAL_TARGET
    # The '+' root: at or above the vertex -k c / (1 + k^2), where the preload rises with thrust.
    assert preload >= -k * c / (1.0 + k * k) - 1e-12 * p


@PROPERTY
@given(thrust=thrusts, inputs=parameters)
def test_thrust_round_trips_through_the_preload(thrust, inputs):
    try:
        preload = radial_preload(thrust=thrust, **inputs)
    except InfeasibleEquilibrium:
        return
    # Well conditioned whatever the inputs: dF_p/dF_y = sqrt(discriminant) / P vanishes at the vertex.
    assert required_thrust(preload=preload, **inputs) == pytest.approx(thrust, rel=1e-9, abs=1e-300)


@PROPERTY
@given(preload=preloads, inputs=parameters)
def test_preload_round_trips_through_the_thrust(preload, inputs):
    _, k, c = coefficients(1.0, **inputs)
    try:
        thrust = required_thrust(preload=preload, **inputs)
    except InfeasibleEquilibrium:
        # Exactly below the vertex (up to the stated margin): (1 + k^2) F + k c < 0.
        fk, fc, ff = Fraction(k), Fraction(c), Fraction(preload)
        assert (1 + fk * fk) * ff + fk * fc < HOLD_RTOL * ((1 + fk * fk) * ff + abs(fk * fc))
        return
    back = radial_preload(thrust=thrust, **inputs)
    p = math.cos(inputs['alpha']) * thrust
    # Rel 1e-9 where the problem is well conditioned; near the vertex the rounding of the thrust
    # (a few ulp of P, and of k F and c inside it) is amplified by P / sqrt(discriminant). Subnormal
    # forces are exact only to their absolute spacing, below the smallest normal float.
    # A preload answered just below the vertex (within the margin) has sqrt_discriminant < 0; the
    # bound takes its size, so a margin wider than rounding would fail here.
    sqrt_discriminant = (1.0 + k * k) * preload + k * c
    if sqrt_discriminant != 0.0:
        # (divided first: the product of two tiny forces would underflow)
        bound = 1e-9 * preload + 1e-14 * p * ((p + abs(k * preload) + abs(c)) / abs(sqrt_discriminant))
        assert abs(back - preload) <= bound + sys.float_info.min
    assert relative_residual(back, p, k, c) <= RESIDUAL_TARGET


@PROPERTY
@given(rows=st.lists(st.tuples(thrusts, parameters), min_size=1, max_size=12))
def test_array_and_scalar_paths_agree_elementwise(rows):
    columns = {name: np.array([row[1][name] for row in rows]) for name in rows[0][1]}
    thrust = np.array([row[0] for row in rows])
    result = radial_preload(thrust=thrust, **columns)
    mask = np.ma.getmaskarray(result)
    assert np.isfinite(result.data).all()
    for i, (row_thrust, inputs) in enumerate(rows):
        try:
            expected = radial_preload(thrust=row_thrust, **inputs)
        except InfeasibleEquilibrium:
            assert mask[i] and result.data[i] == 0.0
            continue
        assert not mask[i]
        assert result.data[i] == pytest.approx(expected, rel=1e-12, abs=1e-12 * row_thrust)


@PROPERTY
@given(rows=st.lists(st.tuples(preloads, parameters), min_size=1, max_size=12))
def test_array_and_scalar_inverse_agree_elementwise(rows):
    columns = {name: np.array([row[1][name] for row in rows]) for name in rows[0][1]}
    result = required_thrust(preload=np.array([row[0] for row in rows]), **columns)
    mask = np.ma.getmaskarray(result)
    for i, (preload, inputs) in enumerate(rows):
        try:
            expected = required_thrust(preload=preload, **inputs)
        except InfeasibleEquilibrium:
            assert mask[i] and result.data[i] == 0.0
            continue
        assert not mask[i] and result.data[i] == pytest.approx(expected, rel=1e-14)


def test_array_sweep_over_an_extreme_grid_is_finite_and_right():
    grid = np.meshgrid(
        np.array([0.0, 1e-300, 1e-6, 1.0, 100.0, 1e4]),           # thrust
        np.array([0.0, 45.0, 89.9]) * DEG,                          # alpha
        np.array([0.0, 0.5, 1.1, 5.0]),                             # mu
        np.array([-3e3, 0.0, 50.0]),                                # f_t
        np.array([-2e3, -10.0, 0.0, 2e3]),                          # f_gz
        np.array([0.0, 90.0]) * DEG,                                # beta
        indexing='ij')
    thrust, alpha, mu, f_t, f_gz, beta = (axis.ravel() for axis in grid)
    result = radial_preload(thrust=thrust, alpha=alpha, mu=mu, f_t=f_t, f_gz=f_gz, beta=beta)
    mask = np.ma.getmaskarray(result)
    assert np.isfinite(result.data).all()
    assert 0 < mask.sum() < mask.size
    for i in range(mask.size):
        p, k, c = coefficients(thrust[i], alpha[i], mu[i], f_t[i], 0.0, f_gz[i], beta[i], 0.0)
        if mask[i]:
            assert not has_nonnegative_root(p, k, c)
        else:
            assert relative_residual(result.data[i], p, k, c) <= RESIDUAL_TARGET


# ---------------------------------------------------------------------------------------------------
# Why the closed form: fixed-point iteration fails above mu = 1


# |g'| = k |k F + c| / F at the root: 1.21, 1.13 and 2.93 for these (about mu^2 without load; a load
# that shrinks the tangential force can bring it below 1 even at mu = 1.1, e.g. F_t = 20, F_gz = 5).
@pytest.mark.parametrize('mu, f_t, f_gz', [(1.1, 0.0, 0.0), (1.1, 0.0, -5.0), (2.0, 0.0, -30.0)])
def test_fixed_point_iteration_fails_where_the_closed_form_solves(mu, f_t, f_gz):
    thrust = 100.0
    preload = radial_preload(thrust=thrust, alpha=0.0, mu=mu, f_t=f_t, f_gz=f_gz)
    p, k, c = coefficients(thrust, 0.0, mu, f_t, 0.0, f_gz, 0.0, 0.0)
    assert relative_residual(preload, p, k, c) <= 1e-15
    assert k * abs(k * preload + c) / preload > 1.0
    # From the natural start (F = P) and from a start one part in 1e9 off the root: |g'| > 1 there.
    assert fixed_point(p, k, c, start=p) is None
    assert fixed_point(p, k, c, start=preload * (1 + 1e-9)) is None


def test_fixed_point_iteration_converges_below_mu_1():
    # The control: the same iteration finds the root where |g'| = k |T| / F < 1.
    p, k, c = coefficients(100.0, 0.0, 0.5, 20.0, 0.0, 5.0, 0.0, 0.0)
    preload = radial_preload(thrust=100.0, alpha=0.0, mu=0.5, f_t=20.0, f_gz=5.0)
    assert fixed_point(p, k, c, start=p) == pytest.approx(preload, rel=1e-10)


# ---------------------------------------------------------------------------------------------------
# Eq. 55: mu depends on the preload


def pressure_law(mu0=0.41, reference=40.0):
    """The law mu = mu0 (F / F_ref)^(-1/3): eq. 3 with the Hertz pressure p ~ F^(1/3) folded into F."""
    return lambda preload: mu0 * (preload / reference) ** (-1.0 / 3.0)


def tangential_force(preload, mu_of_preload, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
    """T(F) = mu(F) cos(beta) (F - F_t cos(gamma) - F_z2) + F_gz, as eq. 54/55 read."""
    return mu_of_preload(preload) * math.cos(beta) * (preload - f_t * math.cos(gamma) - f_z2) + f_gz


def holding(preload, p, mu_of_preload, **loads):
    """rho(F) - P: the test's own evaluation of eq. 55's residual, positive above the root."""
    return math.hypot(preload, tangential_force(preload, mu_of_preload, **loads)) - p


@pytest.mark.parametrize('inputs', [
    dict(thrust=100.0, alpha=0.0, f_gz=-120.0),                             # two positive roots: 80
    dict(thrust=50.0, alpha=0.0, f_t=25.0, f_z2=15.0, f_gz=30.0),           # lift-off side: 40
    dict(thrust=300.0, alpha=0.4, f_t=40.0, f_z2=-5.0, f_gz=12.0, beta=0.3, gamma=0.7),
])
@pytest.mark.parametrize('mu', [0.0, 0.75, 1.1, 5.0])
def test_coupled_with_constant_mu_is_the_closed_form(inputs, mu):
    try:
        closed = radial_preload(mu=mu, **inputs)
    except InfeasibleEquilibrium:
        with pytest.raises(InfeasibleEquilibrium):
            radial_preload_coupled(mu_of_preload=lambda preload: mu, **inputs)
        return
    coupled = radial_preload_coupled(mu_of_preload=lambda preload: mu, **inputs)
    assert abs(coupled - closed) <= 4 * (1e-12 + 1e-12 * closed) + 1e-13 * inputs['thrust']


@pytest.mark.parametrize('inputs', [
    dict(thrust=100.0, alpha=20 * DEG, f_t=20.0, f_z2=5.0, f_gz=3.0),
    dict(thrust=60.0, alpha=0.0),
    dict(thrust=250.0, alpha=30 * DEG, f_t=30.0, f_z2=10.0, f_gz=-8.0, beta=25 * DEG, gamma=40 * DEG),
])
def test_coupled_with_pressure_dependent_mu_solves_eq55(inputs):
    law = pressure_law()
    xtol, rtol = 1e-12, 1e-12
    preload = radial_preload_coupled(mu_of_preload=law, xtol=xtol, rtol=rtol, **inputs)
    p = math.cos(inputs['alpha']) * inputs['thrust']
    extra = {name: inputs[name] for name in ('f_t', 'f_z2', 'f_gz', 'beta', 'gamma') if name in inputs}
    # The root lies within the stated tolerance: rho - P changes sign across it.
    step = 2 * (xtol + rtol * preload)
    assert holding(preload - step, p, law, **extra) < 0.0 < holding(preload + step, p, law, **extra)
    # Eq. 55 as printed: F = sqrt(P^2 - T(F)^2).
    assert preload == pytest.approx(math.sqrt(p * p - tangential_force(preload, law, **extra) ** 2),
                                    rel=1e-9)
    # The physical root is the largest: rho stays above P between it and P.
    above = np.linspace(preload + 1e-6 * p, p, 200)
    assert all(holding(value, p, law, **extra) > 0.0 for value in above)
    # And the preload rises with the thrust.
    more = radial_preload_coupled(mu_of_preload=law, **{**inputs, 'thrust': inputs['thrust'] * 1.01})
    assert more > preload


def test_coupled_at_the_tangency_and_near_zero_preload():
    # The minimum thrust of the two-root case is 96 N (tangency at F = 57.6 N): answered, like the
    # closed form, and a hair below it refused.
    tangency = radial_preload_coupled(thrust=96.0, alpha=0.0, mu_of_preload=lambda preload: 0.75,
                                      f_gz=-120.0)
    assert tangency == pytest.approx(57.6, rel=1e-6)
    with pytest.raises(InfeasibleEquilibrium):
        radial_preload_coupled(thrust=95.9, alpha=0.0, mu_of_preload=lambda preload: 0.75, f_gz=-120.0)
    # A pressure law grows without bound as F -> 0 (eq. 3): a huge mu there is not invalid input.
    small = radial_preload_coupled(thrust=1e-3, alpha=0.0, mu_of_preload=pressure_law())
    assert 0.0 < small < 1e-3


def test_coupled_reports_infeasible_and_bad_input():
    with pytest.raises(InfeasibleEquilibrium) as error:
        radial_preload_coupled(thrust=1.0, alpha=0.0, mu_of_preload=pressure_law(), f_t=50.0)
    assert '\n' not in str(error.value) and str(error.value).startswith('no equilibrium')
    with pytest.raises(InfeasibleEquilibrium):
        radial_preload_coupled(thrust=0.0, alpha=0.0, mu_of_preload=pressure_law(), f_gz=1.0)
    assert radial_preload_coupled(thrust=0.0, alpha=0.0, mu_of_preload=pressure_law()) == 0.0
    for bad_mu in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='^mu_of_preload'):
            radial_preload_coupled(thrust=10.0, alpha=0.0, mu_of_preload=lambda preload: bad_mu)
    with pytest.raises(ValueError, match='^thrust must be a real number'):
        radial_preload_coupled(thrust=np.array([1.0, 2.0]), alpha=0.0, mu_of_preload=pressure_law())
    with pytest.raises(ValueError, match='^rtol'):
        radial_preload_coupled(thrust=10.0, alpha=0.0, mu_of_preload=pressure_law(), rtol=0.0)


@settings(max_examples=60, deadline=None)
@given(thrust=st.floats(1.0, 1e4), inputs=parameters)
def test_coupled_with_constant_mu_matches_over_the_domain(thrust, inputs):
    # Away from the tangency (2 % over the minimum thrust), where both answers are well conditioned.
    assume(thrust >= 1.02 * minimum_thrust(**inputs))
    mu = inputs.pop('mu')
    closed = radial_preload(thrust=thrust, mu=mu, **inputs)
    coupled = radial_preload_coupled(thrust=thrust, mu_of_preload=lambda preload: mu, **inputs)
    assert coupled == pytest.approx(closed, rel=1e-9, abs=1e-9 * thrust)


def test_the_residual_is_at_rounding_level_over_the_extreme_domain():
    """docs/model.md, "Numerics": over 200,000 random inputs (thrusts from 1e-300 to 1e6 N, loads
    scaled with the thrust so that about 29 % are feasible) the largest relative residual of the
    array path is 3.6e-15; held here below 1e-14 (the property tests' target is 1e-9)."""
    rng = np.random.default_rng(1)
    n = 200_000
    thrust = 10.0 ** rng.uniform(-300, 6, n)
    alpha, mu = rng.uniform(0, 89.9 * DEG, n), 10.0 ** rng.uniform(-3, 1, n)
    scale = thrust / 1e3
    f_t, f_z2 = rng.uniform(-3e3, 3e3, n) * scale, rng.uniform(-3e3, 3e3, n) * scale
    f_gz = rng.uniform(-2e3, 2e3, n) * scale
    beta, gamma = rng.uniform(0, 90 * DEG, n), rng.uniform(0, 90 * DEG, n)
    result = radial_preload(thrust=thrust, alpha=alpha, mu=mu, f_t=f_t, f_z2=f_z2, f_gz=f_gz, beta=beta,
                            gamma=gamma)
    feasible = ~np.ma.getmaskarray(result)
    assert 0.2 < feasible.mean() < 0.4
    k = mu * np.cos(beta)
    c = f_gz - k * (f_t * np.cos(gamma) + f_z2)
    p = np.cos(alpha) * thrust
    unit = np.maximum(p, sys.float_info.min)
    preload = result.data
    residual = np.abs((preload / unit) ** 2 + ((k * preload + c) / unit) ** 2 - (p / unit) ** 2)
    assert residual[feasible].max() <= 1e-14
