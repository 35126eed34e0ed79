"""The solver bench's report: its measured JSON (`tdrive_sim.bench.solver`) to markdown.

`TARGETS` holds the targets as data; `judge` applies them to a summary and `markdown` renders it.
Run it again on a kept JSON with ``tdrive bench solver --from FILE``.
"""
from __future__ import annotations

import math

from tdrive_sim.bench.report_common import machine_section

TARGETS = {
    'scalar_speedup': {'what': 'scalar call faster than brentq, ratio of medians', 'min': 10.0},
    'ns_per_element': {'what': 'vectorized closed form, ns per element', 'max': 20.0},
    'zero_failures': {'what': 'closed-form failures over the extreme grid, array and scalar', 'max': 0},
}
"""The targets: a closed form must beat the iterative solver a caller would write by an order of
magnitude per call, cost no more than a few numpy passes per element, and never fail."""


def judge(summary: dict) -> dict[str, bool]:
    """Each target met or not by a measured summary."""
    solvers = summary['grid']['solvers']
    failures = solvers['closed_form_array']['failures'] + solvers['closed_form_scalar']['failures']
    return {
        'scalar_speedup': summary['scalar']['speedup_vs_brentq'] >= TARGETS['scalar_speedup']['min'],
        'ns_per_element': summary['vectorized']['ns_per_element']['closed_form'] <= TARGETS['ns_per_element']['max'],
        'zero_failures': failures <= TARGETS['zero_failures']['max'],
    }


def axis_text(name: str, values: list[float]) -> str:
    """One grid axis for the report: angles in degrees, forces in N."""
    if name in ('alpha', 'beta', 'gamma'):
        return f'{name} {", ".join(f"{math.degrees(value):.4g}" for value in values)} deg'
    unit = '' if name == 'mu' else ' N'
    return f'{name} {", ".join(f"{value:g}" for value in values)}{unit}'


def markdown(summary: dict) -> str:
    scalar, vector, grid = summary['scalar'], summary['vectorized'], summary['grid']
    targets = summary['targets']
    machine, settings = summary['machine'], summary['settings']
    per, per_min = vector['ns_per_element'], vector['ns_per_element_min']
    mark = {True: 'met', False: 'NOT met'}
    solvers = grid['solvers']

    def kinds(name):
        by_kind = solvers[name]['by_kind']
        return ', '.join(f'{kind} {count}' for kind, count in sorted(by_kind.items())) or '-'

    lines = [
        '# Radial-preload solver: closed form against brentq and fixed point',
        '',
        f'Made by `{summary["command"]}` on {machine["date"]}.',
        '',
        'The same equation for every solver: eq. 50/54, F_y = sqrt(P^2 - (k F_y + c)^2) (docs/model.md, '
        '"The equations"; the bench: docs/numerics.md, "The radial-preload solver bench"). Closed form: '
        '`radial_preload`, input checks included. brentq: '
        '`scipy.optimize.brentq` on G(F) = F^2 + (k F + c)^2 - P^2 over [0, P], xtol = 1e-14 P; '
        'vectorized, `scipy.optimize.elementwise.find_root` (the elementwise bracketed solver) on the '
        'same G and bracket, and a Python loop of brentq over '
        f'{vector["elements_timed"]["brentq_loop"]} elements of the sweep. Fixed point: '
        f'F <- sqrt(P^2 - (k F + c)^2) from F = P, step below {settings["fixed_point_step_tol"]:g} P, at most '
        f'{settings["fixed_point_max_iterations"]} iterations, "no equilibrium" on a negative radicand '
        '(vectorized: on the elements still iterating only).',
        '',
        '## Targets',
        '',
        '| target | measured | |',
        '|---|---|---|',
        f'| scalar call >= {TARGETS["scalar_speedup"]["min"]:g}x faster than brentq | '
        f'{scalar["speedup_vs_brentq"]:.1f}x | {mark[targets["scalar_speedup"]]} |',
        f'| vectorized <= {TARGETS["ns_per_element"]["max"]:g} ns per element (n = {vector["n"]}) | '
        f'{vector["ns_per_element"]["closed_form"]:.2f} ns | {mark[targets["ns_per_element"]]} |',
        f'| zero failures over the extreme grid ({grid["points"]} points) | '
        f'{solvers["closed_form_array"]["failures"]} (array), {solvers["closed_form_scalar"]["failures"]} '
        f'(scalar) | {mark[targets["zero_failures"]]} |',
        '',
        '## Scalar call (median of repeats)',
        '',
        f'At thrust {scalar["inputs"]["thrust"]:g} N, alpha 30 deg, mu 0.8, F_t 20 N, F_z2 15 N, '
        f'F_gz 5 N: F_y = {scalar["answers_N"]["closed_form"]:.6f} N.',
        '',
        '| solver | ns per call | closed form faster by |',
        '|---|---|---|',
        f'| closed form | {scalar["median_ns"]["closed_form"]:.0f} | 1 |',
        f'| brentq | {scalar["median_ns"]["brentq"]:.0f} | {scalar["speedup_vs_brentq"]:.1f}x |',
        f'| fixed point | {scalar["median_ns"]["fixed_point"]:.0f} | '
        f'{scalar["speedup_vs_fixed_point"]:.1f}x |',
        '',
        f'## Vectorized sweep: {vector["n"]} thrust values in [0, {settings["sweep_thrust_max_N"]:g}] N, the other '
        'inputs as above',
        '',
        f'{vector["infeasible_elements"]} elements have no equilibrium (thrust below the minimum).',
        '',
        '| solver | ns per element, median | min | closed form faster by '
        '| feasible elements left unanswered |',
        '|---|---|---|---|---|',
        f'| closed form (masked array) | {per["closed_form"]:.2f} | {per_min["closed_form"]:.2f} | 1 | - |',
        f'| find_root (elementwise, bracketed) | {per["find_root"]:.0f} | {per_min["find_root"]:.0f} | '
        f'{per["find_root"] / per["closed_form"]:.0f}x | '
        f'{vector["feasible_elements_unanswered"]["find_root"]} |',
        f'| fixed point (numpy) | {per["fixed_point"]:.0f} | {per_min["fixed_point"]:.0f} | '
        f'{per["fixed_point"] / per["closed_form"]:.0f}x | '
        f'{vector["feasible_elements_unanswered"]["fixed_point"]} |',
        f'| brentq, Python loop over {vector["elements_timed"]["brentq_loop"]} elements | '
        f'{per["brentq_loop"]:.0f} | {per_min["brentq_loop"]:.0f} | '
        f'{per["brentq_loop"] / per["closed_form"]:.0f}x | - |',
        '',
        f'## Failures over the extreme grid ({grid["grid"]}: {grid["points"]} points, '
        f'{grid["feasible"]} with an equilibrium)',
        '',
        'Judged against an exact (rational) classification of the same floating-point coefficients: '
        'an answer must be finite, >= 0, on the physical branch and solve the equation to relative '
        f'residual <= {settings["residual_target"]:g}; "no equilibrium" must mean no root >= 0. `missed`: no answer '
        'where one exists; `wrong`: an answer that does not solve the equation; `false_answer`: a '
        'number where none exists; `unphysical_root`: the other root.',
        '',
        '| solver | failures | by kind |',
        '|---|---|---|',
    ]
    for name in solvers:
        lines.append(f'| {name.replace("_", " ")} | {solvers[name]["failures"]} | {kinds(name)} |')
    outcomes = solvers['fixed_point']['outcomes']
    lines += [
        '',
        f'Fixed point over the grid: {outcomes.get("converged", 0)} converged, '
        f'{outcomes.get("not_converged", 0)} did not converge in {settings["fixed_point_max_iterations"]} iterations, '
        f'{outcomes.get("undefined", 0)} stopped on a negative radicand.',
        '',
        'Why the iterative solvers fail: where k c < 0 and |c| > P >= |c| / sqrt(1 + k^2), both roots '
        'lie in (0, P], G has the same sign at both ends of the bracket and brentq (and find_root) '
        'stops without an answer; where also |c| = P exactly, G(0) = 0 and brentq returns the end point, '
        'the unphysical root 0. The fixed point diverges where |g\'| = k |k F + c| / F > 1 (about '
        'mu^2 > 1), and its first step is undefined wherever |k P + c| > P.',
        '',
        'Grid axes: ' + '; '.join(axis_text(name, values) for name, values in grid['axes'].items()) + '.',
        '',
        *machine_section(machine),
    ]
    return '\n'.join(lines) + '\n'
