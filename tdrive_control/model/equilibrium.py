"""Radial-preload equilibrium of the drive wheel and its inverse (paper eq. 48-55).

Eq. 50 (one surface) and eq. 54 (over a step) are one quadratic in the preload F_y, solved in closed
form on its physical ('+') root; eq. 55 (friction that depends on the preload) is solved with a
bracketed method. Derivation, root choice, numerics and tolerances: docs/model.md, "The preload
equilibrium".

Contract: scalar calls (every argument a real number) return a float or raise
`InfeasibleEquilibrium` with a one-line cause; array calls broadcast their arguments and return a
`numpy.ma.MaskedArray`, masked (data 0.0) where no equilibrium exists, never NaN. Invalid input
raises `ValueError` naming the parameter and its range: forces within 1e15 N (thrust and preload
>= 0), mu in [0, 1e6], alpha in [0, pi/2), beta and gamma in [0, pi/2] (radians).
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Callable

import numpy as np

__all__ = [
    'InfeasibleEquilibrium',
    'minimum_thrust',
    'radial_preload',
    'radial_preload_coupled',
    'required_thrust',
]

FORCE_LIMIT = 1e15
"""Largest force magnitude accepted (N): far beyond any device, small enough that nothing overflows."""
MU_LIMIT = 1e6
"""Largest friction coefficient accepted."""
HOLD_RTOL = 1e-12
"""Relative margin by which a thrust may fall short of `minimum_thrust` and still be answered."""

_HALF_PI = math.pi / 2
_HOLD = 1.0 - HOLD_RTOL
_cos = math.cos  # bound once: the scalar path saves the attribute lookups
_sqrt = math.sqrt


class InfeasibleEquilibrium(ValueError):
    """No equilibrium exists for these inputs (scalar calls); the message is one line with the cause."""


# ---------------------------------------------------------------------------------------------------
# Input checks


# name -> (low, high, the allowed range in words). Every range is closed except alpha's, which is
# open at 90 deg.
_RANGES = {
    'thrust': (0.0, FORCE_LIMIT, 'a finite force in [0, 1e15] N'),
    'preload': (0.0, FORCE_LIMIT, 'a finite force in [0, 1e15] N'),
    'f_t': (-FORCE_LIMIT, FORCE_LIMIT, 'a finite force in [-1e15, 1e15] N'),
    'f_z2': (-FORCE_LIMIT, FORCE_LIMIT, 'a finite force in [-1e15, 1e15] N'),
    'f_gz': (-FORCE_LIMIT, FORCE_LIMIT, 'a finite force in [-1e15, 1e15] N'),
    'mu': (0.0, MU_LIMIT, 'a friction coefficient in [0, 1e6]'),
    'alpha': (0.0, _HALF_PI, 'an angle in [0, 90) deg, in radians [0, pi/2); at 90 deg the thrust has '
                             'no component along the arm (cos alpha = 0) and the inverse is singular'),
    'beta': (0.0, _HALF_PI, 'an angle in [0, 90] deg, in radians [0, pi/2]'),
    'gamma': (0.0, _HALF_PI, 'an angle in [0, 90] deg, in radians [0, pi/2]'),
}


def _bad_value(name: str, value) -> ValueError:
    shown = f'{value!r}'
    if name in ('alpha', 'beta', 'gamma') and isinstance(value, float) and math.isfinite(value):
        shown = f'{value!r} rad ({math.degrees(value):.6g} deg)'
    return ValueError(f'{name} must be {_RANGES[name][2]}; got {shown}')


def _in_range(name: str, value):
    """`value` (a float or an array) within its range; NaN is never within."""
    low, high, _ = _RANGES[name]
    return (low <= value) & ((value < high) if name == 'alpha' else (value <= high))


def _checked_scalars(**values: float) -> None:
    """Raise the ValueError of the first value outside its range (NaN fails every comparison)."""
    for name, value in values.items():
        if not _in_range(name, value):
            raise _bad_value(name, value)


def _checked_array(name: str, value) -> np.ndarray:
    """`value` as a float64 array, checked against its range with two reductions (no temporaries)."""
    array = np.asarray(value, dtype=np.float64)
    if array.size:
        # min and max propagate NaN, which then fails the range test like any value outside.
        if not _in_range(name, np.array([array.min(), array.max()])).all():
            first_bad = array.reshape(-1)[np.argmin(_in_range(name, array).reshape(-1))]
            raise _bad_value(name, float(first_bad))
    return array


def _is_scalar_call(*values) -> bool:
    return all(isinstance(value, numbers.Real) for value in values)


# ---------------------------------------------------------------------------------------------------
# Coefficients of the quadratic


def _coefficients(scalar: bool, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
    """cos(alpha), k, c and s = sqrt(1 + k^2), the inputs checked first: as floats with the math
    module for a scalar call, as arrays with numpy otherwise; the same operations in the same order
    as the fast path of radial_preload (mu <= 1e6, so k^2 cannot overflow)."""
    inputs = dict(alpha=alpha, mu=mu, f_t=f_t, f_z2=f_z2, f_gz=f_gz, beta=beta, gamma=gamma)
    if scalar:
        inputs = {name: float(value) for name, value in inputs.items()}
        _checked_scalars(**inputs)
        functions = math
    else:
        inputs = {name: _checked_array(name, value) for name, value in inputs.items()}
        functions = np
    k = inputs['mu'] * functions.cos(inputs['beta'])
    c = inputs['f_gz'] - k * (inputs['f_t'] * functions.cos(inputs['gamma']) + inputs['f_z2'])
    return functions.cos(inputs['alpha']), k, c, functions.sqrt(1.0 + k * k)


def _hold_limit(k, c, s):
    """The smallest P = cos(alpha) F_p with an equilibrium: c where k c > 0 (lift-off), else
    |c| / s (tangency of the two roots)."""
    if np.ndim(k) == 0 and np.ndim(c) == 0:
        return c if k * c > 0.0 else abs(c) / s
    return np.where(k * c > 0.0, c, np.abs(c) / s)


def _no_hold_message(thrust: float, k: float, c: float, needed: float) -> str:
    if k * c > 0.0:
        return (f'no equilibrium: thrust {thrust:.6g} N is outweighed by the tangential load '
                f'F_gz - k (F_t cos gamma + F_z2) = {c:.6g} N, so the preload would have to be negative '
                f'(needs at least {needed:.6g} N)')
    return (f'no equilibrium: thrust {thrust:.6g} N cannot hold the wheel against the tangential load '
            f'|F_gz - k (F_t cos gamma + F_z2)| = {abs(c):.6g} N (needs at least {needed:.6g} N)')


# ---------------------------------------------------------------------------------------------------
# The forward problem: preload from thrust (eq. 50, 54)


def radial_preload(*, thrust, alpha, mu, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
    """The radial preload F_y in equilibrium with the thrust F_p: eq. 50, or eq. 54 where beta or gamma
    is nonzero; the physical ('+') root of the quadratic (docs/model.md, "Which root").

    Parameters
    ----------
    thrust : float or array_like
        Thrust F_p of the preload motor (N), in [0, 1e15].
    alpha : float or array_like
        Angle between the thrust and the arm's horizontal component (rad), in [0, pi/2).
    mu : float or array_like
        Friction coefficient at the contact, in [0, 1e6].
    f_t, f_z2 : float or array_like
        Force components of the wheel's equilibrium (N).
    f_gz : float or array_like
        Gravity along the tube (N); zero in orbit.
    beta : float or array_like
        Inclination at the contact point on the step (rad), in [0, pi/2]; 0 on one surface.
    gamma : float or array_like
        Clamping angle of the elastic force (rad), in [0, pi/2]; 0 on one surface.

    Returns
    -------
    float or numpy.ma.MaskedArray
        F_y (N). For arrays, of the broadcast shape and masked (data 0.0) where no equilibrium exists.

    Raises
    ------
    InfeasibleEquilibrium
        Scalar call with a thrust below `minimum_thrust`.
    ValueError
        An argument outside its range (scalar and array calls).

    """
    # The fast path takes Python floats only; it is timed against brentq, with a target of 10x
    # faster, so the checks and the coefficients are inline here (the same operations, in the same
    # order, as _coefficients and the array branches). Other real numbers come back as floats.
    if not (type(thrust) is type(alpha) is type(mu) is type(f_t) is type(f_z2) is type(f_gz)
            is type(beta) is type(gamma) is float):
        if _is_scalar_call(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
            return radial_preload(thrust=float(thrust), alpha=float(alpha), mu=float(mu),
                                  f_t=float(f_t), f_z2=float(f_z2), f_gz=float(f_gz),
                                  beta=float(beta), gamma=float(gamma))
        return _radial_preload_array(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    if not (0.0 <= thrust <= FORCE_LIMIT and 0.0 <= alpha < _HALF_PI and 0.0 <= mu <= MU_LIMIT
            and -FORCE_LIMIT <= f_t <= FORCE_LIMIT and -FORCE_LIMIT <= f_z2 <= FORCE_LIMIT
            and -FORCE_LIMIT <= f_gz <= FORCE_LIMIT and 0.0 <= beta <= _HALF_PI
            and 0.0 <= gamma <= _HALF_PI):
        _checked_scalars(thrust=thrust, alpha=alpha, mu=mu, f_t=f_t, f_z2=f_z2, f_gz=f_gz, beta=beta,
                         gamma=gamma)
    # cos(0) = 1 exactly, so skipping it at zero angles (the steady state, eq. 50) changes no bit.
    k = mu * _cos(beta) if beta else mu
    c = f_gz - k * ((f_t * _cos(gamma) if gamma else f_t) + f_z2)
    cos_alpha = _cos(alpha)
    p = cos_alpha * thrust
    kc = k * c
    if kc > 0.0:
        if p < c * _HOLD:
            raise InfeasibleEquilibrium(_no_hold_message(thrust, k, c, c / cos_alpha))
        r = c / p
        num = 1.0 - r * r
        if num < 0.0:  # P short of c by less than HOLD_RTOL: the lift-off root 0
            num = 0.0
        return p * num / (k * r + _sqrt(num + k * k))
    s = _sqrt(1.0 + k * k)
    limit = (-c if c < 0.0 else c) / s
    if p < limit * _HOLD:
        raise InfeasibleEquilibrium(_no_hold_message(thrust, k, c, limit / cos_alpha))
    if p == 0.0:  # then c = 0 too: no thrust, no load, no preload
        return 0.0
    u = limit / p
    root = 1.0 - u * u
    if root < 0.0:  # P short of the tangency by less than HOLD_RTOL: the double root
        root = 0.0
    return (p * _sqrt(root) - kc / s) / s


def _radial_preload_array(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
    thrust = _checked_array('thrust', thrust)
    cos_alpha, k, c, s = _coefficients(False, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    shape = np.broadcast_shapes(thrust.shape, cos_alpha.shape, c.shape)
    p = np.multiply(thrust, cos_alpha)
    kc = k * c
    # Infeasible elements and P = 0 make inf and NaN in the temporaries; the clamps in the branches
    # map them to finite values and the mask covers them, so the warnings would only be noise.
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        if np.ndim(kc) == 0:  # one branch for the whole array: the common sweep over thrust
            preload, infeasible = (_lift_off_branch(p, k, c, shape) if kc > 0.0
                                   else _tangency_branch(p, k, c, s, shape))
        else:
            lift_off = kc > 0.0
            preload_t, infeasible_t = _tangency_branch(p, k, c, s, shape)
            preload_l, infeasible_l = _lift_off_branch(p, k, c, shape)
            preload = np.where(lift_off, preload_l, preload_t)
            infeasible = np.where(lift_off, infeasible_l, infeasible_t)
    return _masked(preload, infeasible)


def _tangency_branch(p, k, c, s, shape):
    """The '+' root where k c <= 0: (P sqrt(1 - u^2) - k c / s) / s with u = |c| / (s P), computed in
    one array of the result's shape; and the mask of P below the tangency limit |c| / s."""
    limit = np.abs(c) / s
    infeasible = p < limit * _HOLD
    root = np.divide(limit, p, out=np.empty(shape))
    np.multiply(root, root, out=root)
    np.subtract(1.0, root, out=root)
    np.fmax(root, 0.0, out=root)  # fmax also maps the NaN of 0/0 (P = 0 = c) to 0
    np.sqrt(root, out=root)
    np.multiply(p, root, out=root)
    np.subtract(root, k * c / s, out=root)
    np.divide(root, s, out=root)
    return root, infeasible


def _lift_off_branch(p, k, c, shape):
    """The '+' root where k c > 0: P (1 - r^2) / (k r + sqrt(1 - r^2 + k^2)) with r = c / P; and the
    mask of P below the lift-off limit c."""
    infeasible = p < c * _HOLD
    r = np.divide(c, p, out=np.empty(shape))
    num = np.multiply(r, r)
    np.subtract(1.0, num, out=num)
    np.fmax(num, 0.0, out=num)  # a P short of c by less than HOLD_RTOL gives the lift-off root 0
    den = np.add(num, k * k)
    np.sqrt(den, out=den)
    np.multiply(r, k, out=r)
    np.add(r, den, out=den)
    np.multiply(p, num, out=num)
    np.divide(num, den, out=num)
    return num, infeasible


def _masked(values, infeasible) -> np.ma.MaskedArray:
    """`values` as a MaskedArray masked where infeasible, with 0.0 under the mask (one shape for both)."""
    shape = np.broadcast_shapes(np.shape(values), np.shape(infeasible))
    values = np.broadcast_to(values, shape).copy() if np.shape(values) != shape else np.asarray(values)
    infeasible = np.broadcast_to(infeasible, shape).copy() if np.shape(infeasible) != shape \
        else np.asarray(infeasible)
    if infeasible.any():
        np.copyto(values, 0.0, where=infeasible)
    return np.ma.MaskedArray(values, mask=infeasible, copy=False)


# ---------------------------------------------------------------------------------------------------
# The smallest thrust that holds the wheel


def minimum_thrust(*, alpha, mu, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
    """The smallest thrust F_p for which eq. 50/54 has an equilibrium (docs/model.md, "Feasibility").

    c / cos(alpha) where k c > 0 (less would need a negative preload), |c| / (sqrt(1 + k^2) cos(alpha))
    otherwise (less makes the discriminant negative).

    Parameters
    ----------
    alpha, mu, f_t, f_z2, f_gz, beta, gamma : float or array_like
        As in `radial_preload`.

    Returns
    -------
    float or numpy.ndarray
        The thrust (N): a float for scalar arguments, a plain (always finite) array for arrays.

    """
    scalar = _is_scalar_call(alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    cos_alpha, k, c, s = _coefficients(scalar, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    return _hold_limit(k, c, s) / cos_alpha


# ---------------------------------------------------------------------------------------------------
# The inverse: thrust for a wanted preload


def required_thrust(*, preload, alpha, mu, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
    """The thrust F_p that holds the radial preload F_y in equilibrium: eq. 50/54 solved for F_p,
    hypot(F_y, k F_y + c) / cos(alpha) (docs/model.md, "The inverse").

    A preload below the vertex -k c / (1 + k^2), by more than `HOLD_RTOL`, lies on the unphysical
    root and is infeasible: at the thrust the formula gives, the equilibrium is a larger preload.

    Parameters
    ----------
    preload : float or array_like
        The wanted radial preload F_y (N), in [0, 1e15].
    alpha, mu, f_t, f_z2, f_gz, beta, gamma : float or array_like
        As in `radial_preload`.

    Returns
    -------
    float or numpy.ma.MaskedArray
        F_p (N). For arrays, of the broadcast shape and masked (data 0.0) below the vertex.

    Raises
    ------
    InfeasibleEquilibrium
        Scalar call with a preload below the vertex.
    ValueError
        An argument outside its range.

    """
    if _is_scalar_call(preload, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
        preload = float(preload)
        _checked_scalars(preload=preload)
        cos_alpha, k, c, s = _coefficients(True, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
        tangential = k * preload + c
        # (1 + k^2) F + k c = F + k T < 0 means F is below the vertex; the margin lets the vertex
        # itself, as radial_preload returns it at the tangency, through despite rounding.
        if preload + k * tangential < -HOLD_RTOL * (preload + abs(k * tangential)):
            vertex = -k * c / (s * s)
            raise InfeasibleEquilibrium(
                f'no equilibrium on the physical branch: preload {preload:.6g} N is below the smallest '
                f'preload any thrust holds, {vertex:.6g} N (at thrust {abs(c) / s / cos_alpha:.6g} N); '
                f'smaller preloads lie on the unphysical root, where preload would fall as thrust rises')
        return math.hypot(preload, tangential) / cos_alpha
    preload = _checked_array('preload', preload)
    cos_alpha, k, c, s = _coefficients(False, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    tangential = k * preload + c
    k_tangential = k * tangential
    below_vertex = preload + k_tangential < -HOLD_RTOL * (preload + np.abs(k_tangential))
    return _masked(np.hypot(preload, tangential) / cos_alpha, below_vertex)


# ---------------------------------------------------------------------------------------------------
# Eq. 55: friction coefficient that depends on the preload


def radial_preload_coupled(*, thrust, alpha, mu_of_preload: Callable[[float], float], f_t=0.0,
                           f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0, xtol: float = 1e-12,
                           rtol: float = 1e-12) -> float:
    """The radial preload F_y of eq. 50/54 when mu = mu_of_preload(F_y) (eq. 55), scalars only.

    One nonlinear equation, rho(F_y) = hypot(F_y, T(F_y)) = P: bounded Brent minimisation of rho on
    [0, P], then `scipy.optimize.brentq` on [argmin, P] (docs/model.md, "Eq. 55").

    Parameters
    ----------
    thrust : float
        Thrust F_p of the preload motor (N), in [0, 1e15].
    alpha : float
        Angle between the thrust and the arm's horizontal component (rad), in [0, pi/2).
    mu_of_preload : callable
        F_y -> mu. Called with floats in (0, P], P = cos(alpha) thrust; must return a finite
        coefficient >= 0 (it may grow without bound as F_y -> 0, as eq. 3 does).
    f_t, f_z2 : float
        Force components of the wheel's equilibrium (N).
    f_gz : float
        Gravity along the tube (N); zero in orbit.
    beta, gamma : float
        Inclination at the step's contact point and clamping angle of the elastic force (rad), in
        [0, pi/2].
    xtol : float
        Absolute tolerance on F_y (N), > 0.
    rtol : float
        Relative tolerance on F_y, in [4 eps, 1).

    Returns
    -------
    float
        F_y (N), with |F_y - F_y*| <= xtol + rtol |F_y*| for the physical root F_y*.

    Raises
    ------
    InfeasibleEquilibrium
        No root lies in [0, P].
    ValueError
        An argument outside its range, or mu_of_preload returning a value that is not a finite
        coefficient >= 0.

    """
    values = dict(alpha=alpha, f_t=f_t, f_z2=f_z2, f_gz=f_gz, beta=beta, gamma=gamma, thrust=thrust)
    for name, value in values.items():
        if not isinstance(value, numbers.Real):
            raise ValueError(f'{name} must be a real number for the coupled solve (scalar only); '
                             f'got {type(value).__name__}')
    values = {name: float(value) for name, value in values.items()}
    _checked_scalars(**values)
    if not callable(mu_of_preload):
        raise ValueError(f'mu_of_preload must be a callable F_y -> mu; '
                         f'got {type(mu_of_preload).__name__}')
    if not (xtol > 0.0 and math.isfinite(xtol)):
        raise ValueError(f'xtol must be a finite tolerance > 0 N; got {xtol!r}')
    if not (4 * np.finfo(float).eps <= rtol < 1.0):
        raise ValueError(f'rtol must be in [4 eps, 1) = [{4 * np.finfo(float).eps:.3g}, 1); got {rtol!r}')

    cos_beta = math.cos(values['beta'])
    held_load = values['f_t'] * math.cos(values['gamma']) + values['f_z2']
    p = math.cos(values['alpha']) * values['thrust']
    f_gz = values['f_gz']
    if p == 0.0:
        # Only F_y = 0 is left, and it balances only when the load vanishes whatever mu is.
        if held_load == 0.0 and f_gz == 0.0:
            return 0.0
        raise InfeasibleEquilibrium(
            f'no equilibrium: thrust {values["thrust"]:.6g} N gives no thrust along the arm, and the '
            f'tangential load is not zero (F_gz = {f_gz:.6g} N, F_t cos gamma + F_z2 = {held_load:.6g} N)')

    def holding(preload) -> float:
        """rho(F_y): the thrust component along the arm that holds preload F_y."""
        preload = float(preload)  # the scipy solvers pass numpy floats
        mu = float(mu_of_preload(preload))
        # No upper bound here: a pressure law such as eq. 3 grows without bound as F_y -> 0, and a huge
        # mu only makes rho large (hypot does not overflow), which the solvers handle.
        if not (0.0 <= mu < math.inf):
            raise ValueError(f'mu_of_preload({preload!r}) returned {mu!r}; it must be a finite '
                             f'friction coefficient >= 0')
        return math.hypot(preload, mu * cos_beta * (preload - held_load) + f_gz)

    # Imported here: scipy.optimize costs a noticeable import time that the closed form never needs.
    from scipy.optimize import brentq, minimize_scalar

    # The minimizer's tolerance sets only how close to the tangency a thrust may be and still be found.
    lowest = minimize_scalar(holding, bounds=(0.0, p), method='bounded',
                             options={'xatol': max(xtol, rtol * p)})
    if lowest.fun > p * (1.0 + HOLD_RTOL):
        raise InfeasibleEquilibrium(
            f'no equilibrium: thrust {values["thrust"]:.6g} N cannot hold the wheel: holding any '
            f'preload in [0, {p:.6g}] N needs at least {lowest.fun:.6g} N along the arm '
            f'(at F_y = {lowest.x:.6g} N), more than cos(alpha) F_p = {p:.6g} N')
    if lowest.fun >= p:  # at the tangency, within the margin of the closed form: the double root
        return float(lowest.x)
    return brentq(lambda preload: holding(preload) - p, lowest.x, p, xtol=xtol, rtol=rtol)
