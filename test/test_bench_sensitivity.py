"""`tdrive bench sensitivity` at 200 Hz with one held-out seed: its report, and that the settings reach
the runs (a larger margin holds more preload, a slower release keeps more of it onto the next tube)."""
from __future__ import annotations

import json

import pytest

from tdrive_sim.cli import main as tdrive

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]


def test_bench_sensitivity_writes_its_report(tmp_path, capsys):
    out = tmp_path / 'bench'
    assert tdrive(['bench', 'sensitivity', '--rate', '200', '--seeds', '2', '--out', str(out)]) == 0
    capsys.readouterr()
    summary = json.loads((out / 'sensitivity.json').read_text())
    rows = {row['label']: row for row in summary['rows']}
    assert list(rows) == ['as shipped', 'traction margin -10 %', 'traction margin +10 %', 'release rate -50 %',
                          'release rate +50 %', 'as shipped, seed 2']
    assert all(row['status'] == 'deployed' for row in rows.values())

    def error(label, cell, share='0.03'):
        return rows[label]['shares'][share]['cells'][cell]

    assert error('traction margin +10 %', '4:preload_N') > error('as shipped', '4:preload_N') \
        > error('traction margin -10 %', '4:preload_N') - 1e-9
    assert error('release rate -50 %', '6:preload_N') > error('as shipped', '6:preload_N') \
        > error('release rate +50 %', '6:preload_N')
    # the step share moves labels, not the run: stage 2's cells are the same at every share
    shares = rows['as shipped']['shares']
    assert len({shares[share]['cells']['2:preload_N'] for share in shares}) == 1
    assert all(len(figures['fall_ratios']) == 2 for figures in shares.values())
    md = (out / 'sensitivity.md').read_text()
    for needle in ("## The controller's settings", "## The truth's step share", '## Held-out noise seeds',
                   '| seed 2 |', '| 3% (the plant) |', 'paper_friction.png'):
        assert needle in md, needle
    assert (out / 'paper_friction.png').read_bytes().startswith(b'\x89PNG')


@pytest.mark.parametrize('argv, name', [(['--seeds', 'two'], '--seeds'), (['--seeds', '-1'], '--seeds'),
                                        (['--rate', '0'], '--rate'), (['--workers', '0'], '--workers')])
def test_bad_input_is_a_one_line_usage_error(argv, name, capsys, tmp_path):
    assert tdrive(['bench', 'sensitivity', *argv, '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert name in err and '\n' not in err, err
