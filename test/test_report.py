"""`tdrive report` on synthetic bags written with rosbags: a small known run whose figures are
computed by hand here, a bag lacking most topics, and paths that are not bags."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from tdrive_control.model.reference import TABLE1
from tdrive_control.model.regimes import REGIMES, regime_of_stage
from tdrive_sim.bag import StampGaps, sample_gaps
from tdrive_sim.cli import main as tdrive

pytestmark = pytest.mark.timeout(120)

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
PNG = b'\x89PNG\r\n\x1a\n'
DESIGN_KEYS = ('scene', 'status', 'sim_time_s', 'wall_time_s', 'transitions', 'table1', 'regime_accuracy',
               'confusion', 'slip_events', 'jam_events', 'thrust_mean_N', 'thrust_max_N', 'rate_hz', 'latency_ms',
               'dropped')

# The synthetic run: 100 samples at 100 Hz from t = 1 s (sim time), paper stages 1, 2, 4, 5, 6 in
# blocks of 20. The detector is wrong on 3 static samples and 7 transitional ones (it says
# steady_rolling) and silent on 5 others; the controller does not answer 5 samples; one sensor
# sample is missing.
N, PERIOD, T0 = 100, 0.01, 1.0
STAGES = [1] * 20 + [2] * 20 + [4] * 20 + [5] * 20 + [6] * 20
WRONG = {25, 26, 27} | set(range(62, 69))
UNDETECTED = set(range(90, 95))
UNANSWERED = set(range(50, 55))
NO_SENSOR = {70}


def t_of(k: int) -> float:
    return T0 + k * PERIOD


def stamp_ns(k: int) -> int:
    return int(round(t_of(k) * 1e9))


def latency_ms(k: int) -> float:
    return 1.0 + k % 4


def speed(k: int) -> float:
    return 0.0001 * (k - 20) if STAGES[k] == 2 else 0.005


def preload(k: int) -> float:
    return 30.0 + 0.1 * k


def embedment(k: int) -> float:
    return 0.003 + 1e-5 * k


def thrust(k: int) -> float:
    return 40.0 + 0.1 * k


def _time(ns: int):
    return T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int):
    return T['std_msgs/msg/Header'](stamp=_time(ns), frame_id='')


def _status(name: str, message: str, values: dict, level: int = 0):
    kvs = [T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in values.items()]
    return T['diagnostic_msgs/msg/DiagnosticStatus'](level=level, name=name, message=message, hardware_id='',
                                                     values=kvs)


def _array(ns: int, statuses):
    return T['diagnostic_msgs/msg/DiagnosticArray'](header=_header(ns), status=statuses)


def write_run(path, storage=StoragePlugin.SQLITE3, topics=('sensors', 'regime', 'thrust', 'truth', 'diagnostics')):
    nan = math.nan
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conns = {
            'sensors': writer.add_connection('/tdrive/sensors', 'sensor_msgs/msg/JointState', typestore=TS),
            'regime': writer.add_connection('/tdrive/regime', 'diagnostic_msgs/msg/DiagnosticArray', typestore=TS),
            'thrust': writer.add_connection('/tdrive/thrust_cmd', 'geometry_msgs/msg/WrenchStamped', typestore=TS),
            'truth': writer.add_connection('/tdrive/sim/truth', 'diagnostic_msgs/msg/DiagnosticArray', typestore=TS),
            'diagnostics': writer.add_connection('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', typestore=TS),
        }

        def put(topic, t_ns, msg, msgtype):
            if topic in topics:
                writer.write(conns[topic], t_ns, TS.serialize_cdr(msg, msgtype))

        for k in range(N):
            ns = stamp_ns(k)  # log times on sim time (a recorder with use_sim_time)
            true = regime_of_stage(STAGES[k]).value
            if k not in NO_SENSOR:
                js = T['sensor_msgs/msg/JointState'](
                    header=_header(ns), name=['axial', 'wheel', 'arm', 'embedment', 'preload'],
                    position=np.array([0.001 * k, 0.1 * k, 0.5, embedment(k), nan]),
                    velocity=np.array([speed(k), 1.0, nan, nan, nan]),
                    effort=np.array([nan, nan, nan, nan, preload(k)]))
                put('sensors', ns + 500_000, js, 'sensor_msgs/msg/JointState')
            put('truth', ns + 100_000, _array(ns, [_status('tdrive/sim/truth', true, {
                'stage': str(STAGES[k]), 'position': repr(0.001 * k), 'velocity': repr(speed(k)),
                'preload': repr(preload(k)), 'normal_force': repr(preload(k)), 'traction': repr(0.8 * preload(k)),
                'mu': '0.8', 'thrust': repr(thrust(k)), 'embedment': repr(embedment(k)),
                'torque_saturated': 'false'})]),
                'diagnostic_msgs/msg/DiagnosticArray')
            if k not in UNDETECTED:
                detected = 'steady_rolling' if k in WRONG else true
                put('regime', ns + 700_000, _array(ns, [_status('stage_detector', detected,
                                                                {'stage': '0', 'confidence': '0.9'})]),
                    'diagnostic_msgs/msg/DiagnosticArray')
            if k not in UNANSWERED:
                wrench = T['geometry_msgs/msg/WrenchStamped'](header=_header(ns), wrench=T['geometry_msgs/msg/Wrench'](
                    force=T['geometry_msgs/msg/Vector3'](x=thrust(k), y=0.0, z=0.0),
                    torque=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)))
                put('thrust', ns + int(latency_ms(k) * 1e6), wrench, 'geometry_msgs/msg/WrenchStamped')
        end = stamp_ns(N - 1) + 2_000_000
        put('diagnostics', end, _array(end, [
            _status('plant: simulation', 'finished', {'deployed': 'true', 'failure': ''}),
            _status('stage_detector', 'ok', {'published:tdrive/regime': str(N - len(UNDETECTED))}),
            _status('plant: thrust command', 'ok', {'samples_published': str(N), 'samples_answered': '95',
                                                    'latency_p50_ms': '0.250', 'latency_p99_ms': '0.900'})]),
            'diagnostic_msgs/msg/DiagnosticArray')


def test_report_of_a_known_run(tmp_path, capsys):
    bag, out, summary_file = tmp_path / 'run', tmp_path / 'out', tmp_path / 'summary.json'
    write_run(bag)
    assert tdrive(['report', str(bag), '--out', str(out), '--json', str(summary_file)]) == 0
    printed = capsys.readouterr().out
    assert 'status deployed' in printed

    for name in ('timeseries', 'friction', 'latency'):
        data = (out / f'{name}.png').read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name
        import matplotlib.image
        image = matplotlib.image.imread(out / f'{name}.png')
        assert image.shape[0] > 200 and image.shape[1] > 300 and float(np.std(image)) > 0.01, name

    s = json.loads(summary_file.read_text())
    assert set(DESIGN_KEYS) <= set(s)
    assert s['status'] == 'deployed'   # from the plant's /diagnostics (no scene given)
    # The detector, by hand: 95 samples matched by stamp, 10 of them wrong.
    assert s['regime_matched'] == 95 and s['truth_samples'] == N
    assert s['regime_accuracy'] == pytest.approx(85 / 95)
    labels = s['confusion']['labels']
    assert labels == [r.value for r in REGIMES]
    m = {(labels[i], labels[j]): v for i, row in enumerate(s['confusion']['matrix']) for j, v in enumerate(row)}
    assert m['static', 'steady_rolling'] == 3 and m['transitional_rolling', 'steady_rolling'] == 7
    assert m['unloaded', 'unloaded'] == 20 and m['static', 'static'] == 17
    assert m['steady_rolling', 'steady_rolling'] == 20 + 15 and m['transitional_rolling', 'transitional_rolling'] == 13
    assert sum(map(sum, s['confusion']['matrix'])) == 95
    # Table 1: extreme values per stage, against the paper's.
    stage2 = [k for k in range(N) if STAGES[k] == 2]
    row = s['table1']['2']
    assert row['preload_N']['value'] == pytest.approx(max(preload(k) for k in stage2))
    assert row['speed_mm_s']['value'] == pytest.approx(max(speed(k) for k in stage2) * 1e3)
    assert row['embedment_mm']['value'] == pytest.approx(max(embedment(k) for k in stage2) * 1e3)
    peak = max(preload(k) for k in stage2)
    assert row['preload_N']['relative_error'] == pytest.approx(peak / TABLE1[2].preload_N - 1)
    assert s['table1']['3'] is None
    assert len(s['transitions']) == 1 and s['transitions'][0]['t_s'] == pytest.approx(t_of(60))
    assert s['transitions'][0]['preload_peak_N'] == pytest.approx(preload(79))
    # Thrust: unanswered samples hold the previous command.
    held = [thrust(min(UNANSWERED) - 1) if k in UNANSWERED else thrust(k) for k in range(N)]
    assert s['thrust_mean_N'] == pytest.approx(np.mean(held)) and s['thrust_max_N'] == pytest.approx(thrust(99))
    # Latency: log time of the command minus the answered sample's stamp (log times on sim time).
    expected = [latency_ms(k) for k in range(N) if k not in UNANSWERED | NO_SENSOR]
    assert s['latency_ms']['n'] == len(expected)
    assert s['latency_ms']['p50'] == pytest.approx(np.percentile(expected, 50), abs=1e-6)
    assert s['latency_ms']['p99'] == pytest.approx(np.percentile(expected, 99), abs=1e-6)
    assert 'stamp of the sensor sample' in s['latency_ms']['basis']
    # Counts and what was dropped.
    assert s['messages']['/tdrive/sensors'] == N - 1 and s['messages']['/tdrive/regime'] == 95
    assert s['dropped_detail']['sensors_missing'] == 1 and s['dropped'] == 1
    assert s['dropped_detail']['thrust_unanswered'] == len(UNANSWERED)
    # the plant published N samples, one is not in the bag: counted once with the stamp gap
    assert s['dropped_detail']['publisher_reported_lost'] == {'tdrive/regime': 0, 'tdrive/sensors': 1}
    assert s['latency_plant_ms']['p50'] == 0.25 and s['latency_plant_ms']['p99'] == 0.9
    assert s['sample_rate_hz'] == pytest.approx(1 / PERIOD)
    assert s['sim_time_s'] == pytest.approx(t_of(N - 1))

    md = (out / 'report.md').read_text()
    for needle in ('## Table 1', '| stage | speed (mm/s)', '| 3 | not reached',
                   '## Detector accuracy and confusion matrix',
                   '| true \\ detected |', f"Accuracy {85 / 95:.2%}", '## Loop latency', '## Messages',
                   '![Loop latency](latency.png)', 'timeseries.png', 'friction.png'):
        assert needle in md, needle


def test_report_of_a_bag_lacking_most_topics(tmp_path, capsys):
    bag, out, summary_file = tmp_path / 'partial', tmp_path / 'out', tmp_path / 's.json'
    write_run(bag, StoragePlugin.MCAP, topics=('sensors',))
    assert tdrive(['report', str(bag), '--out', str(out), '--json', str(summary_file)]) == 0
    captured = capsys.readouterr()
    assert 'Traceback' not in captured.out + captured.err
    s = json.loads(summary_file.read_text())
    assert 'status' not in s and 'regime_accuracy' not in s and 'latency_ms' not in s
    assert s['messages']['/tdrive/sensors'] == N - 1
    assert set(s['missing_topics']) >= {'tdrive/regime', 'tdrive/thrust_cmd', 'tdrive/sim/truth'}
    assert (out / 'timeseries.png').read_bytes().startswith(PNG)
    assert not (out / 'friction.png').exists() and not (out / 'latency.png').exists()
    md = (out / 'report.md').read_text()
    assert 'Not available: the bag has no ground truth' in md
    assert '## What this report cannot show' in md and 'no tdrive/sim/truth' in md


@pytest.mark.parametrize('kind', ['file', 'empty directory', 'missing'])
def test_report_of_a_path_that_is_not_a_bag(tmp_path, capsys, kind):
    path = tmp_path / 'nothing'
    if kind == 'file':
        path.write_text('not a bag')
    elif kind == 'empty directory':
        path.mkdir()
    assert tdrive(['report', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('tdrive report: error: ') and '\n' not in err and str(path) in err, err


# --- gaps in a stamp stream: kept incrementally (the recorder) or from all stamps (the report) --------

@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([1_000_000] * 12 + [2_000_000, 3_000_000, 0, -1_000_000, 7_000_000, 999_999]),
                max_size=300),
       st.integers(min_value=0, max_value=10**12))
def test_stamp_gaps_kept_as_they_arrive_equal_the_gaps_of_all_stamps(steps, start):
    stamps = np.concatenate([[start], start + np.cumsum(steps, dtype=np.int64)]).astype(np.int64)
    kept = StampGaps()
    for stamp in stamps:
        kept.add(int(stamp))
    expected, got = sample_gaps(stamps), kept.summary()
    assert {k: v for k, v in got.items() if k != 'period_s'} == {k: v for k, v in expected.items() if k != 'period_s'}
    assert (got['period_s'] is None) == (expected['period_s'] is None)
    if expected['period_s'] is not None:
        assert got['period_s'] == pytest.approx(expected['period_s'], rel=1e-12)


def test_stamp_gaps_memory_does_not_grow_with_a_steady_stream():
    kept = StampGaps()
    for k in range(100_000):
        kept.add(k * 1_000_000 + (2_000_000 if k > 50_000 else 0))   # one gap of 2 samples
    assert len(kept.intervals) == 2
    assert kept.summary() == {'gaps': 1, 'missing': 2, 'out_of_order': 0, 'period_s': 1e-3}
