"""Smoke test of `tdrive bench loop` (tdrive_sim/bench/loop.py): one short run of the stack with the
anchor pair, two short lockstep runs and a short profile, and the pure helpers the report rests on.
Checks that the bench measures and reports, not that this machine meets the targets."""
from __future__ import annotations

import json
import math
import os

import pytest

from tdrive_sim import cli
from tdrive_sim.bench import BENCHES, loop


@pytest.mark.ros
@pytest.mark.slow
def test_bench_loop_runs_the_stack_and_the_anchor_and_writes_its_report(tmp_path, capsys):
    out, summary_file = tmp_path / 'bench', tmp_path / 'summary.json'
    status = cli.main(['bench', 'loop', '--rates', '250', '--duration', '1.0', '--lockstep-duration', '0.3',
                       '--profile-samples', '100', '--out', str(out), '--json', str(summary_file)])
    captured = capsys.readouterr()
    assert status in (0, 1), captured.err  # 1: a target missed (no 1 kHz run here), not an error
    summary = json.loads(summary_file.read_text())
    assert summary == json.loads((out / 'loop.json').read_text())
    assert summary['command'].startswith('tdrive bench loop --rates 250 --duration 1')
    (run,) = summary['runs']
    metrics = run['plant_metrics']
    assert metrics['samples_published'] == 250 and metrics['state'] == 'finished'
    assert metrics['samples_answered'] > 0 and metrics['latency_ms']['p50'] > 0
    assert set(run['rates_hz']) == {'plant', 'stage_detector', 'preload_controller'}
    assert run['rates_hz']['plant'] > 0 and run['published']['stage_detector'] > 0
    assert run['bag_counts']['tdrive/sensors'] > 0
    # CPU is read from /proc in clock ticks (10 ms): a node idle over a 1 s run may show 0
    assert set(run['cpu_percent']) == set(loop.NODES) and all(v is not None and v >= 0
                                                              for v in run['cpu_percent'].values())
    assert sum(run['cpu_percent'].values()) > 0
    assert all(v > 0 for v in run['rss_mb'].values())
    assert len(run['load_start']) == 3 and len(run['load_end']) == 3
    ping, echo = run['anchor']['ping'], run['anchor']['echo']
    assert ping['published'] == 250 and ping['answered'] > 0 and echo['received'] > 0
    assert ping['rtt_ms']['p50'] > 0 and echo['hop_ms']['p50'] > 0
    assert run['vs_anchor']['latency_p50'] is not None
    assert 'total' in run['dropped'] and 'samples_unanswered' in run['dropped']
    # lockstep: two runs, the plant's speed, the comparison of their thrust sequences
    lockstep = summary['lockstep']
    assert len(lockstep['runs']) == 2 and all(r['speed'] > 0 for r in lockstep['runs'])
    assert 'identical' in lockstep['determinism']
    assert {'lockstep_speed_1khz', 'lockstep_deterministic', 'rate_held_1khz'} <= set(summary['targets'])
    assert summary['targets']['rate_held_1khz']['pass'] is False  # no 1 kHz run was made
    assert 'pure' in summary['profile'] and 'serialization_us' in summary['profile']
    report = (out / 'loop.md').read_text()
    for heading in ('## Targets', '## Rate held and latency', '## Messages dropped', '## CPU per node',
                    '## Lockstep', '## Profile', '## Machine'):
        assert heading in report
    assert 'PASS' in report or 'FAIL' in report
    assert 'tdrive bench loop: 250 Hz' in captured.err and 'report:' in captured.out


def test_loop_and_soak_are_registered():
    assert BENCHES['loop'][0] == 'tdrive_sim.bench.loop'
    assert BENCHES['soak'][0] == 'tdrive_sim.bench.soak'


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
    assert loop.quantile_ms(values, 0.5) == pytest.approx(51e-6)
    assert loop.quantile_ms(values, 0.99) == pytest.approx(100e-6)
    assert math.isnan(loop.quantile_ms([], 0.5))


def test_compare_thrust_finds_where_runs_part():
    a = {'stamp_ns': [0, 1, 2, 3], 'force': [1.0, 2.0, 3.0, 4.0]}
    assert loop.compare_thrust(a, dict(a))['identical'] is True
    b = {'stamp_ns': [1, 2, 3, 4], 'force': [2.0, 3.5, 4.0, 5.0]}
    result = loop.compare_thrust(a, b)
    assert result['identical'] is False and result['common_stamps'] == 3 and result['differing_values'] == 1
    assert result['max_abs_difference_N'] == pytest.approx(0.5) and result['first_difference_s'] == pytest.approx(2e-9)
    assert result['only_in_first'] == 1 and result['only_in_second'] == 1
    assert loop.compare_thrust(None, a)['identical'] is False


def test_judge_reports_each_target():
    run = {'rate_hz': 1000.0, 'rates_hz': {'plant': 1000.0, 'stage_detector': 995.0, 'preload_controller': 980.0},
           'dropped': {'total': 0, 'samples_unanswered': 0, 'unknown': []},
           'plant_metrics': {'latency_ms': {'p99': 1.5}}}
    lockstep = {'runs': [{'speed': 2.5}], 'determinism': {'identical': True}}
    targets = loop.judge([run], lockstep)
    assert targets['rate_held_1khz'] == {'pass': False, 'measured': run['rates_hz'], 'below': ['preload_controller']}
    assert targets['zero_dropped_1khz']['pass'] and targets['p99_latency_1khz']['pass']
    assert targets['lockstep_speed_1khz']['pass'] and targets['lockstep_deterministic']['pass']


def test_soak_memory_figures():
    from tdrive_sim.bench import soak
    # (t, ticks, rss kB): 100 MB for the first minute, 104 MB for the last
    samples = [(float(t), 0, 100 * 1024 if t < 60 else 104 * 1024) for t in range(0, 121)]
    growth = soak.rss_growth(samples, 0.0, 120.0)
    assert growth['first_mb'] == pytest.approx(100.0 + 4.0 / 61) and growth['last_mb'] == pytest.approx(104.0)
    assert 0.035 < growth['growth'] < 0.04 and growth['max_mb'] == pytest.approx(104.0)
    assert soak.rss_per_minute(samples, 0.0, 120.0) == [pytest.approx(100.0), pytest.approx(104.0)]
    assert soak.rss_growth([], 0.0, 120.0)['growth'] is None
