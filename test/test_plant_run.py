"""One run of the plant node without ROS: the thrust of each step, commands taken, /clock, the end."""
from __future__ import annotations

import json
import math

import pytest

from tdrive_sim.plant_loop import GraphCounts, build_params
from tdrive_sim.plant_run import FREE_RUN_STEPS, PlantRun

MS = 1_000_000


def plant_run(**values) -> PlantRun:
    """A run of the default device at 250 Hz (4 ms a step), with `values` for the plant node's parameters."""
    return PlantRun(*build_params({'duration': 0.1, **values}))


def test_without_a_profile_the_drive_is_held_at_zero_thrust_until_the_first_command():
    run = plant_run()
    assert run.sim.model.drive_held and run.start_note().endswith('0 N, drive held')
    assert run.thrust_for_step() == (0.0, None, '')
    verdict, note, step_now = run.take_command(40.0, 0.004, 4 * MS, now_ns=0)
    assert verdict.applied == 40.0 and not step_now
    assert note == 'first thrust command: following the commands; drive released'
    assert not run.sim.model.drive_held
    assert run.thrust_for_step() == (40.0, None, '')
    assert run.take_command(41.0, 0.008, 8 * MS, now_ns=0)[1] == ''  # only the first is noted


def test_with_a_profile_the_profile_drives_until_the_first_command():
    run = plant_run(thrust_times=[0.0, 1.0], thrust_values=[0.0, 100.0])
    assert not run.sim.model.drive_held and run.start_note().endswith('the open-loop profile')
    run.sim.step(0.0)
    assert run.thrust_for_step()[0] == pytest.approx(100.0 * run.sim.time)
    assert run.take_command(30.0, 0.004, 4 * MS, now_ns=0)[1].endswith('(open-loop profile ends)')


def test_stale_commands_stop_the_drive_and_returning_ones_resume_it():
    run = plant_run(command_timeout=0.01)
    run.take_command(40.0, 0.0, 0, now_ns=0)
    for _ in range(2):  # 8 ms without a command: not stale yet
        assert run.thrust_for_step() == (40.0, None, '')
        run.sim.step(40.0)
    run.sim.step(40.0)
    thrust, stale, note = run.thrust_for_step()  # 12 ms
    assert (thrust, stale) == (40.0, True) and run.sim.model.drive_held
    assert note.startswith('no thrust command for 0.012 s of sim time') and note.endswith('drive stopped')
    assert run.thrust_for_step() == (40.0, None, '')  # said once
    run.take_command(35.0, run.sim.time, 12 * MS, now_ns=0)
    assert run.thrust_for_step() == (35.0, False, 'thrust commands are back: drive resumed')
    assert not run.sim.model.drive_held


def test_a_rejected_command_changes_nothing_and_is_not_an_answer():
    run = plant_run(lockstep=True)
    run.sent(4 * MS, 0.004, now_ns=0, awaiting=True)
    verdict, note, step_now = run.take_command(math.inf, 0.004, 4 * MS, now_ns=MS)
    assert verdict.applied is None and (note, step_now) == ('', False)
    assert run.figures.awaiting and run.sim.model.drive_held and run.scheduler.awaiting == 0.004


def test_in_lockstep_the_answer_to_the_awaited_sample_makes_the_next_step_due():
    run = plant_run(lockstep=True)
    run.sent(4 * MS, 0.004, now_ns=0, awaiting=True)
    assert not run.take_command(40.0, 0.0, 0, now_ns=MS)[2]  # the answer to the sample before
    assert run.take_command(40.0, 0.004, 4 * MS, now_ns=2 * MS)[2]
    assert run.figures.latency.count == 1 and run.figures.latency.quantile(0.5) == pytest.approx(2.0, rel=0.02)


def test_clock_goes_out_every_clock_period_and_with_the_last_sample():
    run = plant_run(duration=0.036, clock_period=0.012)  # 9 steps, a clock every 3
    assert run.clock_every == 3
    due = []
    for _ in range(run.end_tick):
        run.sim.step(0.0)
        due.append(run.clock_due())
    assert due == [False, False, True] * 3 and run.finished


def test_the_last_clock_goes_out_whatever_the_clock_period():
    run = plant_run(duration=0.02, clock_period=0.012)  # 5 steps, a clock every 3
    for _ in range(run.end_tick):
        run.sim.step(0.0)
    assert run.sim.ticks == 5 and run.clock_due()


def test_an_exit_waits_only_for_the_answer_to_the_last_sample_of_a_finished_run():
    run = plant_run()
    run.sent(4 * MS, 0.004, now_ns=0, awaiting=False)
    assert not run.stop('finished', now_ns=MS)  # no command ever came: nothing is on its way
    run = plant_run()
    run.take_command(40.0, 0.0, 0, now_ns=0)
    run.sent(4 * MS, 0.004, now_ns=0, awaiting=True)
    assert not run.stop('failed', now_ns=MS)
    assert run.stop('finished', now_ns=MS) and run.scheduler.awaiting is None
    assert run.figures.stopped_ns == MS
    run.take_command(40.0, 0.004, 4 * MS, now_ns=2 * MS)
    assert not run.stop('finished', now_ns=3 * MS)


def test_a_run_time_change_takes_the_new_timeout_and_says_when_the_pace_changed():
    run = plant_run(**{'sensors.noise': True})
    generator = run.sim.sensor_model.generator
    _, _, node, sensors = build_params({'duration': 0.1, 'command_timeout': 0.5, 'sensors.noise': True})
    assert not run.set_params(node, sensors)
    assert run.commands.command_timeout == 0.5 and run.sim.sensor_model.generator is generator
    _, _, faster, noisier = build_params({'duration': 0.1, 'real_time_factor': 2.0, 'sensors.noise': True,
                                          'sensors.preload_noise': 0.5})
    assert run.set_params(faster, noisier)
    assert run.sim.sensor_model.params == noisier and run.sim.sensor_model.generator is generator


def test_free_running_takes_one_step_a_tick_and_real_time_those_due():
    run = plant_run(real_time_factor=0.0)
    assert run.steps_due(10**12) == FREE_RUN_STEPS == 1
    run = plant_run()
    assert run.restart_pace(0) == pytest.approx(0.004)  # 250 Hz: a step every 4 ms
    assert run.steps_due(12 * MS) == 3
    run.sim.step(0.0)
    run.set_params(build_params({'duration': 0.1, 'real_time_factor': 2.0})[2], run.sensors)
    assert run.restart_pace(12 * MS) == pytest.approx(0.002)  # re-anchored at tick 1, twice as fast
    assert run.steps_due(16 * MS) == 2


def test_the_graph_is_ready_with_the_sensor_readers_and_a_thrust_writer():
    run = plant_run(wait_for_subscribers=2)
    assert not run.graph_ready(GraphCounts(2, 0, 0))
    assert run.graph_ready(GraphCounts(2, 0, 1))


def test_the_metrics_file_holds_the_loop_figures(tmp_path):
    path = tmp_path / 'metrics.json'
    run = plant_run(metrics_file=str(path))
    run.sent(4 * MS, 0.004, now_ns=0, awaiting=False)
    run.take_command(40.0, 0.004, 4 * MS, now_ns=MS)
    run.write_metrics('finished', now_ns=2 * MS)
    metrics = json.loads(path.read_text())
    assert metrics['state'] == 'finished' and metrics['samples_published'] == metrics['samples_answered'] == 1
    assert metrics['commands_received'] == 1 and metrics['rate_hz'] == 250.0
    plant_run().write_metrics('finished', now_ns=0)  # no metrics_file: nothing written
    assert list(tmp_path.iterdir()) == [path]
