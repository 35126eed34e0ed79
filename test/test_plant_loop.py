"""The plant node's policy without ROS: pacing, command supervision, loop figures, health."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from tdrive_control.health import ERROR, OK, WARN
from tdrive_control.parameters import ParameterError
from tdrive_sim.physics.sensors import SensorModel, SensorParams
from tdrive_sim.plant_loop import (LATENCY_BINS, MAX_CATCH_UP_S, MIN_TIMER_PERIOD, PENDING_ANSWERS, CommandSupervisor,
                                   GraphCounts, LatencyHistogram, LoopFigures, StepScheduler, build_params,
                                   sensor_model_for, simulation_health)

MS = 1_000_000


def run_params(**kwargs):
    base = dict(rate=1000.0, real_time_factor=1.0, lockstep=False, duration=2.0, wait_for_subscribers=0,
                wait_for_truth_subscribers=0)
    return SimpleNamespace(**{**base, **kwargs})


# --- StepScheduler -------------------------------------------------------------------------------

def test_the_timer_runs_at_the_paced_rate_within_its_shortest_period_and_free_at_zero():
    assert StepScheduler(1000.0, 1.0).timer_period() == pytest.approx(1e-3)
    assert StepScheduler(1000.0, 10.0).timer_period() == MIN_TIMER_PERIOD
    assert StepScheduler(1000.0, 0.0).timer_period() == 0.0


def test_the_steps_due_follow_the_steady_clock_from_the_anchor():
    scheduler = StepScheduler(1000.0, 1.0)
    scheduler.restart(10 * MS, 5, 1.0)
    assert scheduler.due(10 * MS, 5) == 0
    assert scheduler.due(13 * MS, 5) == 3       # 3 ms late: three steps catch up
    assert scheduler.due(13 * MS, 8) == 0       # taken
    assert scheduler.due(12 * MS, 8) == 0       # never negative
    assert scheduler.lag_events == 0


def test_a_debt_beyond_the_catch_up_limit_is_dropped_and_counted():
    scheduler = StepScheduler(1000.0, 1.0)
    scheduler.restart(0, 0, 1.0)
    limit = int(math.ceil(MAX_CATCH_UP_S * 1000.0))
    assert scheduler.due(1000 * MS, 0) == limit
    assert scheduler.lag_events == 1
    assert scheduler.due(1000 * MS, limit) == 0  # re-anchored: the long-run rate goes on from here


def test_lockstep_waits_for_the_answer_to_the_last_sample_or_times_out():
    scheduler = StepScheduler(1000.0, 0.0)
    scheduler.await_answer(0.005, now_ns=0)
    assert not scheduler.answered(0.004, period=1e-3)
    assert not scheduler.overdue(40 * MS, timeout=0.05)
    assert scheduler.answered(0.005, period=1e-3) and scheduler.awaiting is None
    assert not scheduler.answered(0.005, period=1e-3)
    scheduler.await_answer(0.006, now_ns=0)
    assert scheduler.overdue(60 * MS, timeout=0.05) and scheduler.lockstep_timeouts == 1
    assert scheduler.awaiting is None


# --- CommandSupervisor ---------------------------------------------------------------------------

def test_non_finite_commands_are_rejected_and_out_of_range_ones_clamped():
    commands = CommandSupervisor(thrust_max=100.0, command_timeout=0.1, has_profile=False)
    verdict = commands.take(math.nan, 0.001, 0.002)
    assert verdict.applied is None and 'not finite' in verdict.warning and commands.last_command is None
    verdict = commands.take(150.0, 0.002, 0.003)
    assert verdict.applied == 100.0 and verdict.first and 'clamped' in verdict.warning
    assert commands.take(-5.0, 0.003, 0.004).applied == 0.0
    verdict = commands.take(40.0, 0.004, 0.005)
    assert (verdict.applied, verdict.warning, verdict.first) == (40.0, None, False)
    assert (commands.received, commands.rejected, commands.clamped) == (4, 1, 2)
    assert commands.last_command_stamp == 0.004 and commands.last_command_time == 0.005
    level, message = commands.health(0.005)
    assert level == WARN and '1 non-finite command(s) rejected' in message and '2 command(s) clamped' in message
    commands.new_window()
    assert commands.health(0.005) == (OK, 'ok')


def test_before_the_first_command_the_profile_or_zero_thrust_holds():
    profile = CommandSupervisor(100.0, 0.1, has_profile=True)
    assert profile.thrust(0.3, lambda t: 10.0 * t) == (3.0, None)
    assert profile.health(0.3) == (OK, 'open-loop thrust profile until the first command')
    waiting = CommandSupervisor(100.0, 0.1, has_profile=False)
    assert waiting.thrust(0.3, lambda t: 10.0 * t) == (0.0, None)
    assert waiting.health(0.3)[0] == WARN
    assert dict(waiting.values(0.3, 0.0, True))['source'] == 'none'


def test_stale_commands_hold_the_last_thrust_with_an_error_until_one_comes_back():
    commands = CommandSupervisor(100.0, command_timeout=0.1, has_profile=False)
    commands.take(30.0, 0.0, 1.0)
    assert commands.thrust(1.1, lambda t: 0.0) == (30.0, None)          # exactly at the timeout: not stale
    assert commands.thrust(1.2, lambda t: 0.0) == (30.0, True)
    assert commands.thrust(1.3, lambda t: 0.0) == (30.0, None)          # still stale: no change
    level, message = commands.health(1.3)
    assert level == ERROR and message.startswith('stale: no good command for 0.300 s')
    assert commands.stale_note(1.3).startswith('no thrust command for 0.300 s of sim time')
    commands.take(35.0, 1.3, 1.3)
    assert commands.thrust(1.31, lambda t: 0.0) == (35.0, False)
    assert commands.stale_events == 1
    values = dict(commands.values(1.31, 35.0, False))
    assert values['last_command_N'] == '35.0' and values['stale'] == 'false' and values['drive_held'] == 'false'


# --- the loop figures ----------------------------------------------------------------------------

def test_the_latency_quantiles_are_within_two_percent_of_the_samples():
    histogram = LatencyHistogram()
    assert math.isnan(histogram.quantile(0.5))
    for latency_us in range(100, 1100):
        histogram.add(latency_us * 1000)
    assert histogram.count == 1000
    assert histogram.quantile(0.5) == pytest.approx(0.6, rel=0.021)
    assert histogram.quantile(0.99) == pytest.approx(1.09, rel=0.021)
    histogram.add(10**12)                                   # slower than the last bin: kept there
    assert histogram.counts[LATENCY_BINS - 1] == 1


def test_loop_figures_pair_answers_with_their_samples_and_forget_the_oldest():
    figures = LoopFigures()
    figures.sent(1_000, now_ns=5 * MS)
    figures.answered(2_000, now_ns=6 * MS)                  # answers no sample
    assert figures.awaiting and figures.latency.count == 0
    figures.answered(1_000, now_ns=6 * MS)
    assert not figures.awaiting and figures.latency.count == 1
    for key in range(PENDING_ANSWERS + 1):
        figures.sent(key, now_ns=10 * MS)
    figures.answered(0, now_ns=11 * MS)
    assert figures.latency.count == 1                       # the oldest was forgotten
    figures.stopped_ns = 15 * MS
    summary = figures.summary(now_ns=99 * MS)
    assert summary['samples_published'] == PENDING_ANSWERS + 2 and summary['wall_time_s'] == pytest.approx(0.01)


def test_the_graph_is_ready_when_every_awaited_peer_is_there():
    run = run_params(wait_for_subscribers=3, wait_for_truth_subscribers=1)
    assert GraphCounts(3, 1, 1).ready(run, has_profile=False)
    assert not GraphCounts(3, 1, 0).ready(run, has_profile=False)  # no thrust writer
    assert GraphCounts(3, 1, 0).ready(run, has_profile=True)  # a profile drives
    assert not GraphCounts(3, 0, 1).ready(run, has_profile=False)  # no truth reader
    assert not GraphCounts(2, 1, 1).ready(run, has_profile=False)
    assert '2 of 3 sensor subscribers, 0 of 1 truth' in GraphCounts(2, 0, 1).describe(run)


# --- health and parameters -----------------------------------------------------------------------

def health(**kwargs):
    base = dict(state='running', failure=None, run=run_params(), node=run_params(), lockstep_timeouts=0, wall=1.0,
                step_rate=1000.0, deployed=False, incompatible_qos=0)
    return simulation_health(**{**base, **kwargs})


def test_simulation_health_names_the_state():
    assert health() == (OK, 'running')
    assert health(step_rate=800.0) == (WARN, 'behind real time: 800 of 1000 steps/s')
    assert health(step_rate=800.0, wall=0.2) == (OK, 'running')
    assert health(state='failed', failure='NaN state', deployed=True) == (ERROR, 'plant failed: NaN state; '
                                                                                 'stepping stopped')
    assert health(state='finished', deployed=True)[1] == 'finished: duration 2 s reached, stepping stopped; deployed'
    assert health(node=run_params(real_time_factor=0.0))[1] == 'running free (real_time_factor 0)'
    assert health(node=run_params(lockstep=True), lockstep_timeouts=2)[1] == 'lockstep (2 answers late past ' \
                                                                             'command_timeout)'
    assert health(incompatible_qos=1) == (WARN, 'running; incompatible QoS with 1 peer(s)')


def test_build_params_rejects_a_run_of_too_many_ticks():
    plant, run, node, sensors = build_params({'rate': 1000.0, 'sensors.noise': False, 'lockstep': True})
    assert run.rate == 1000.0 and node.lockstep and sensors.noise is False
    with pytest.raises(ParameterError, match='too many control ticks'):
        build_params({'rate': 5000.0, 'duration': 86400.0})


def test_a_sensor_change_at_run_time_goes_on_with_the_same_noise_stream():
    old = SensorModel(SensorParams(noise=True))
    new = sensor_model_for(SensorParams(noise=True, preload_noise=0.5), old)
    assert new.generator is old.generator and new.params.preload_noise == 0.5
    assert sensor_model_for(SensorParams(noise=False), old).generator is None
