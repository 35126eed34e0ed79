"""The process set-up of a run (no ROS graph): each process's priority."""
from __future__ import annotations

from pathlib import Path

from tdrive_sim.orchestrate import EXECUTABLES, LOCKSTEP_SIDE, LOCKSTEP_SIDE_NICE, LOOP_NICE, Stack


def test_lockstep_runs_the_detector_and_the_recorder_below_the_critical_path():
    realtime, lockstep = (Stack(1, Path('logs'), LOOP_NICE, lockstep=flag) for flag in (False, True))
    assert {name: realtime.nice_of(name) for name in EXECUTABLES} == dict.fromkeys(EXECUTABLES, LOOP_NICE)
    assert set(LOCKSTEP_SIDE) == {'stage_detector', 'recorder'} and LOCKSTEP_SIDE_NICE > 0
    assert {name: lockstep.nice_of(name) for name in EXECUTABLES} == {
        'plant': LOOP_NICE, 'preload_controller': LOOP_NICE,
        'stage_detector': LOOP_NICE + LOCKSTEP_SIDE_NICE, 'recorder': LOOP_NICE + LOCKSTEP_SIDE_NICE}
    # the composed process holds the controller: on the critical path
    assert lockstep.nice_of('tdrive_control_stack') == LOOP_NICE
