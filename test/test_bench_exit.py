"""The exit bench's fit (tdrive_sim/bench/exit.py): least squares over the training crossings, scored
leave-one-run-out, on synthetic crossings whose exit travel is a known surface of the features."""
from __future__ import annotations

import numpy as np
import pytest

from tdrive_control.detector import exit_law_terms
from tdrive_sim.bench.exit import cases, fit
from tdrive_sim.cli import UsageError

TRUE_LAW = (0.6, -0.3, 0.05, 1.5, 0.4, -0.2, 0.1, 0.3, -0.5, 0.02, 0.2, 0.1, -1.0, 0.3, -0.6)


def synthetic_rows(seed: int, noise: float) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for run in range(12):
        crossings = []
        for _ in range(3):
            k, e, m, f = rng.uniform(0.3, 1.2), rng.uniform(-1.0, 0.5), rng.uniform(0.1, 0.3), rng.uniform(0.1, 0.4)
            target = float(np.dot(TRUE_LAW, exit_law_terms(k, e, m, f))) + noise * rng.standard_normal()
            crossings.append({'found': True, 'target': target, 'k': k, 'e': e, 'm': m, 'f': f, 'height_mm': 3.0,
                              'ms_per_half_width': 2000.0})
        crossings.append({'found': False})
        rows.append({'group': ('grid', 'tuning', 'shipped')[run % 3], 'crossings': crossings})
    return rows


def test_the_fit_recovers_a_known_surface_and_scores_the_law_in_use():
    result = fit(synthetic_rows(1, 0.0), TRUE_LAW)
    assert np.allclose(result['coefficients'], TRUE_LAW, atol=1e-6)
    assert result['crossings'] == 48 and result['crossings_found'] == 36 and result['points'] == 36
    for group in ('grid', 'tuning', 'shipped'):
        assert result['errors']['in use'][group]['abs_p90_ms'] == pytest.approx(0.0, abs=1e-6)
    wrong = fit(synthetic_rows(1, 0.0), tuple(c + 0.1 * (i == 0) for i, c in enumerate(TRUE_LAW)))
    # a law 0.1 half-widths long: 200 ms late at 2 s a half-width, wherever the truth is past the foot
    assert wrong['errors']['in use']['tuning']['median_ms'] == pytest.approx(200.0, abs=1.0)


def test_noise_shows_in_the_held_out_errors_not_as_a_perfect_fit():
    result = fit(synthetic_rows(2, 0.02), TRUE_LAW)
    held, inside = result['errors']['fitted, leave-one-run-out'], result['errors']['fitted, in sample']
    assert all(held[g]['abs_median_ms'] > inside[g]['abs_median_ms'] for g in ('grid', 'tuning', 'shipped'))
    assert all(10.0 < held[g]['abs_median_ms'] < 200.0 for g in ('grid', 'tuning', 'shipped'))


def test_too_few_runs_to_fit_is_a_clear_error():
    with pytest.raises(UsageError, match='fewer than three runs'):
        fit(synthetic_rows(3, 0.0)[:2], TRUE_LAW)


def test_the_training_runs_hold_no_held_out_draw():
    from tdrive_sim.envelope import held_out_cases
    from tdrive_sim.sweep import case_key
    held = {case_key(c.scene, {'overrides': ' '.join(c.overrides)}) for c in held_out_cases(200)}
    training = cases(quick=False)
    assert len(training) == 63 and not held & {c['key'] for c in training}
    assert {c['group'] for c in training} == {'grid', 'tuning', 'shipped'}
