"""`tdrive bench loop` (tdrive_sim/bench/loop.py, loop_report.py, loop_profile.py): a short run of both
modes at the default rate with the anchor pair, lockstep and the profile must meet every target but
two; and the pure helpers the report rests on. A missed target fails the test: the targets are what
the default rate promises (docs/loop.md). The two exceptions are the figures this shared host moves
by a factor of two within minutes, judged by the bench's own 10 s runs (docs/bench/loop.md):
lockstep's 2x real time (1.62x-1.68x in the committed bench, 2.3x-2.5x in runs alone the same day,
1.16x in a fresh-clone CI run) is held to half real time, which a lockstep that waited out its
timeouts would miss by far; and the p99 of a 3 s run (the 8th largest of 750 latencies: one
scheduling hiccup moves it; 1.1-1.4 periods on a quiet machine, 19 in a fresh-clone CI run) is held
to 25 periods (100 ms), which a loop answering late would miss. The report must call each miss
failed."""
from __future__ import annotations

import json
import math
import os

import pytest

from tdrive_sim import cli
from tdrive_sim.bench import BENCHES, loop, loop_report
from tdrive_sim.nodes.loop_anchor import quantile_ms


@pytest.mark.ros
@pytest.mark.slow
def test_bench_loop_meets_every_target_at_the_default_rate(tmp_path, capsys):
    out, summary_file = tmp_path / 'bench', tmp_path / 'summary.json'
    status = cli.main(['bench', 'loop', '--rates', '250', '--duration', '3', '--lockstep-duration', '6',
                       '--profile-samples', '100', '--out', str(out), '--json', str(summary_file)])
    captured = capsys.readouterr()
    summary = json.loads(summary_file.read_text())
    missed = {name: t['measured'] for name, t in summary['targets'].items() if not t['pass']}
    looser = {**{f'lockstep_speed:{mode}': lambda speed: speed > 0.5 for mode in loop_report.MODES},
              **{f'p99_periods:{mode}': lambda periods: periods <= 25.0 for mode in loop_report.MODES}}
    determinism = {mode: entry['determinism'] for mode, entry in (summary.get('lockstep') or {}).items()}
    assert status == (1 if missed else 0) and set(missed) <= set(looser), (missed, determinism, captured.err[-2000:])
    assert all(looser[name](measured) for name, measured in missed.items()), missed
    assert summary == json.loads((out / 'loop.json').read_text())
    assert (out / 'loop.png').stat().st_size > 10_000
    assert set(summary['targets']) == {f'{name}:{mode}' for name in loop_report.TARGETS for mode in loop_report.MODES}
    separate, composed = summary['runs']
    assert (separate['mode'], composed['mode']) == ('separate', 'composed')
    for run in (separate, composed):
        metrics = run['plant_metrics']
        assert metrics['samples_published'] == metrics['samples_answered'] == 750 and metrics['state'] == 'finished'
        assert run['published'] == {'plant': 750, 'stage_detector': 750, 'preload_controller': 750}
        assert run['bag_counts']['tdrive/regime'] == run['bag_counts']['tdrive/thrust_cmd'] == 750
        assert run['dropped']['transport']['regimes_not_received_by_controller'] == 0
        assert all(v > 0 for v in run['cpu_percent'].values()), run['cpu_percent']
    assert set(separate['cpu_percent']) == set(loop_report.NODES)
    assert set(composed['cpu_percent']) == set(loop_report.COMPOSED_NODES)
    (anchor,) = summary['anchors']
    assert anchor['ping']['published'] == anchor['ping']['answered'] == 750 and anchor['echo']['received'] == 750
    for mode in loop_report.MODES:
        lock = summary['lockstep'][mode]
        assert lock['determinism']['identical'] and lock['determinism']['commands'] == [1501, 1501]
        assert lock['determinism']['sensors_identical']
    assert summary['profile']['callbacks']['timed_samples'] == 100
    report = (out / 'loop.md').read_text()
    assert report.count('FAIL') == len(missed) and report.count('PASS') == len(summary['targets']) - len(missed)
    assert 'report:' in captured.out


def test_loop_is_registered():
    assert BENCHES['loop'][0] == 'tdrive_sim.bench.loop'


def test_bad_input_is_one_line(capsys):
    assert cli.main(['bench', 'loop', '--rates', '0']) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and '--rates' in err


def test_read_proc_reads_this_process():
    ticks, rss_kb, state = loop.read_proc(os.getpid())
    assert ticks >= 0 and rss_kb > 1000 and state in 'RS'
    assert loop.read_proc(2 ** 22 + 12345) is None


def test_cpu_percent_over_a_window():
    tck = loop.CLK_TCK
    samples = [(0.0, 0, 0), (1.0, tck // 2, 0), (2.0, tck, 0), (3.0, tck, 0)]
    assert loop.cpu_percent(samples, 0.0, 2.0) == pytest.approx(50.0)
    assert loop.cpu_percent(samples, 2.0, 3.0) == pytest.approx(0.0)
    assert math.isnan(loop.cpu_percent(samples, 5.0, 6.0))


def test_quantile_is_the_plants():
    values = list(range(1, 101))  # ns
    assert quantile_ms(values, 0.5) == pytest.approx(51e-6)
    assert quantile_ms(values, 0.99) == pytest.approx(100e-6)
    assert math.isnan(quantile_ms([], 0.5))


def test_compare_thrust_finds_where_runs_part():
    a = {'stamp_ns': [0, 1, 2, 3], 'force': [1.0, 2.0, 3.0, 4.0]}
    assert loop.compare_thrust(a, dict(a))['identical'] is True
    b = {'stamp_ns': [1, 2, 3, 4], 'force': [2.0, 3.5, 4.0, 5.0]}
    result = loop.compare_thrust(a, b)
    assert result['identical'] is False and result['common_stamps'] == 3 and result['differing_values'] == 1
    assert result['max_abs_difference_N'] == pytest.approx(0.5) and result['first_difference_s'] == pytest.approx(2e-9)
    assert result['only_in_first'] == 1 and result['only_in_second'] == 1
    assert loop.compare_thrust(None, a)['identical'] is False


def _run(mode: str, rate: float, held: float, p99_ms: float, dropped: int = 0) -> dict:
    return {'mode': mode, 'rate_hz': rate, 'rates_hz': {'plant': rate, 'stage_detector': rate * held,
                                                        'preload_controller': rate},
            'plant_metrics': {'latency_ms': {'p99': p99_ms}},
            'dropped': {'total': dropped, 'samples_unanswered': 0}}


def test_judge_applies_each_target_at_the_default_rate_only():
    summary = {'default_rate_hz': 250.0, 'modes': ['separate', 'composed'],
               'runs': [_run('separate', 250.0, 0.996, 3.9), _run('composed', 250.0, 0.994, 4.1, dropped=1),
                        _run('separate', 1000.0, 0.5, 900.0)],
               'lockstep': {'separate': {'speed': 2.1, 'determinism': {'identical': True}},
                            'composed': {'speed': 1.9, 'determinism': {'identical': False}}}}
    verdicts = {name: t['pass'] for name, t in loop_report.judge(summary).items()}
    assert verdicts == {'rate_held:separate': True, 'dropped:separate': True, 'p99_periods:separate': True,
                        'lockstep_speed:separate': True, 'lockstep_identical:separate': True,
                        'rate_held:composed': False, 'dropped:composed': False, 'p99_periods:composed': False,
                        'lockstep_speed:composed': False, 'lockstep_identical:composed': False}
    assert loop_report.run_figures(summary['runs'][0])['p99_periods'] == pytest.approx(3.9e-3 * 250)


def test_a_missing_run_fails_its_targets():
    summary = {'default_rate_hz': 250.0, 'modes': ['separate'], 'runs': [_run('separate', 500.0, 1.0, 1.0)]}
    assert not any(t['pass'] for t in loop_report.judge(summary).values())
