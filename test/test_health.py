"""The pure health functions behind /diagnostics (no ROS)."""
from __future__ import annotations

import math

from tdrive_control.health import ERROR, OK, WARN, input_health, with_qos


def health(**kwargs):
    base = dict(stale=False, age=0.001, stale_timeout=0.1, rate=1000.0, problem=None, incompatible_qos=0)
    return input_health(**{**base, **kwargs})


def test_input_is_ok_with_its_rate_while_samples_arrive():
    assert health() == (OK, '1000 samples/s')


def test_input_waits_for_its_first_sample_with_a_warning():
    assert health(age=math.nan, rate=0.0) == (WARN, 'waiting for the first sensor sample')


def test_stale_input_is_an_error_naming_its_age_and_timeout():
    level, message = health(stale=True, age=0.25)
    assert level == ERROR
    assert message == 'stale: no sensor sample for 0.250 s (stale_timeout 0.1 s, wall clock)'


def test_a_node_problem_raises_the_level_and_is_appended():
    assert health(problem=(WARN, '2 sample(s) skipped')) == (WARN, '1000 samples/s; 2 sample(s) skipped')
    assert health(stale=True, age=1.0, problem=(WARN, 'x'))[0] == ERROR


def test_incompatible_qos_peers_make_at_least_a_warning():
    assert health(incompatible_qos=2) == (WARN, '1000 samples/s; incompatible QoS with 2 peer(s)')
    assert with_qos(ERROR, 'failed', 1) == (ERROR, 'failed; incompatible QoS with 1 peer(s)')
    assert with_qos(OK, 'ok', 0) == (OK, 'ok')


def test_command_health_counts_the_window_and_levels_it():
    """The controller's command health: the first of a kind in a window is notable, holds and limits
    WARN with the last one named, a stale hold is ERROR, a new window starts clean."""
    from tdrive_control.controller import Command, ControlStatus
    from tdrive_control.health import ERROR, OK, WARN, CommandHealth

    def command(status, detail=''):
        return Command(1.0, 40.0, 30.0, 1.0, 0.0, 0.0, 15.0, status, detail)
    health = CommandHealth()
    kwargs = dict(thrust_max=120.0, regimes_received=5, default_regime='unloaded', clock_mismatch=False)
    assert health.level(None, **kwargs)[0] == WARN
    assert not health.count(command(ControlStatus.OK), None, saturated=False, old_regime=False)
    assert health.level(command(ControlStatus.OK), **kwargs) == (OK, 'ok: 40.000 N')
    assert health.count(command(ControlStatus.LIMITED_JAM), None, saturated=False, old_regime=False)
    assert not health.count(command(ControlStatus.LIMITED_JAM), None, saturated=False, old_regime=False)
    level, message = health.level(command(ControlStatus.OK), **kwargs)
    assert level == WARN and '2 command(s) at a model limit (last: limited: drive torque (jam) at the step)' in message
    stale = command(ControlStatus.HELD_STALE, '0.2 s old')
    assert health.count(stale, None, saturated=False, old_regime=False)  # entering an ERROR hold
    assert health.level(stale, **kwargs)[0] == ERROR and health.last_held == 'held: stale reading (0.2 s old)'
    assert health.count(command(ControlStatus.OK), None, saturated=False, old_regime=False)  # and leaving it
    health.reset_window()
    assert health.level(command(ControlStatus.OK), **kwargs)[0] == OK and health.held == 1
