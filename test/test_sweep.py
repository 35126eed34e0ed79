"""`tdrive sweep` and its engine (`tdrive_sim.sweep`): the sweep file and its errors, the expansion
into keyed cases, the results table (read back with pyarrow alone), error rows, resuming, a
LocalCluster of 2 workers, a worker killed mid-case, a case that kills its worker every time, a
scheduler and workers started as separate processes on the loopback, Ctrl-C and the report.

The cases are short scenes (250 Hz, a few seconds of sim time) or the cheap functions of
`sweep_helpers`, so that the whole file takes about a minute on two cores.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import sweep_helpers
from tdrive_control.parameters import ParameterError
from tdrive_sim import cli
from tdrive_sim.sweep import (FIGURES, case_key, load_sweep, parse_sweep, read_results, run_case, run_cases,
                              sweep_cases)

TDRIVE = Path(sys.executable).parent / 'tdrive'
DASK = Path(sys.executable).parent / 'dask'
TEST_DIR = Path(__file__).resolve().parent
SHORT = {'duration': 1.5, 'rate': 250}
STATUSES = {'deployed', 'jammed', 'slipped', 'incomplete', 'infeasible', 'error'}


def marked(tmp_path: Path, count: int, **fields) -> list[dict]:
    """Cases of sweep_helpers.marked_case: x = 0 .. count-1, keyed, marking into tmp_path/markers."""
    markers = tmp_path / 'markers'
    markers.mkdir(exist_ok=True)
    cases = []
    for x in range(count):
        params = {'x': x, 'marker_dir': str(markers), **fields}
        cases.append({'key': case_key('helper', params), **params})
    return cases


def write_sweep(path: Path, document: dict) -> Path:
    path.write_text(json.dumps(document), encoding='utf-8')  # JSON is YAML
    return path


# ---- the sweep file -------------------------------------------------------------------------------

@pytest.mark.parametrize('document, message', [
    ({'grid': {'load': [50]}}, 'scene: required'),
    ({'scene': 'prototype', 'gird': {}}, "unknown field 'gird' (fields: scene, fixed, grid, random, replicates)"),
    ({'scene': 'nowhere'}, "no file 'nowhere' and no shipped scene"),
    ({'scene': 'prototype', 'grid': {'load': 50}}, 'grid.load: must be a non-empty list'),
    ({'scene': 'prototype', 'grid': {'load': [50, 50]}}, 'grid.load: lists a value twice'),
    ({'scene': 'prototype', 'grid': {'lode': [50]}}, 'grid: lode: unknown parameter'),
    ({'scene': 'prototype', 'grid': {'load': [50, -5]}}, 'grid: load: must be in [0, 100000]'),
    ({'scene': 'prototype', 'fixed': {'rate': 0.5}}, 'fixed: rate: must be in [1, 20000]'),
    ({'scene': 'prototype', 'random': {'draws': 3, 'ranges': {'load': [50, 70]}}}, 'random.seed: required'),
    ({'scene': 'prototype', 'random': {'draws': 0, 'seed': 1, 'ranges': {'load': [50, 70]}}},
     'random.draws: must be an integer in [1, 1000000]'),
    ({'scene': 'prototype', 'random': {'draws': 3, 'seed': 1, 'ranges': {'load': [70, 50]}}},
     'random.ranges.load: must be [LOW, HIGH], two numbers with LOW < HIGH'),
    ({'scene': 'prototype', 'random': {'draws': 3, 'seed': 1, 'ranges': {'load': [50, 1e6]}}},
     'random.ranges: load: must be in [0, 100000]'),
    ({'scene': 'prototype', 'fixed': {'load': 50}, 'grid': {'load': [60]}}, 'load: set in fixed and grid'),
    ({'scene': 'prototype', 'grid': {'sensors.seed': [1, 2]}, 'replicates': 2}, 'replicates: vary sensors.seed'),
    ({'scene': 'prototype', 'replicates': 0}, 'replicates: must be an integer in [1, 10000], got 0'),
    ({'scene': 'prototype', 'grid': {'status': ['a']}}, 'status: not a scene parameter'),
    ({'scene': 'prototype', 'fixed': {'real_time_factor': 2.0}}, 'real_time_factor: a plant-node parameter'),
])
def test_a_bad_sweep_file_is_one_line_naming_the_field_and_what_it_allows(document, message):
    with pytest.raises(ParameterError) as caught:
        parse_sweep(document)
    assert message in str(caught.value)
    assert '\n' not in str(caught.value)


def test_the_command_rejects_a_bad_sweep_file_with_status_2_before_running_anything(tmp_path, capsys):
    path = write_sweep(tmp_path / 'bad.yaml', {'scene': 'prototype', 'grid': {'preload_controller.nope': [1]}})
    out = tmp_path / 'results.parquet'
    assert cli.main(['sweep', str(path), '--out', str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith('tdrive sweep: error: ') and 'nope' in error and '\n' not in error
    assert not out.exists()
    assert cli.main(['sweep', 'report']) == 2
    assert cli.main(['sweep', str(path), '--workers', '2', '--scheduler', 'tcp://127.0.0.1:1']) == 2


def test_a_grid_expands_to_every_combination_times_the_replicates_with_distinct_seeds_and_stable_keys():
    document = {'scene': 'prototype', 'fixed': SHORT, 'replicates': 2,
                'grid': {'load': [50, 60, 70], 'preload_controller.traction_margin': [1.7, 1.9]}}
    cases = sweep_cases(parse_sweep(document))
    assert len(cases) == 3 * 2 * 2
    points = {(c['load'], c['preload_controller.traction_margin'], c['sensors.seed']) for c in cases}
    assert len(points) == 12
    assert {c['sensors.seed'] for c in cases} == {1, 2}  # the prototype's seed 1, then 2
    assert all(c['duration'] == 1.5 and c['rate'] == 250 for c in cases)
    assert len({c['key'] for c in cases}) == 12
    assert [c['key'] for c in sweep_cases(parse_sweep(document))] == [c['key'] for c in cases]
    # the key follows the parameters, not the position in the sweep
    reordered = {**document, 'grid': {'load': [70, 60, 50], 'preload_controller.traction_margin': [1.9, 1.7]}}
    assert {c['key'] for c in sweep_cases(parse_sweep(reordered))} == {c['key'] for c in cases}


def test_random_draws_are_seeded_within_their_ranges_and_integers_stay_integers():
    def draws(seed: int) -> list[dict]:
        return sweep_cases(parse_sweep({'scene': 'prototype', 'grid': {'rate': [250, 500]},
                                        'random': {'draws': 5, 'seed': seed,
                                                   'ranges': {'friction_scale': [0.8, 1.2], 'step_count': [1, 3]}}}))

    cases = draws(7)
    assert len(cases) == 2 * 5
    assert all(0.8 <= c['friction_scale'] <= 1.2 for c in cases)
    assert all(isinstance(c['step_count'], int) and 1 <= c['step_count'] <= 3 for c in cases)
    assert len({c['friction_scale'] for c in cases}) == 5  # each draw with each grid point
    assert [c['key'] for c in draws(7)] == [c['key'] for c in cases]
    assert {c['friction_scale'] for c in draws(8)}.isdisjoint({c['friction_scale'] for c in cases})


def test_the_shipped_example_sweep_loads():
    spec = load_sweep('example')
    cases = sweep_cases(spec)
    assert spec.scene == 'prototype' and 8 <= len(cases) <= 20
    assert len({c['key'] for c in cases}) == len(cases)


# ---- the engine, in this process ------------------------------------------------------------------

def test_run_case_runs_the_scene_and_a_serial_sweep_writes_a_table_pyarrow_reads(tmp_path):
    cases = sweep_cases(parse_sweep({'scene': 'prototype', 'fixed': SHORT, 'grid': {'load': [40, 80]}}))
    results = tmp_path / 'results.parquet'
    rows = run_cases(run_case, cases, results=results, workers=1)
    table = pq.read_table(results)
    assert table.num_rows == 2
    columns = {'key', 'scene', 'replicate', 'load', 'duration', 'sensors.seed', 'worker', *FIGURES}
    assert columns <= set(table.column_names)
    by_key = {row['key']: row for row in table.to_pylist()}
    assert set(by_key) == {c['key'] for c in cases}
    for row in by_key.values():
        assert row['status'] in STATUSES and row['sim_time_s'] == pytest.approx(1.5, abs=0.01)
        assert row['worker'].endswith(f':{os.getpid()}')  # serial: this process
    assert by_key[cases[0]['key']]['load'] == 40 and by_key[cases[1]['key']]['load'] == 80
    assert [row['key'] for row in rows] == [c['key'] for c in cases]


def test_a_case_that_raises_is_an_error_row_and_the_sweep_goes_on(tmp_path):
    cases = marked(tmp_path, 4)
    cases[0]['fail'] = True  # the first row written is the error: the others' columns must survive
    results = tmp_path / 'results.parquet'
    run_cases(sweep_helpers.marked_case, cases, results=results, workers=1)
    rows = {row['key']: row for row in pq.read_table(results).to_pylist()}
    assert len(rows) == 4
    failed = rows[cases[0]['key']]
    assert failed['status'] == 'error' and failed['message'] == 'RuntimeError: case x=0 fails on purpose'
    assert failed['square'] is None and failed['x'] == 0
    assert [rows[c['key']]['square'] for c in cases[1:]] == [1, 4, 9]


def test_a_rerun_resumes_running_only_the_missing_and_the_failed_cases(tmp_path):
    cases = []
    for x in range(6):
        cases.append({'key': case_key('helper', {'x': x}), 'x': x})
    results = tmp_path / 'results.parquet'
    sweep_helpers.CALLS.clear()
    run_cases(sweep_helpers.counted_case, cases[:3], results=results, workers=1)
    # a failed row from before is rerun: mark case 1 as failed in the table
    table = pq.read_table(results).to_pylist()
    for row in table:
        if row['key'] == cases[1]['key']:
            row.update(status='error', message='lost')
    pq.write_table(pa.Table.from_pylist(table), results)
    sweep_helpers.CALLS.clear()
    seen = []
    rows = run_cases(sweep_helpers.counted_case, cases, results=results, workers=1,
                     progress=lambda state: seen.append((state.skipped, state.done, state.total)))
    assert sweep_helpers.CALLS == [cases[k]['key'] for k in (1, 3, 4, 5)]
    assert seen[0] == (2, 0, 6) and seen[-1] == (2, 4, 6)
    keys = pq.read_table(results).column('key').to_pylist()
    assert sorted(keys) == sorted(c['key'] for c in cases)  # each once
    assert [row['square'] for row in rows] == [0, 1, 4, 9, 16, 25]
    assert all(row['status'] == 'ok' for row in read_results(results))


def test_cases_need_unique_keys_and_an_importable_function(tmp_path):
    case = {'key': 'k', 'x': 1}
    with pytest.raises(ValueError, match='unique string key'):
        run_cases(sweep_helpers.counted_case, [case, dict(case)], workers=1)
    with pytest.raises(ValueError, match='importable module'):
        run_cases(lambda c: c, [case], workers=1)
    with pytest.raises(ValueError, match='workers: must be in'):
        run_cases(sweep_helpers.counted_case, [case], workers=0)


# ---- on dask.distributed --------------------------------------------------------------------------

@pytest.mark.slow
def test_a_local_cluster_of_2_workers_gives_the_serial_figures_from_2_processes(tmp_path):
    cases = sweep_cases(parse_sweep({'scene': 'prototype', 'fixed': {'duration': 3.0, 'rate': 250},
                                     'grid': {'load': [40, 60, 80]}, 'replicates': 2}))
    serial = {row['key']: row for row in run_cases(run_case, cases, workers=1)}
    results = tmp_path / 'results.parquet'
    rows = run_cases(run_case, cases, results=results, workers=2)
    assert len(rows) == 6 and {row['key'] for row in rows} == set(serial)
    workers = {row['worker'] for row in rows}
    assert len(workers) == 2 and not any(w.endswith(f':{os.getpid()}') for w in workers)
    for row in rows:  # the same closed loop on another process: the same figures
        assert (row['status'], row['thrust_mean_N'], row['slip_events']) == \
            (serial[row['key']]['status'], serial[row['key']]['thrust_mean_N'], serial[row['key']]['slip_events'])
    assert pq.read_table(results).num_rows == 6


@pytest.mark.slow
def test_a_worker_killed_mid_case_has_its_case_rerun_elsewhere_and_nothing_lost_or_duplicated(tmp_path):
    cases = marked(tmp_path, 6, sleep=1.5)
    markers = tmp_path / 'markers'
    killed = {}

    def kill_the_first_to_start() -> None:
        deadline = time.monotonic() + 60
        while not any(markers.iterdir()) and time.monotonic() < deadline:
            time.sleep(0.05)
        first = next(markers.iterdir())
        time.sleep(0.3)  # in the middle of its 1.5 s case
        killed.update(key=first.stem, pid=int(first.suffix[1:]))
        os.kill(killed['pid'], signal.SIGKILL)

    killer = threading.Thread(target=kill_the_first_to_start, daemon=True)
    killer.start()
    results = tmp_path / 'results.parquet'
    run_cases(sweep_helpers.marked_case, cases, results=results, workers=2)
    killer.join(timeout=5)
    rows = pq.read_table(results).to_pylist()
    assert sorted(row['key'] for row in rows) == sorted(c['key'] for c in cases)
    assert all(row['status'] == 'ok' for row in rows)
    again = next(row for row in rows if row['key'] == killed['key'])
    assert again['pid'] != killed['pid']
    assert killed['pid'] in sweep_helpers.started_pids(markers, killed['key'])
    assert len(sweep_helpers.started_pids(markers, killed['key'])) >= 2


@pytest.mark.slow
def test_a_case_that_kills_its_worker_every_time_is_an_error_row_and_the_rest_finish(tmp_path):
    import dask

    cases = marked(tmp_path, 4, sleep=0.2)
    cases[1]['die'] = True
    with dask.config.set({'distributed.scheduler.allowed-failures': 1}):
        rows = {row['key']: row for row in run_cases(sweep_helpers.marked_case, cases, workers=2,
                                                     results=tmp_path / 'results.parquet')}
    assert len(rows) == 4
    assert rows[cases[1]['key']]['status'] == 'error'
    assert rows[cases[1]['key']]['message'].startswith('KilledWorker')
    assert [rows[cases[k]['key']]['square'] for k in (0, 2, 3)] == [0, 4, 9]
    assert len(sweep_helpers.started_pids(tmp_path / 'markers', cases[1]['key'])) == 2  # tried twice


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


@pytest.fixture
def loopback_cluster():
    """`dask scheduler` and `dask worker` (2 processes) on 127.0.0.1, stopped by their pids after the test."""
    from distributed import Client

    address = f'tcp://127.0.0.1:{free_port()}'
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join([str(TEST_DIR), os.environ.get('PYTHONPATH', '')])}
    scheduler = subprocess.Popen([str(DASK), 'scheduler', '--host', '127.0.0.1', '--port', address.rsplit(':', 1)[1],
                                  '--no-dashboard'], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        worker = subprocess.Popen([str(DASK), 'worker', address, '--host', '127.0.0.1', '--nworkers', '2',
                                   '--nthreads', '1', '--no-dashboard'], env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        with Client(address, timeout='30s') as client:
            client.wait_for_workers(2, timeout=60)
            pids = set(client.run(os.getpid).values())
        yield address, pids
    finally:
        for process in (worker, scheduler):
            if process is not None:
                stop(process)


@pytest.mark.slow
def test_tdrive_sweep_on_a_scheduler_and_2_workers_started_as_processes(tmp_path, loopback_cluster):
    address, worker_pids = loopback_cluster
    sweep = write_sweep(tmp_path / 'small.yaml', {'scene': 'prototype', 'fixed': {'duration': 2.0, 'rate': 250},
                                                  'grid': {'load': [40, 60]}, 'replicates': 2})
    results = tmp_path / 'results.parquet'
    done = subprocess.run([str(TDRIVE), 'sweep', str(sweep), '--scheduler', address, '--out', str(results),
                           '--json', str(tmp_path / 'summary.json')], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert (summary['cases'], summary['ran'], summary['skipped'], summary['failed']) == (4, 4, 0, 0)
    rows = pq.read_table(results).to_pylist()
    assert len({row['key'] for row in rows}) == 4
    assert {int(row['worker'].rsplit(':', 1)[1]) for row in rows} <= worker_pids
    assert '4/4 done' in done.stderr and 'cases/min' in done.stderr


@pytest.mark.slow
def _ignored_signals() -> int:
    """This process's ignored-signal mask (Linux /proc)."""
    with open('/proc/self/status') as status:
        return next(int(line.split()[1], 16) for line in status if line.startswith('SigIgn:'))


def test_the_local_clusters_workers_ignore_ctrl_c_and_this_process_does_not():
    """Ctrl-C in a terminal reaches every process of the group: the workers must not die of it
    (their cases would be lost), this process must act on it."""
    from distributed import Client

    from tdrive_sim.sweep import local_cluster

    sigint = 1 << (signal.SIGINT - 1)
    with local_cluster(2) as cluster, Client(cluster) as client:
        masks = client.run(_ignored_signals)
    assert len(masks) == 2 and all(mask & sigint for mask in masks.values()), masks
    assert not _ignored_signals() & sigint and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_during_a_finalizer_still_stops_the_sweep():
    """The first SIGINT sets a flag the gather loop reads, wherever the signal lands: Python's own
    KeyboardInterrupt, raised inside a finalizer the garbage collector runs, is printed and lost."""
    import weakref

    from tdrive_sim.sweep import _sigint_flag

    class Finalized:
        pass

    before = signal.getsignal(signal.SIGINT)
    with _sigint_flag() as interrupted:
        item = Finalized()
        weakref.finalize(item, os.kill, os.getpid(), signal.SIGINT)  # the signal comes during a finalizer
        del item
        assert interrupted.wait(2.0), 'the SIGINT was lost'
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C does not wait for the loop
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_keeps_every_finished_row_and_the_rerun_runs_only_the_rest(tmp_path):
    sweep = write_sweep(tmp_path / 'small.yaml', {'scene': 'prototype', 'fixed': {'duration': 4.0, 'rate': 250},
                                                  'grid': {'load': [40, 50, 60, 70]}, 'replicates': 2})
    results = tmp_path / 'results.parquet'
    command = [str(TDRIVE), 'sweep', str(sweep), '--workers', '2', '--out', str(results)]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and (not results.exists() or pq.read_table(results).num_rows < 2):
            time.sleep(0.05)
        first.send_signal(signal.SIGINT)
        _out, err = first.communicate(timeout=60)
    finally:
        stop(first)
    assert first.returncode == 130, err
    assert 'interrupted' in err
    before = {row['key']: row for row in pq.read_table(results).to_pylist()}
    assert 2 <= len(before) < 8
    second = subprocess.run([*command, '--json', str(tmp_path / 'summary.json')], capture_output=True, text=True,
                            timeout=120)
    assert second.returncode == 0, second.stderr
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert (summary['skipped'], summary['ran']) == (len(before), 8 - len(before))
    after = pq.read_table(results).to_pylist()
    assert len(after) == 8 and len({row['key'] for row in after}) == 8
    for row in after:
        if row['key'] in before:  # not run again: the very row of the first run
            earlier = before[row['key']]
            assert (row['worker'], row['wall_time_s']) == (earlier['worker'], earlier['wall_time_s'])


# ---- the report -----------------------------------------------------------------------------------

def test_the_report_plots_each_swept_parameter_with_the_deploy_rate_of_its_finished_cases(tmp_path):
    rows = [{'key': f'k{k}', 'scene': 'prototype', 'replicate': k % 2, 'sensors.seed': 1 + k % 2, 'rate': 250,
             'load': load, 'status': status, 'slip_events': slips, 'thrust_mean_N': 30.0 + k, 'thrust_max_N': 50.0,
             'regime_accuracy': 0.99, 'worker': 'h:1'}
            for k, (load, status, slips) in enumerate([(50, 'deployed', 0), (50, 'deployed', 0), (60, 'deployed', 1),
                                                       (60, 'slipped', 3)])]
    rows.append({'key': 'k4', 'scene': 'prototype', 'replicate': 0, 'sensors.seed': 1, 'rate': 250, 'load': 70,
                 'status': 'error', 'message': 'RuntimeError: boom', 'worker': 'h:1'})
    results = tmp_path / 'results.parquet'
    pq.write_table(pa.Table.from_pylist(rows, schema=pa.unify_schemas(
        [pa.Table.from_pylist([row]).schema for row in rows], promote_options='permissive')), results)
    out = tmp_path / 'report'
    assert cli.main(['sweep', 'report', str(results), '--out', str(out), '--json', str(tmp_path / 'r.json')]) == 0
    summary = json.loads((tmp_path / 'r.json').read_text())
    assert summary['swept'] == ['load'] and summary['errors'] == 1
    table = summary['tables']['load']
    assert [(e['value'], e['cases'], e['deploy_rate'], e['slip_events']) for e in table] == \
        [('50', 2, 1.0, 0.0), ('60', 2, 0.5, 2.0)]
    assert (out / 'load.png').stat().st_size > 10_000
    assert '| 60 | 2 | 50% | 2.00 |' in (out / 'report.md').read_text()


# ---- the throughput benchmark ---------------------------------------------------------------------

@pytest.mark.slow
def test_the_sweep_bench_runs_the_same_cases_serially_and_on_2_workers_and_reports_the_ratio(tmp_path):
    from tdrive_sim.bench import BENCHES

    assert BENCHES['sweep'][0] == 'tdrive_sim.bench.sweep'
    argv = ['bench', 'sweep', '--cases', '4', '--rounds', '2', '--duration', '0.5', '--rate', '250',
            '--out', str(tmp_path)]
    assert cli.main(argv) == 0
    summary = json.loads((tmp_path / 'sweep.json').read_text())
    serial, parallel = summary['serial'], summary['parallel']
    assert (serial['cases'], parallel['cases'], serial['processes'], parallel['processes']) == (4, 4, 1, 2)
    assert summary['ratio'] == pytest.approx(parallel['cases_per_min'] / serial['cases_per_min'], abs=1e-3)
    assert serial['cases_per_min'] == pytest.approx(60 * 4 / serial['wall_s'], rel=1e-2)
    assert parallel['wall_s'] > summary['cluster_start_s'] + summary['cluster_stop_s']  # both counted
    assert summary['disagreements'] == [] and summary['sim_time_s'] == pytest.approx(0.5, abs=0.01)
    assert f"| {summary['ratio']:.2f}x |" in (tmp_path / 'sweep.md').read_text()
