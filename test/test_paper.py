"""The paper comparison (`tdrive_sim.paper`, docs/paper.md): Table 1 over the deployment only, read back
by an independent reader from a bag (rosbags' AnyReader) and from an offline record (pandas); the cells
marked not comparable; the peaks' fall ratios against ADAMS; the model's friction order; the tube's
conformity."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from tdrive_control.model.conformity import conformal_contact, conformal_radius, tube_radius
from tdrive_control.model.contact import HertzContact
from tdrive_control.model.reference import TABLE1
from tdrive_control.model.regimes import regime_of_stage
from tdrive_sim import paper
from tdrive_sim.cli import main as tdrive
from tdrive_sim.offline import run_scene
from tdrive_sim.scene import load_scene

pytestmark = pytest.mark.timeout(120)

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
KEYS = ('speed_mm_s', 'preload_N', 'embedment_mm')
TRAVEL = load_scene('prototype').plant.travel

# A deployment in stages 1, 2, 4, 5, 6 whose travel is complete at sample 80, then the parked device:
# still rolling (truth: stage 6) for 5 samples, then at rest (truth: stage 2) under a preload, an
# embedment and a speed above every stage 2 sample of the deployment.
STAGES = [1] * 10 + [2] * 20 + [4] * 20 + [5] * 20 + [6] * 10 + [6] * 5 + [2] * 15
DONE = 80
N = len(STAGES)


def position(k: int) -> float:
    return TRAVEL * min(k / DONE, 1.0) + (1e-4 if k >= DONE else 0.0)


def speed(k: int) -> float:
    return 0.002 if k >= DONE + 5 else 0.0001 * k


def preload(k: int) -> float:
    return 45.0 if k >= DONE + 5 else 20.0 + 0.2 * k


def embedment(k: int) -> float:
    return 0.005 if k >= DONE + 5 else 0.002 + 2e-5 * k


def write_truth(path) -> None:
    with Writer(path, version=9) as writer:
        truth = writer.add_connection('/tdrive/sim/truth', 'diagnostic_msgs/msg/DiagnosticArray', typestore=TS)
        for k, stage in enumerate(STAGES):
            ns = 1_000_000_000 + k * 10_000_000
            values = {'stage': str(stage), 'position': repr(position(k)), 'velocity': repr(speed(k)),
                      'preload': repr(preload(k)), 'normal_force': repr(preload(k)), 'traction': '1.0',
                      'mu': '0.9', 'thrust': '40.0', 'embedment': repr(embedment(k)), 'torque_saturated': 'false'}
            status = T['diagnostic_msgs/msg/DiagnosticStatus'](
                level=0, name='tdrive/sim/truth', message=regime_of_stage(stage).value, hardware_id='',
                values=[T['diagnostic_msgs/msg/KeyValue'](key=key, value=value) for key, value in values.items()])
            stamp = T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
            message = T['diagnostic_msgs/msg/DiagnosticArray'](
                header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=''), status=[status])
            writer.write(truth, ns, TS.serialize_cdr(message, 'diagnostic_msgs/msg/DiagnosticArray'))


def extremes_over_the_deployment(frame: pd.DataFrame, travel: float) -> dict:
    """The independent reader: per stage 2-6, the largest |speed|, preload and embedment from the start
    until the first sample at the travel."""
    done = np.flatnonzero(frame['position'].to_numpy() >= travel)
    deployment = frame.iloc[:done[0]] if done.size else frame
    deployment = deployment.assign(speed=deployment['velocity'].abs())
    grouped = deployment.groupby('stage')[['speed', 'preload', 'embedment']].max()
    return {str(stage): {'speed_mm_s': row.speed * 1e3, 'preload_N': row.preload, 'embedment_mm': row.embedment * 1e3}
            for stage, row in grouped.iterrows() if 2 <= stage <= 6}


def read_truth(path) -> pd.DataFrame:
    rows = []
    with AnyReader([path], default_typestore=TS) as reader:
        for connection, _t, raw in reader.messages(connections=reader.connections):
            status = reader.deserialize(raw, connection.msgtype).status[0]
            values = {kv.key: kv.value for kv in status.values}
            rows.append({'stage': int(values['stage']), **{key: float(values[key]) for key in
                                                           ('position', 'velocity', 'preload', 'embedment')}})
    return pd.DataFrame(rows)


def assert_table1_matches(table1: dict, expected: dict) -> None:
    for stage in map(str, TABLE1):
        if stage not in expected:
            assert table1[stage] is None, stage
            continue
        for key in KEYS:
            assert table1[stage][key]['value'] == pytest.approx(expected[stage][key], rel=1e-12), (stage, key)


def test_a_bag_is_read_over_the_deployment_only(tmp_path, capsys):
    bag, out, summary_file = tmp_path / 'run', tmp_path / 'out', tmp_path / 'summary.json'
    write_truth(bag)
    assert tdrive(['report', str(bag), '--out', str(out), '--json', str(summary_file), '--scene', 'prototype']) == 0
    printed = capsys.readouterr().out
    assert 'paper: 6 of 11 comparable Table 1 cells within 10%; peaks fall - (ADAMS 0.789, 0.813)' in printed  # by hand
    s = json.loads(summary_file.read_text())
    expected = extremes_over_the_deployment(read_truth(bag), TRAVEL)
    assert_table1_matches(s['table1'], expected)
    # the parked device's 45 N is its own, not stage 2's (a reader over the whole run gets it wrong)
    assert s['table1']['2']['preload_N']['value'] == pytest.approx(preload(DONE - 51))
    assert s['parked']['preload_N'] == 45.0 and s['parked']['from_s'] == pytest.approx(1.0 + DONE * 0.01)
    md = (out / 'report.md').read_text()
    assert '| 2 | 2.900 | 4.821 | n/c |' in md and 'Parked (after the travel is complete' in md
    assert '| 3 | not reached | 4.079 | n/c |' in md and 'not comparable (3 speed, 3 preload, 3 embedment)' in md
    assert (out / 'paper.png').read_bytes().startswith(b'\x89PNG')


@pytest.fixture(scope='module')
def prototype_run():
    """The prototype at 200 Hz without sensor noise: the summary and the record of one run."""
    return run_scene(load_scene('prototype', ['rate=200', 'sensors.noise=false']))


def test_an_offline_record_is_read_over_the_deployment_only(prototype_run):
    summary, record = prototype_run
    frame = pd.DataFrame({'stage': record.true_stage.astype(int), 'position': record.position,
                          'velocity': record.velocity, 'preload': record.preload, 'embedment': record.embedment})
    expected = extremes_over_the_deployment(frame, record.travel)
    assert_table1_matches(summary['table1'], expected)
    # the run parks at rest, labelled stage 2 by the truth, deeper than the deployment's stage 2
    parked = frame[frame['position'].cummax() >= record.travel]
    assert (parked['stage'] == 2).any()
    assert parked['embedment'].max() * 1e3 > expected['2']['embedment_mm']
    assert summary['parked']['embedment_mm'] == pytest.approx(parked['embedment'].max() * 1e3, rel=1e-12)


def test_the_summary_carries_the_comparison(prototype_run):
    summary, _record = prototype_run
    comparison = summary['paper']
    cells = {(cell['stage'], cell['key']): cell for cell in comparison['table1']['cells']}
    assert len(cells) == 15 and comparison['table1']['comparable'] == 11
    for (stage, key), cell in cells.items():
        if (stage, key) == (2, 'speed_mm_s') or stage == 3:
            assert not cell['comparable'] and cell['relative_error'] is None and cell['not_comparable']
        else:
            assert cell['relative_error'] == pytest.approx(cell['ours'] / getattr(TABLE1[stage], key) - 1.0)
            assert cell['within_tolerance'] == (abs(cell['relative_error']) <= 0.10)
    assert comparison['table1']['within_tolerance'] == sum(bool(c['within_tolerance']) for c in cells.values())
    peaks = [tr['preload_peak_N'] for tr in summary['transitions']]
    assert comparison['peaks']['peaks_N'] == peaks
    assert comparison['peaks']['fall_ratios'] == pytest.approx([peaks[1] / peaks[0], peaks[2] / peaks[1]])
    assert comparison['friction']['plant']['order'].startswith('4 >')
    json.dumps(summary, allow_nan=False)  # what `tdrive sim --json` writes


def test_adams_per_wheel_peaks_and_their_fall():
    assert paper.ADAMS_PEAKS_PER_WHEEL_N == pytest.approx((50.0, 39.467, 32.1), abs=1e-3)
    assert paper.ADAMS_FALL_RATIOS == pytest.approx((0.789, 0.813), abs=1e-3)
    exact = paper.peak_comparison([{'preload_peak_N': p} for p in paper.ADAMS_PEAKS_PER_WHEEL_N])
    assert exact['within_tolerance'] and exact['ratio_differences'] == pytest.approx([0.0, 0.0], abs=1e-12)
    ours = paper.peak_comparison([{'preload_peak_N': p} for p in (47.3, 42.3, 38.2)])
    assert not ours['within_tolerance']
    assert ours['ratio_differences'][0] == pytest.approx(42.3 / 47.3 - 0.7893, abs=1e-3)
    assert not paper.peak_comparison([{'preload_peak_N': 50.0}, {'preload_peak_N': 39.5}])['within_tolerance']


def test_a_stage_not_reached_is_no_error_and_counts_as_missing():
    table1 = {'2': None, '3': None, '4': None, '5': None, '6': None}
    comparison = paper.table1_comparison(table1)
    assert comparison['within_tolerance'] == 0 and comparison['comparable'] == 11
    assert len(comparison['not_reached']) == 11 and comparison['largest_error'] is None


def test_the_model_orders_stage_6_just_below_stage_4_and_both_above_5_and_3():
    """The tube's conformity lowers stage 6's friction at equal preload by a quarter of a percent: the
    paper's 4 > 6, but never its 4 > 5 > 6 (docs/paper.md)."""
    order = paper.model_order(TABLE1[6].preload_N)
    assert order['order'] == '4 > 6 > 5 > 3'
    force = order['force_N']
    assert 0.0 < 1.0 - force['6'] / force['4'] < 0.01
    assert force['5'] < 0.9 * force['6']


def test_conformity_with_the_tube():
    wheel = 0.025
    assert conformal_radius(wheel, 1e6) == pytest.approx(wheel, rel=1e-7)  # a flat wall: the sphere's own
    radii = [conformal_radius(wheel, tube_radius(k)) for k in range(4)]
    assert all(a < b for a, b in zip(radii, radii[1:]))  # a narrower tube wraps the wheel closer
    assert tube_radius(3) == pytest.approx(0.138)
    contact = HertzContact(866e3)
    inside = [conformal_contact(contact, tube_radius(k)).mean_pressure_at_force(40.0) for k in range(4)]
    assert contact.mean_pressure_at_force(40.0) > inside[0] > inside[3]
    for bad in (wheel, 0.01, math.nan):
        with pytest.raises(ValueError, match='wall_radius'):
            conformal_radius(wheel, bad)
    with pytest.raises(ValueError, match='law'):
        conformal_contact(HertzContact(866e3, law='line'), 0.15)
    with pytest.raises(ValueError, match='first_radius'):
        tube_radius(40)


def test_the_truths_own_step_share_gives_back_the_truths_stages(prototype_run):
    """Relabelled at the plant's 3 % the stages are the truth's, sample for sample; at 10 % fewer are 5."""
    _summary, record = prototype_run
    edge = load_scene('prototype').plant.step_edges[0]
    args = (record.true_regime, record.true_stage, record.columns['step_fraction'], record.position, edge)
    assert np.array_equal(paper.relabel_stages(*args, 0.03), record.true_stage)
    wider = paper.relabel_stages(*args, 0.10)
    assert 0 < np.count_nonzero(wider == 5) < np.count_nonzero(record.true_stage == 5)
    assert np.array_equal(wider[record.true_stage < 4], record.true_stage[record.true_stage < 4])


def test_a_stage_whose_preloads_skip_the_common_range_gives_no_reading_there():
    """Stage 4 rolled at 10 N and 25 N only, stage 6 at 14-20 N: the common range is 14-20 N, where
    stage 4 has no point; it is left out of the order instead of failing the run's summary."""
    from tdrive_sim.paper import plant_order
    fast = np.ones(4)
    points = {4: (np.array([10.0, 10.5, 25.0, 25.5]), np.array([5.0, 5.2, 12.0, 12.2]), None, fast),
              6: (np.array([14.0, 15.0, 16.0, 20.0]), np.array([7.0, 7.5, 8.0, 10.0]), None, fast)}
    order = plant_order(points, 0.5)
    assert order['range_N'] == [14.0, 20.0]
    assert list(order['force_N']) == ['6'] and order['order'] == '6'
