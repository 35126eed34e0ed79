"""`tdrive bench detector`'s scoring, split and learned-peer features, on small synthetic arrays."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tdrive_sim.bench import detector as bench
from tdrive_sim.bench import learned

MS = 1e-3


def _errors(true, detected):
    t = np.arange(len(true)) * MS
    return [None if c['error_s'] is None else round(c['error_s'] / MS, 9)
            for c in bench.change_errors(np.array(true), np.array(detected), t)]


def test_change_time_error_is_signed_early_late_and_missed():
    # 0 -> 1 at 2: reported from sample 1 (early, -1 ms); 1 -> 3 at 5: from 7 (late, +2 ms); 3 -> 1 at 8: never
    assert _errors([0, 0, 1, 1, 1, 3, 3, 3, 1, 1], [0, 1, 1, 1, 1, 1, 1, 3, 3, 3]) == [-1.0, 2.0, None]
    assert _errors([0, 0, 1, 1], [0, 0, 1, 1]) == [0.0]


def test_an_early_switch_reaches_back_no_further_than_the_previous_true_stretch():
    # 2 -> 0 at 2, 0 -> 1 at 4: reporting 1 all along is early by the 0-stretch (2 ms), not by 4 ms
    assert _errors([2, 2, 0, 0, 1, 1], [1, 1, 1, 1, 1, 1]) == [None, -2.0]


def test_error_statistics_split_early_and_late_and_take_the_absolute_median():
    stats = bench.error_stats([-2.0, -1.0, 0.0, 3.0, 5.0])
    assert stats['error_median_ms'] == 0.0 and stats['error_abs_median_ms'] == 2.0
    assert stats['early_share'] == pytest.approx(0.4) and stats['late_share'] == pytest.approx(0.4)
    assert bench.error_stats([])['error_median_ms'] is None


def test_chatter_counts_every_published_change():
    t = np.arange(6) * MS
    s = bench.score(np.array([0, 0, 0, 1, 1, 1]), np.array([0, 1, 0, 1, 0, 1]), t)
    assert s['published_changes'] == 5 and s['true_changes'] == 1
    assert s['accuracy'] == pytest.approx(4 / 6)


def test_relabelling_redecides_only_rolling_samples():
    true = np.array([0, 1, 2, 3, 3, 4, 4])
    share = np.array([0.5, 0.5, 0.5, 0.005, 0.02, 0.04, 0.08])
    assert bench.relabel(true, share, 0.03).tolist() == true.tolist()
    assert bench.relabel(true, share, 0.01).tolist() == [0, 1, 2, 3, 4, 4, 4]
    assert bench.relabel(true, share, 0.05).tolist() == [0, 1, 2, 3, 3, 3, 4]
    assert bench.relabel(true, share, 0.10).tolist() == [0, 1, 2, 3, 3, 3, 3]
    by_share = bench.score(true, true, np.arange(7) * MS, share)['accuracy_by_share']
    assert by_share == pytest.approx({'0.01': 6 / 7, '0.03': 1.0, '0.05': 6 / 7, '0.1': 5 / 7})


def test_aggregate_pools_errors_and_recall_over_runs():
    t = np.arange(8) * MS
    true = np.array([0, 0, 1, 1, 1, 2, 2, 2])
    runs = [{'label': 'late', 'd': {**bench.score(true, np.array([0, 0, 0, 1, 1, 1, 1, 2]), t), 'us_per_sample': 1.0}},
            {'label': 'exact', 'd': {**bench.score(true, true, t), 'us_per_sample': 3.0}}]
    pooled = bench.aggregate(runs, 'd')
    assert pooled['error_median_ms'] == pytest.approx(np.median([1.0, 2.0, 0.0, 0.0]))
    assert pooled['late_share'] == pytest.approx(0.5) and pooled['early_share'] == 0.0
    assert pooled['recall']['static'] == pytest.approx(5 / 6)  # regime 1: 3 samples a run, 1 missed in one
    assert pooled['accuracy_min_run'] == 'late' and pooled['us_per_sample'] == 2.0
    assert pooled['chatter'] == pytest.approx(1.0)


def test_training_and_held_out_cases_are_disjoint():
    training, held_out = bench.plan(quick=False)
    assert bench.split_overlap(training, held_out) == []
    assert bench.split_overlap(training, held_out + training[:1]) == [training[0]['key']]
    assert sum(c['kind'] == 'envelope' for c in held_out) == bench.HELD_OUT_COUNT
    assert len({c['key'] for c in training + held_out}) == len(training) + len(held_out)
    assert all(c['group'] == 'training' for c in training) and all(c['group'] == 'held_out' for c in held_out)


def _rows(t, slope=0.0):
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(t.size, 6))
    rows[:, 0] = t
    rows[:, 5] = slope * t  # the preload as a ramp
    return rows


def test_online_features_equal_the_batch_ones_and_use_no_future_sample():
    t = np.arange(500) * 0.004
    rows = _rows(t)
    batch = learned.batch_features(t, rows, 0.025)
    online = learned.OnlineFeatures(0.025)
    assert np.allclose([online.update(t[k], rows[k]) for k in range(t.size)], batch, rtol=0, atol=1e-12)
    changed = rows.copy()
    changed[300:, 1:] += 5.0
    assert np.array_equal(learned.batch_features(t, changed, 0.025)[:300], batch[:300])


def test_feature_windows_are_in_seconds_at_every_rate():
    column = learned.FEATURE_NAMES.index('preload_change_10ms')
    for rate in (250.0, 1000.0):
        t = np.arange(int(rate)) / rate
        features = learned.batch_features(t, _rows(t, slope=2.0), 0.025)
        assert features[-1, column] == pytest.approx(2.0 * learned.SHORT_LAG, rel=1e-6)


def test_the_control_package_never_imports_scikit_learn():
    code = ('import importlib, pkgutil, sys, tdrive_control\n'
            'for m in pkgutil.walk_packages(tdrive_control.__path__, "tdrive_control."):\n'
            '    importlib.import_module(m.name)\n'
            'print("sklearn" in sys.modules)\n')
    assert subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          check=True).stdout.strip() == 'False'


def test_bench_rejects_bad_input_in_one_line(capsys):
    from tdrive_sim import cli
    assert cli.main(['bench', 'detector', '--jobs', '0']) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and '--jobs must be at least 1' in err


def test_feasibility_is_read_from_the_control_bench_results(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = tmp_path / 'control.parquet'
    pq.write_table(pa.table({'key': ['a', 'b', 'c'], 'status': ['ok', 'ok', 'error'],
                             'feasible_at_N': [80.0, None, None],
                             'infeasible_reason': ['', '60 N: slipped at 40%; 80 N: jammed at 70%', '']}), table)
    expected = {'feasible': True, 'reason': 'a constant 80 N deploys it (tdrive bench control)'}
    assert bench.known_feasibility(str(table), 'a') == expected
    infeasible = bench.known_feasibility(str(table), 'b')
    assert infeasible['feasible'] is False and '80 N: jammed' in infeasible['reason']
    assert bench.known_feasibility(str(table), 'c') is None  # an error row: run the baselines here
    assert bench.known_feasibility(str(table), 'missing') is None
    assert bench.known_feasibility(str(tmp_path / 'none.parquet'), 'a') is None
