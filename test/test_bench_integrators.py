"""Smoke test of `tdrive bench integrators` (tdrive_sim/bench/integrators.py) with --quick settings on a
short window of the prototype scene, and of its one-line errors on bad input."""
from __future__ import annotations

import json

import pytest

from tdrive_sim import cli
from tdrive_sim.bench import integrators


def test_bench_integrators_writes_its_report_and_summary(tmp_path, capsys):
    out, summary_file = tmp_path / 'bench', tmp_path / 'summary.json'
    status = cli.main(['bench', 'integrators', '--quick', '--scene', 'prototype', '--window', '0.5',
                       '--repeats', '1', '--out', str(out), '--json', str(summary_file)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    summary = json.loads(summary_file.read_text())
    assert summary == json.loads((out / 'integrators.json').read_text())
    assert summary['command'].startswith('tdrive bench integrators --scene prototype --window 0.5 --quick')
    assert {'cpu', 'cores', 'python', 'numpy', 'scipy', 'date'} <= set(summary['machine'])
    scene = summary['scenes']['prototype']
    # the reference and its check agree far below the errors they judge
    difference = scene['check']['difference']['headline']
    errors = [run['error']['headline'] for run in scene['runs'] if run['status'] == 'ok' and run['family'] != 'held']
    assert errors and difference < 0.1 * min(errors)
    held_errors = [run['error']['headline'] for run in scene['runs'] if run['family'] == 'held']
    assert scene['held_check']['difference']['headline'] < 0.1 * min(held_errors)
    families = {run['family'] for run in scene['runs']}
    assert {'ros2', 'ros2_unguarded', 'simulator', 'whole', 'restarted', 'held'} <= families
    ros2 = next(run for run in scene['runs'] if run['label'] == 'ROS2 h=1 ms J=20')
    # 1.41e-3 over these 0.5 s (contact and break-away, the least smooth stretch; over the 10 s of
    # docs/bench/integrators.md rolling dilutes it to 5e-5): the run is deterministic, the margin is for
    # the quick reference's own error (rtol 1e-8)
    assert ros2['status'] == 'ok' and ros2['error']['headline'] == pytest.approx(1.41e-3, rel=0.05)
    # the held-thrust runs, against the held reference: the plant as shipped, the carried LSODA peer
    held = {run['label']: run for run in scene['runs'] if run['family'] == 'held'}
    assert held['held ros2 h=1 ms']['error']['headline'] == pytest.approx(8.4e-4, rel=0.05)
    assert held['held LSODA-carried rtol=0.001']['error']['headline'] == pytest.approx(2.3e-4, rel=0.05)
    assert held['held LSODA-carried rtol=0.001']['rhs_calls'] > 4 * held['held ros2 h=1 ms']['rhs_calls']
    assert ros2['rhs_calls'] > 2 * 500 and ros2['jacobians'] >= 500 // 20 and ros2['real_time_factor'] > 0
    assert set(ros2['error']) == {'embedment', 'preload', 'x', 'headline', 'final_state'}
    # an explicit method stopped at its budget counts as a lower bound, not as a result
    rk45 = [run for run in scene['runs'] if run['method'] == 'RK45']
    assert rk45 and all(run['status'] in ('ok', 'over budget', 'skipped') for run in rk45)
    assert all(run['lower_bound'] for run in rk45 if run['status'] == 'over budget')
    assert scene['stiffness']['max_abs_lambda'] > 1e3
    assert {'1_prototype_real_time', '2_plant_vs_carried_scipy_prototype'} <= set(summary['targets'])
    assert all(target['text'].startswith(('PASS', 'FAIL')) for target in summary['targets'].values())
    report = (out / 'integrators.md').read_text()
    assert summary['command'] in report and '## Machine' in report
    assert '| ROS2 fixed step | ROS2 h=1 ms J=20 |' in report
    assert (out / 'integrators.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # progress on stderr, the summary on stdout
    assert 'tdrive bench integrators: prototype: reference Radau' in captured.err
    assert '1_prototype_real_time' in captured.out and 'report:' in captured.out
    # the report half alone, on the kept summary: the same verdicts and the same markdown
    again = tmp_path / 'again'
    assert cli.main(['bench', 'integrators', '--from', str(out / 'integrators.json'), '--out', str(again)]) == 0
    assert json.loads((again / 'integrators.json').read_text())['targets'] == summary['targets']
    assert (again / 'integrators.md').read_text() == report


@pytest.mark.parametrize('argv, message', [
    (['--window', '0'], '--window must be a positive number'),
    (['--window', '0.0005'], '--window must be a multiple of the 1 ms'),
    (['--window', 'nan'], '--window must be a positive number'),
    (['--repeats', '0'], '--repeats must be at least 1'),
    (['--scene', 'no-such-scene'], 'no-such-scene'),
    (['--scene', 'prototype', '--scene', 'prototype'], 'each scene once'),
])
def test_bench_integrators_rejects_bad_input_in_one_line(argv, message, capsys):
    assert cli.main(['bench', 'integrators', *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and message in err


def test_relative_error_is_undefined_without_a_reference_signal():
    import numpy as np

    assert integrators.relative_l2(np.array([1.0, 2.0]), np.array([1.0, 1.0])) == pytest.approx(1 / np.sqrt(2))
    assert integrators.relative_l2(np.zeros(3), np.zeros(3)) is None
