"""Helpers shared by the benches' reports (`*_report.py`): figures to text, and targets kept as data.

A target is a dict with what it measures (`what`) and one bound: `min`, `max` or `equals`
(`meets` applies it, `bound_text` writes it). Nothing here measures or imports a bench: a report
turns a kept JSON summary into markdown (``tdrive bench NAME --from FILE``).
"""
from __future__ import annotations

import math


def fmt(value, spec: str, none: str = '-') -> str:
    """`value` in format `spec`; `none` for None, NaN and infinity (the JSON keeps them as null)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return none
    return format(value, spec)


def finite_or_none(value) -> float | None:
    """A number as a float, None for None, NaN and infinity (strict JSON has no such numbers)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def short(value) -> str:
    """A measured figure for a one-line verdict: floats to 3 digits, a dict's scalar items in a row."""
    if isinstance(value, dict):
        return ', '.join(f'{k} {short(v)}' for k, v in value.items() if not isinstance(v, (dict, list)))
    if isinstance(value, float):
        return f'{value:.3g}'
    return str(value)


def verdict_lines(targets: dict) -> list[str]:
    """One line per judged target, `{name: {'pass': bool, 'measured': value}}`: name, PASS or FAIL, figure."""
    return [f"{name}: {'PASS' if target['pass'] else 'FAIL'} ({short(target['measured'])})"
            for name, target in targets.items()]


def meets(target: dict, value) -> bool:
    """Whether a measured `value` meets `target` (its `min`, `max` or `equals`); never a missing one."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return False
    if 'min' in target:
        return value >= target['min']
    if 'max' in target:
        return value <= target['max']
    return value == target['equals']


def bound_text(target: dict) -> str:
    """The target's bound as the reports write it: '>= 0.995', '<= 0', or 'yes'."""
    if 'min' in target:
        return f">= {target['min']:g}"
    if 'max' in target:
        return f"<= {target['max']:g}"
    return 'yes'


def machine_section(machine: dict) -> list[str]:
    """The report's closing section: `common.machine_info()` as a two-column table."""
    return ['## Machine', '', '| | |', '|---|---|', *(f'| {key} | {value} |' for key, value in machine.items())]
