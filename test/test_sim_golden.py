"""`tdrive sim prototype --json` pinned: the figures of the shipped prototype run, against a stored copy.

The run is deterministic (seeded sensor noise, fixed-step integration), so every figure - status,
slip and jam counts, thrust mean and max, the detector's accuracy and confusion, the transitions,
the Table 1 cells and the integrator's work counts - must match the stored copy to 1e-9 relative;
only the times (`UNPINNED`) may differ, and a figure the copy does not have yet is not judged. Speed
work must leave this test passing unchanged. A commit that changes behaviour on purpose regenerates
the copy, with the same command the test runs:

    tdrive sim prototype --quiet --json test/data/sim_prototype.json
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from tdrive_sim.commands import sim as sim_command

GOLDEN = Path(__file__).resolve().parent / 'data' / 'sim_prototype.json'
UNPINNED = {'wall_time_s', 'tick_us'}
RELATIVE = 1e-9


def differences(expected, actual, path='') -> list[str]:
    """Where `actual` departs from `expected`: floats by more than RELATIVE, anything else at all; a key
    `actual` has beyond `expected`'s is a new figure, not a difference."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        missing = sorted(set(expected) - set(actual))
        found = [f'{path}: keys {missing} missing'] if missing else []
        for key in expected.keys() & actual.keys():
            found += differences(expected[key], actual[key], f'{path}.{key}')
        return found
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return [f'{path}: {len(actual)} items, expected {len(expected)}']
        return [d for k, (e, a) in enumerate(zip(expected, actual)) for d in differences(e, a, f'{path}[{k}]')]
    if isinstance(expected, float) and isinstance(actual, (int, float)) and not isinstance(actual, bool):
        close = math.isclose(actual, expected, rel_tol=RELATIVE, abs_tol=1e-300)
        return [] if close else [f'{path}: {actual!r}, expected {expected!r}']
    same = (type(expected), expected) == (type(actual), actual)
    return [] if same else [f'{path}: {actual!r}, expected {expected!r}']


def test_differences_sees_a_change_in_the_ninth_digit_and_in_a_count():
    golden = {'thrust_mean_N': 37.68971807797531, 'slip_events': 0, 'table1': {'3': None}}
    assert differences(golden, dict(golden)) == []
    assert differences(golden, {**golden, 'thrust_mean_N': 37.68971807797531 * (1 + 3e-9)})
    assert differences(golden, {**golden, 'slip_events': 1})
    assert differences(golden, {**golden, 'table1': {'3': {'speed_mm_s': 1.0}}})
    assert differences(golden, {'slip_events': 0, 'table1': {'3': None}})  # a figure gone
    assert differences(golden, {**golden, 'new_figure': 1.0}) == []


@pytest.mark.slow
def test_shipped_prototype_run_gives_the_pinned_figures(tmp_path):
    path = tmp_path / 'summary.json'
    parser = argparse.ArgumentParser()
    sim_command.add_arguments(parser)
    assert sim_command.run(parser.parse_args(['prototype', '--quiet', '--json', str(path)])) == 0
    actual = json.loads(path.read_text())
    expected = json.loads(GOLDEN.read_text())
    for key in UNPINNED:
        expected.pop(key, None), actual.pop(key, None)
    assert expected['status'] == 'deployed' and len(expected['transitions']) == 3  # the copy is a whole run
    assert differences(expected, actual) == []
