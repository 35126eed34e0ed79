"""What the model computes on its default parameters: the Table 1 contact fit and the friction laws.

Used by `tdrive demo` and documented in the README; a plain dict so it serialises to JSON.
"""
from __future__ import annotations

import math

from tdrive_control.model.contact import HertzContact, fit_table1
from tdrive_control.model.equilibrium import InfeasibleEquilibrium, radial_preload, required_thrust
from tdrive_control.model.friction import RubberModel, friction_coefficient_at_preload
from tdrive_control.model.reference import TABLE1
from tdrive_control.model.regimes import REGIMES, Regime, regime_of_stage

FIT_LAWS = ('point', 'line', 'free')


def model_summary(rubber: RubberModel | None = None) -> dict:
    rubber = rubber or RubberModel()
    fits = {law: fit_table1(law) for law in FIT_LAWS}
    contact = HertzContact(e_star=rubber.e_star)
    stages = {}
    for stage, row in TABLE1.items():
        regime = regime_of_stage(stage)
        preload = row.preload_N
        speed = row.speed_mm_s * 1e-3
        depth = float(contact.depth(preload))
        coefficients = {
            r.value: float(friction_coefficient_at_preload(r, preload=preload, contact=contact, rubber=rubber,
                                                           speed=speed, slip_speed=speed))
            for r in REGIMES if r is not Regime.UNLOADED}
        stages[stage] = {
            'regime': regime.value,
            'preload_N': preload,
            'embedment_model_mm': depth * 1e3,
            'embedment_paper_mm': row.embedment_mm,
            'contact_radius_mm': float(contact.half_width(depth)) * 1e3,
            'mean_pressure_kPa': float(contact.mean_pressure(depth)) * 1e-3,
            'mu': coefficients,
            'friction_force_N': coefficients[regime.value] * preload,
        }
    equilibrium = equilibrium_summary()
    return {
        'equilibrium': equilibrium,
        'fits': {law: {'exponent': fit.exponent, 'e_star_Pa': fit.e_star, 'rms_relative_residual': fit.rms,
                       'residuals': fit.residuals, 'outlier_residuals': fit.outlier_residual}
                 for law, fit in fits.items()},
        'stages': stages,
    }


EQUILIBRIUM_EXAMPLE = dict(alpha=math.radians(15.0), f_t=3.0, f_z2=0.0, f_gz=0.98)
"""The prototype's shoe geometry and arm (alpha 15 deg, return spring 3 N, arm weight 0.98 N)."""


def equilibrium_summary() -> dict:
    """Eq. 50 / 54 at Table 1's preloads, and why the closed form is used (fixed point fails at mu > 1)."""
    rows = {}
    for stage, row in TABLE1.items():
        transitional = regime_of_stage(stage) is Regime.TRANSITIONAL_ROLLING
        angles = dict(beta=math.radians(14.0), gamma=math.radians(1.0)) if transitional else {}
        mu = 0.5  # the friction the contact transmits: about half the available at the prototype's margin
        thrust = float(required_thrust(preload=row.preload_N, mu=mu, **EQUILIBRIUM_EXAMPLE, **angles))
        back = float(radial_preload(thrust=thrust, mu=mu, **EQUILIBRIUM_EXAMPLE, **angles))
        rows[stage] = {'preload_N': row.preload_N, 'thrust_N': thrust, 'preload_back_N': back,
                       'equation': 'eq. 54 (transitional)' if transitional else 'eq. 50 (steady)'}
    mu, thrust = 1.5, 60.0
    closed = float(radial_preload(thrust=thrust, mu=mu, **EQUILIBRIUM_EXAMPLE))
    p = math.cos(EQUILIBRIUM_EXAMPLE['alpha']) * thrust
    c = EQUILIBRIUM_EXAMPLE['f_gz'] - mu * EQUILIBRIUM_EXAMPLE['f_t']
    preload, fixed_point = 0.0, 'did not converge in 200 iterations'
    for iteration in range(200):
        radicand = p * p - (mu * preload + c) ** 2
        if radicand < 0.0:
            fixed_point = f'no real value at iteration {iteration + 1} (negative radicand)'
            break
        new = math.sqrt(radicand)
        if abs(new - preload) < 1e-12 * p:
            fixed_point = f'converged to {new:.6f} N'
            break
        preload = new
    try:
        infeasible = radial_preload(thrust=2.0, mu=1.0, alpha=math.radians(15.0), f_gz=10.0)
        infeasible_message = f'returned {infeasible}'
    except InfeasibleEquilibrium as error:
        infeasible_message = str(error)
    return {'stages': rows, 'fixed_point_example': {'mu': mu, 'thrust_N': thrust, 'closed_form_N': closed,
                                                    'fixed_point': fixed_point},
            'infeasible_example': infeasible_message}


def format_model_summary(summary: dict) -> str:
    lines = ['Contact law fitted to Table 1 (preload against embedment, stages 2, 3, 4, 6; log-space least squares)',
             f"{'law':<6} {'n':>6} {'E* (MPa)':>9} {'rms':>7}   "
             'residual per stage (F_fit/F_paper - 1)   stage 5 (outlier)']
    for law, fit in summary['fits'].items():
        residuals = '  '.join(f'{s}:{r:+.3%}' for s, r in fit['residuals'].items())
        outliers = '  '.join(f'{s}:{r:+.1%}' for s, r in fit['outlier_residuals'].items())
        lines.append(f"{law:<6} {fit['exponent']:6.3f} {fit['e_star_Pa'] * 1e-6:9.4f} "
                     f"{fit['rms_relative_residual']:7.3%}   {residuals}   {outliers}")
    lines += ['', 'Friction coefficients at each Table 1 operating point (point law, default rubber)',
              f"{'stage':<6}{'regime':<22}{'F_y (N)':>8}{'d (mm)':>8}{'p (kPa)':>9}"
              f"{'static':>8}{'sliding':>8}{'steady':>8}{'transit':>8}{'F_f (N)':>9}"]
    for stage, row in summary['stages'].items():
        mu = row['mu']
        lines.append(f"{stage:<6}{row['regime']:<22}{row['preload_N']:8.2f}{row['embedment_model_mm']:8.3f}"
                     f"{row['mean_pressure_kPa']:9.1f}{mu['static']:8.3f}{mu['sliding']:8.3f}"
                     f"{mu['steady_rolling']:8.3f}{mu['transitional_rolling']:8.3f}{row['friction_force_N']:9.2f}")
    eq = summary['equilibrium']
    lines += ['', 'Radial-preload equilibrium: thrust for Table 1\'s preloads (alpha 15 deg, mu 0.5, F_t 3 N, '
                  'F_gz 0.98 N; beta 14 deg, gamma 1 deg over the step), and back']
    for stage, row in eq['stages'].items():
        lines.append(f"stage {stage}: F_y {row['preload_N']:7.3f} N <- F_p {row['thrust_N']:7.3f} N -> "
                     f"F_y {row['preload_back_N']:7.3f} N   {row['equation']}")
    fp = eq['fixed_point_example']
    lines.append(f"mu {fp['mu']}, F_p {fp['thrust_N']} N: closed form F_y = {fp['closed_form_N']:.6f} N; "
                 f"plain fixed-point iteration: {fp['fixed_point']}")
    lines.append(f"thrust 2 N against 10 N of gravity: {eq['infeasible_example']}")
    return '\n'.join(lines)
