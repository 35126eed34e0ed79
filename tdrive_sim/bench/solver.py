"""`tdrive bench solver`: the radial-preload closed form (eq. 50/54) against iterative solvers.

All three solve F_y = sqrt(P^2 - (k F_y + c)^2) (docs/model.md, "The equations"): the closed form
`radial_preload`; `scipy.optimize.brentq` on G(F) = F^2 + (k F + c)^2 - P^2 over [0, P] (vectorized:
`scipy.optimize.elementwise.find_root` on the same bracket); and the fixed point from F = P.

Phases: scalar call time (medians of interleaved repeats), the vectorized sweep of --n thrust values
(ns per element), and failures over a grid of extreme inputs, each judged against an exact (rational)
classification of the same coefficients (`judge`). `solver_report` holds the targets as data and
renders docs/bench/solver.md (or --out) and solver.json; ``--from FILE`` reports a kept summary
again. Exit 1 if the closed form failed any grid point (a defect, unlike a timing miss). What each
solver is given, the judge's criteria and why the targets: docs/numerics.md, "The radial-preload
solver bench".
"""
from __future__ import annotations

import argparse
import itertools
import math
from fractions import Fraction

import numpy as np

from tdrive_control.model.equilibrium import InfeasibleEquilibrium, radial_preload
from tdrive_sim.bench import solver_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, machine_info, output_options, progress,
                                     read_measured, time_call, time_calls, write_report)
from tdrive_sim.cli import UsageError

NAME = 'solver'
RESIDUAL_TARGET = 1e-9
"""Relative residual above which a returned F_y counts as wrong (the judge's, not a speed target)."""
FIXED_POINT_MAX_ITERATIONS = 500
FIXED_POINT_STEP_TOL = 1e-13
BRENTQ_LOOP_SAMPLE = 2000
DEG = math.pi / 180

# The operating point of the scalar timing and of the sweep: a prototype-like steady state (eq. 50).
OPERATING_POINT = dict(alpha=30 * DEG, mu=0.8, f_t=20.0, f_z2=15.0, f_gz=5.0, beta=0.0, gamma=0.0)
OPERATING_THRUST = 100.0
SWEEP_THRUST_MAX = 400.0

# The extreme grid: every combination of these values.
GRID_AXES = {
    'full': {
        'thrust': [0.0, 1e-9, 1e-3, 1.0, 30.0, 100.0, 1e3, 1e4],
        'alpha': [0.0, 30 * DEG, 60 * DEG, 89.9 * DEG],
        'mu': [0.0, 0.3, 0.8, 1.0, 1.1, 2.0, 5.0],
        'beta': [0.0, 45 * DEG, 90 * DEG],
        'gamma': [0.0, 60 * DEG],
        'f_t': [-1e3, 0.0, 30.0, 3e3],
        'f_z2': [0.0, 15.0],
        'f_gz': [-2e3, -10.0, 0.0, 10.0, 2e3],
    },
    'coarse': {
        'thrust': [0.0, 1e-3, 30.0, 1e4],
        'alpha': [0.0, 89.9 * DEG],
        'mu': [0.0, 1.1, 5.0],
        'beta': [0.0, 90 * DEG],
        'gamma': [0.0],
        'f_t': [0.0, 30.0, 3e3],
        'f_z2': [0.0],
        'f_gz': [-2e3, 0.0, 10.0],
    },
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--n', type=int, default=1_000_000,
                        help='thrust values in the vectorized sweep (default 1e6)')
    parser.add_argument('--repeats', type=int, default=7,
                        help='timing repeats; medians are reported (default 7; slow solvers use at most 3)')
    parser.add_argument('--grid', choices=sorted(GRID_AXES), default='full',
                        help='the grid of extreme inputs for the failure counts (default full)')
    add_report_arguments(parser, NAME)


# ---------------------------------------------------------------------------------------------------
# The equation's coefficients and the judge


def coefficients(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma):
    """P, k, c of eq. 54 (eq. 50 at beta = gamma = 0), as floats."""
    k = mu * math.cos(beta)
    return math.cos(alpha) * thrust, k, f_gz - k * (f_t * math.cos(gamma) + f_z2)


def relative_residual(preload, p, k, c) -> float:
    """|F^2 + (k F + c)^2 - P^2| / max(P, m)^2 evaluated scaled (m: the smallest normal float)."""
    scale = max(p, 2.2250738585072014e-308)
    f, t = preload / scale, (k * preload + c) / scale
    return abs(f * f + t * t - (p / scale) ** 2)


def has_nonnegative_root(p, k, c) -> bool:
    """Exactly (rational arithmetic): the quadratic has a real root >= 0 (discriminant >= 0 and the
    larger root >= 0)."""
    p, k, c = Fraction(p), Fraction(k), Fraction(c)
    return (1 + k * k) * p * p - c * c >= 0 and (k * c <= 0 or c * c <= p * p)


def judge(answer, p, k, c, feasible: bool) -> str:
    """'ok' or the kind of failure of one answer (a float, or None for "no equilibrium")."""
    if answer is None:
        return 'missed' if feasible else 'ok'
    if not math.isfinite(answer):
        return 'not_finite'
    if answer < 0.0 or relative_residual(answer, p, k, c) > RESIDUAL_TARGET:
        return 'wrong' if feasible else 'false_answer'
    # The '-' branch lies below the vertex -k c / (1 + k^2) (the tolerance admits both roots where
    # they coincide to 1e-6 P, at the tangency).
    if answer < -k * c / (1.0 + k * k) - 1e-6 * p:
        return 'unphysical_root'
    return 'ok'


# ---------------------------------------------------------------------------------------------------
# The iterative solvers


def brentq_solver():
    """preload_by_brentq(thrust, alpha, mu, ...): F_y by brentq on G over [0, P], or None where brentq
    finds no sign change (it raises). A factory, so that scipy is imported once, when a phase needs
    it, and not by every `tdrive` command that builds the argument parser."""
    from scipy.optimize import brentq

    def preload_by_brentq(thrust, alpha, mu, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
        p, k, c = coefficients(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma)

        def residual(preload):
            tangential = k * preload + c
            return preload * preload + tangential * tangential - p * p

        try:
            return brentq(residual, 0.0, p, xtol=max(1e-14 * p, 5e-324))
        except ValueError:  # f(0) and f(P) of the same sign
            return None

    return preload_by_brentq


def fixed_point_outcome(thrust, alpha, mu, f_t=0.0, f_z2=0.0, f_gz=0.0, beta=0.0, gamma=0.0):
    """Fixed-point iteration of eq. 50/54 from F = P: (F_y, 'converged'), or (None, 'undefined') when
    the radicand turns negative (the iteration has no next step: reported as no equilibrium), or
    (None, 'not_converged') after FIXED_POINT_MAX_ITERATIONS."""
    p, k, c = coefficients(thrust, alpha, mu, f_t, f_z2, f_gz, beta, gamma)
    preload = p
    for _ in range(FIXED_POINT_MAX_ITERATIONS):
        tangential = k * preload + c
        radicand = p * p - tangential * tangential
        if radicand < 0.0:
            return None, 'undefined'
        following = math.sqrt(radicand)
        if abs(following - preload) <= FIXED_POINT_STEP_TOL * p:
            return following, 'converged'
        preload = following
    return None, 'not_converged'


def fixed_point_vectorized(p: np.ndarray, k: float, c: float) -> np.ndarray:
    """The fixed-point iteration over an array, on the elements still iterating only; NaN where it
    stops on a negative radicand or does not converge."""
    result = np.full(p.shape, np.nan)
    active = np.arange(p.size)
    preload = p.copy()
    for _ in range(FIXED_POINT_MAX_ITERATIONS):
        tangential = k * preload + c
        radicand = p[active] ** 2 - tangential * tangential
        defined = radicand >= 0.0
        following = np.sqrt(np.where(defined, radicand, 0.0))
        converged = defined & (np.abs(following - preload) <= FIXED_POINT_STEP_TOL * p[active])
        result[active[converged]] = following[converged]
        going_on = defined & ~converged
        active, preload = active[going_on], following[going_on]
        if not active.size:
            break
    return result


def brentq_vectorized(p: np.ndarray, k: float, c: float) -> np.ndarray:
    """scipy.optimize.elementwise.find_root on G over [0, P]; NaN where it fails (no sign change)."""
    from scipy.optimize import elementwise

    def residual(preload, p):
        tangential = k * preload + c
        return preload * preload + tangential * tangential - p * p

    found = elementwise.find_root(residual, (np.zeros_like(p), p), args=(p,),
                                  tolerances=dict(xatol=5e-324, xrtol=4 * np.finfo(float).eps))
    return np.where(found.success, found.x, np.nan)


def closed_form_or_none(**inputs):
    try:
        return radial_preload(**inputs)
    except InfeasibleEquilibrium:
        return None


# ---------------------------------------------------------------------------------------------------
# Phases


def measure_scalar(repeats: int) -> dict:
    inputs = dict(thrust=OPERATING_THRUST, **OPERATING_POINT)
    alpha, mu, f_t, f_z2, f_gz = (OPERATING_POINT[name] for name in ('alpha', 'mu', 'f_t', 'f_z2', 'f_gz'))
    thrust = OPERATING_THRUST
    preload_by_brentq = brentq_solver()
    answers = {
        'closed_form': radial_preload(**inputs),
        'brentq': preload_by_brentq(**inputs),
        'fixed_point': fixed_point_outcome(**inputs)[0],
    }
    # Keywords spelled out as a caller writes them: a **dict call costs more than the solve itself.
    # Interleaved repeats: the ratios hold on a shared machine.
    timings = time_calls({
        'closed_form': lambda: radial_preload(thrust=thrust, alpha=alpha, mu=mu, f_t=f_t, f_z2=f_z2,
                                              f_gz=f_gz),
        'brentq': lambda: preload_by_brentq(thrust, alpha, mu, f_t, f_z2, f_gz),
        'fixed_point': lambda: fixed_point_outcome(thrust, alpha, mu, f_t, f_z2, f_gz),
    }, repeats=repeats)
    return {
        'inputs': inputs,
        'answers_N': answers,
        'timings': {name: timing.as_dict() for name, timing in timings.items()},
        'median_ns': {name: timing.median_s * 1e9 for name, timing in timings.items()},
        'speedup_vs_brentq': timings['brentq'].median_s / timings['closed_form'].median_s,
        'speedup_vs_fixed_point': timings['fixed_point'].median_s / timings['closed_form'].median_s,
    }


def measure_vectorized(n: int, repeats: int) -> dict:
    thrust = np.linspace(0.0, SWEEP_THRUST_MAX, n)
    p, k, c = coefficients(thrust, **OPERATING_POINT)  # numpy broadcasts the one array through

    def closed():
        return radial_preload(thrust=thrust, **OPERATING_POINT)

    closed_result = closed()
    preload_by_brentq = brentq_solver()
    sample = np.linspace(0, n - 1, min(n, BRENTQ_LOOP_SAMPLE)).astype(int)
    timings = {'closed_form': time_call(closed, repeats=repeats)}
    # The slow ones: seconds per call at n = 1e6, so one call per repeat and at most 3 repeats.
    timings.update(time_calls({
        'find_root': lambda: brentq_vectorized(p, k, c),
        'fixed_point': lambda: fixed_point_vectorized(p, k, c),
        'brentq_loop': lambda: [preload_by_brentq(thrust[i], **OPERATING_POINT) for i in sample],
    }, repeats=min(repeats, 3), number=1))
    elements = {'closed_form': n, 'find_root': n, 'fixed_point': n, 'brentq_loop': sample.size}
    ns_per_element = {name: timing.median_s * 1e9 / elements[name] for name, timing in timings.items()}
    ns_per_element_min = {name: timing.min_s * 1e9 / elements[name] for name, timing in timings.items()}
    # Elements with an equilibrium (by the closed form's mask: the grid phase checks that mask
    # independently) that an iterative solver leaves without an answer.
    feasible = ~np.ma.getmaskarray(closed_result)
    unanswered = {
        'find_root': int(np.count_nonzero(feasible & np.isnan(brentq_vectorized(p, k, c)))),
        'fixed_point': int(np.count_nonzero(feasible & np.isnan(fixed_point_vectorized(p, k, c)))),
    }
    return {
        'n': n,
        'thrust_range_N': [0.0, SWEEP_THRUST_MAX],
        'other_inputs': OPERATING_POINT,
        'infeasible_elements': int(np.count_nonzero(~feasible)),
        'elements_timed': elements,
        'timings': {name: timing.as_dict() for name, timing in timings.items()},
        'ns_per_element': ns_per_element,
        'ns_per_element_min': ns_per_element_min,
        'feasible_elements_unanswered': unanswered,
        'speedup_vs_find_root': ns_per_element['find_root'] / ns_per_element['closed_form'],
    }


def count_failures(grid_name: str, bench_progress) -> dict:
    axes = GRID_AXES[grid_name]
    names = list(axes)
    points = [dict(zip(names, values)) for values in itertools.product(*axes.values())]
    bench_progress(f'grid: {len(points)} points, exact classification')
    exact = []
    for point in points:
        p, k, c = coefficients(**point)
        exact.append((p, k, c, has_nonnegative_root(p, k, c)))

    columns = {name: np.array([point[name] for point in points]) for name in names}
    array_result = radial_preload(**columns)
    array_answers = [None if masked else float(value)
                     for value, masked in zip(array_result.data, np.ma.getmaskarray(array_result))]
    preload_by_brentq = brentq_solver()
    fixed_point_outcomes: dict[str, int] = {}

    def fixed_point(point):
        answer, outcome = fixed_point_outcome(**point)
        fixed_point_outcomes[outcome] = fixed_point_outcomes.get(outcome, 0) + 1
        return answer

    solvers = {
        'closed_form_array': lambda i, point: array_answers[i],
        'closed_form_scalar': lambda i, point: closed_form_or_none(**point),
        'brentq': lambda i, point: preload_by_brentq(**point),
        'fixed_point': lambda i, point: fixed_point(point),
    }
    results = {}
    for solver, solve in solvers.items():
        bench_progress(f'grid: {solver}')
        kinds: dict[str, int] = {}
        examples = []
        for i, point in enumerate(points):
            p, k, c, feasible = exact[i]
            verdict = judge(solve(i, point), p, k, c, feasible)
            if verdict != 'ok':
                kinds[verdict] = kinds.get(verdict, 0) + 1
                if len(examples) < 3:
                    examples.append({'inputs': point, 'failure': verdict})
        results[solver] = {'failures': sum(kinds.values()), 'by_kind': kinds, 'examples': examples}
    results['fixed_point']['outcomes'] = fixed_point_outcomes
    feasible_count = sum(entry[3] for entry in exact)
    return {
        'grid': grid_name,
        'axes': axes,
        'points': len(points),
        'feasible': feasible_count,
        'infeasible': len(points) - feasible_count,
        'solvers': results,
    }


# ---------------------------------------------------------------------------------------------------
# Report


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench solver', f'--n {args.n}', f'--repeats {args.repeats}', f'--grid {args.grid}']
    parts += output_options(args)
    return ' '.join(parts)


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    if args.n < 1:
        raise UsageError(f'--n must be a positive number of sweep elements; got {args.n}')
    if args.repeats < 1:
        raise UsageError(f'--repeats must be at least 1; got {args.repeats}')
    check_out_dir(args.out)

    def bench_progress(message):
        progress(NAME, message)

    machine = machine_info()
    bench_progress('scalar calls')
    scalar = measure_scalar(args.repeats)
    bench_progress(f'vectorized sweep of {args.n} elements')
    vectorized = measure_vectorized(args.n, args.repeats)
    grid = count_failures(args.grid, bench_progress)

    summary = {
        'bench': NAME,
        'command': command_line(args),
        'machine': machine,
        'settings': {'residual_target': RESIDUAL_TARGET, 'fixed_point_max_iterations': FIXED_POINT_MAX_ITERATIONS,
                     'fixed_point_step_tol': FIXED_POINT_STEP_TOL, 'sweep_thrust_max_N': SWEEP_THRUST_MAX},
        'scalar': scalar,
        'vectorized': vectorized,
        'grid': grid,
    }
    return report(summary, args)


def report(summary: dict, args: argparse.Namespace) -> int:
    """Judge a measured summary, write its markdown and JSON, and print the verdicts."""
    summary['targets'] = targets = solver_report.judge(summary)
    summary['targets_met'] = all(targets.values())
    scalar, vectorized, grid = summary['scalar'], summary['vectorized'], summary['grid']
    markdown_path, json_path = write_report(NAME, solver_report.markdown(summary), summary, args.out,
                                            json_copy=args.json)

    failures = ', '.join(f'{name} {entry["failures"]}' for name, entry in grid['solvers'].items())
    print(f'scalar: closed form {scalar["median_ns"]["closed_form"]:.0f} ns, brentq '
          f'{scalar["median_ns"]["brentq"]:.0f} ns: {scalar["speedup_vs_brentq"]:.1f}x '
          f'(target >= {solver_report.TARGETS["scalar_speedup"]["min"]:g}x)')
    per = vectorized['ns_per_element']
    print(f'vectorized: {per["closed_form"]:.2f} ns/element over {vectorized["n"]} '
          f'(target <= {solver_report.TARGETS["ns_per_element"]["max"]:g}); '
          f'find_root {per["find_root"]:.0f} ns/element')
    print(f'grid failures ({grid["points"]} points): {failures}')
    print(f'targets {"met" if summary["targets_met"] else "NOT met"}: '
          + ', '.join(f'{name} {"yes" if ok else "no"}' for name, ok in targets.items()))
    print(f'report: {markdown_path}, {json_path}')
    return 0 if targets['zero_failures'] else 1
