"""What the model computes on its default parameters: the Table 1 contact fit and the friction laws.

Used by `tdrive demo` and documented in the README; a plain dict so it serialises to JSON.
"""
from __future__ import annotations

from tdrive_control.model.contact import HertzContact, fit_table1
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
    return {
        'fits': {law: {'exponent': fit.exponent, 'e_star_Pa': fit.e_star, 'rms_relative_residual': fit.rms,
                       'residuals': fit.residuals, 'outlier_residuals': fit.outlier_residual}
                 for law, fit in fits.items()},
        'stages': stages,
    }


def format_model_summary(summary: dict) -> str:
    lines = ['Contact law fitted to Table 1 (preload against embedment, stages 2, 3, 4, 6; log-space least squares)',
             f"{'law':<6} {'n':>6} {'E* (MPa)':>9} {'rms':>7}   residual per stage (F_fit/F_paper - 1)   stage 5 (outlier)"]
    for law, fit in summary['fits'].items():
        residuals = '  '.join(f'{s}:{r:+.3%}' for s, r in fit['residuals'].items())
        outliers = '  '.join(f'{s}:{r:+.1%}' for s, r in fit['outlier_residuals'].items())
        lines.append(f"{law:<6} {fit['exponent']:6.3f} {fit['e_star_Pa'] * 1e-6:9.4f} {fit['rms_relative_residual']:7.3%}"
                     f"   {residuals}   {outliers}")
    lines += ['', 'Friction coefficients at each Table 1 operating point (point law, default rubber)',
              f"{'stage':<6}{'regime':<22}{'F_y (N)':>8}{'d (mm)':>8}{'p (kPa)':>9}"
              f"{'static':>8}{'sliding':>8}{'steady':>8}{'transit':>8}{'F_f (N)':>9}"]
    for stage, row in summary['stages'].items():
        mu = row['mu']
        lines.append(f"{stage:<6}{row['regime']:<22}{row['preload_N']:8.2f}{row['embedment_model_mm']:8.3f}"
                     f"{row['mean_pressure_kPa']:9.1f}{mu['static']:8.3f}{mu['sliding']:8.3f}"
                     f"{mu['steady_rolling']:8.3f}{mu['transitional_rolling']:8.3f}{row['friction_force_N']:9.2f}")
    return '\n'.join(lines)
