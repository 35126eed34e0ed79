"""Smoke test of `tdrive bench solver` (tdrive_sim/bench/solver.py) with a small sweep and the coarse
grid, and of the judge its failure counts rest on."""
from __future__ import annotations

import json
import math

import pytest

from tdrive_sim import cli
from tdrive_sim.bench import solver


def test_bench_solver_writes_its_report_and_summary(tmp_path, capsys):
    out, summary_file = tmp_path / 'bench', tmp_path / 'summary.json'
    status = cli.main(['bench', 'solver', '--n', '2000', '--repeats', '3', '--grid', 'coarse',
                       '--out', str(out), '--json', str(summary_file)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    summary = json.loads(summary_file.read_text())
    assert summary == json.loads((out / 'solver.json').read_text())
    assert summary['command'].startswith('tdrive bench solver --n 2000')
    assert {'cpu', 'cores', 'python', 'numpy', 'scipy', 'date'} <= set(summary['machine'])
    grid = summary['grid']['solvers']
    assert grid['closed_form_array']['failures'] == 0 and grid['closed_form_scalar']['failures'] == 0
    # The coarse grid holds two-root points (brentq on [0, P] sees no sign change) and mu = 1.1
    # (fixed point diverges): the iterative solvers must show it.
    assert grid['brentq']['by_kind'].get('missed', 0) > 0
    assert grid['fixed_point']['failures'] > 0
    # docs/bench/solver.md: 13.1x (medians of 7 interleaved repeats); half of it here, the margin for a
    # loaded shared machine and 3 repeats (the ratio is of calls timed in turn, so load falls on both)
    assert summary['scalar']['speedup_vs_brentq'] > 6.5
    assert summary['vectorized']['n'] == 2000 and set(summary['targets']) == {
        'scalar_speedup', 'ns_per_element', 'zero_failures'}
    report = (out / 'solver.md').read_text()
    assert '| closed form array | 0 |' in report and '## Machine' in report
    assert summary['command'] in report
    # Progress on stderr, one line per phase; the summary on stdout.
    assert 'tdrive bench solver: grid: brentq' in captured.err
    assert 'targets' in captured.out and 'grid failures' in captured.out
    # the report half alone, on the kept summary: the same verdicts and the same markdown
    again = tmp_path / 'again'
    assert cli.main(['bench', 'solver', '--from', str(out / 'solver.json'), '--out', str(again)]) == 0
    assert json.loads((again / 'solver.json').read_text())['targets'] == summary['targets']
    assert (again / 'solver.md').read_text() == report


@pytest.mark.parametrize('argv, message', [
    (['--n', '0'], '--n must be a positive number'),
    (['--repeats', '0'], '--repeats must be at least 1'),
])
def test_bench_solver_rejects_bad_input_in_one_line(argv, message, capsys):
    assert cli.main(['bench', 'solver', *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and message in err


def test_judge_names_each_kind_of_failure():
    # k = 0.75, c = -120, P = 100: the roots are 80 (physical) and 35.2 (the '-' root).
    p, k, c = 100.0, 0.75, -120.0
    assert solver.judge(80.0, p, k, c, feasible=True) == 'ok'
    assert solver.judge(35.2, p, k, c, feasible=True) == 'unphysical_root'
    assert solver.judge(None, p, k, c, feasible=True) == 'missed'
    assert solver.judge(79.0, p, k, c, feasible=True) == 'wrong'
    assert solver.judge(math.nan, p, k, c, feasible=True) == 'not_finite'
    assert solver.judge(None, 90.0, k, c, feasible=False) == 'ok'
    assert solver.judge(0.0, 90.0, k, c, feasible=False) == 'false_answer'
    assert solver.has_nonnegative_root(96.0, k, c) and not solver.has_nonnegative_root(95.9, k, c)
