"""The preload controller node's pure policy: regime messages read, samples paired, answers and estimates."""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest

from tdrive_control.controller import Command, ControlInput, ControllerParams, ControlStatus, PreloadController
from tdrive_control.controller_loop import (CLOCK_MISMATCH_S, PENDING_LOOKS, ControllerLoop, EstimateGate,
                                            SamplePairing, regime_reading)
from tdrive_control.estimator import Estimate, EstimateSource
from tdrive_control.health import ERROR, WARN
from tdrive_control.interfaces import REGIME_STATUS, THRUST_TOPIC
from tdrive_control.model.regimes import Regime
from tdrive_control.regime_buffer import RegimeBuffer

MS = 1_000_000
STEADY_ROLLING = (0.0, 0.01, math.radians(30.0), 5e-4, 30.0, 0.4)
"""A readable sample's `CONTROLLER_NEEDS` values: rolling at 10 mm/s under 30 N."""


def status(name: str = REGIME_STATUS, message: str = 'static', **values: str) -> SimpleNamespace:
    return SimpleNamespace(name=name, message=message,
                           values=[SimpleNamespace(key=k, value=v) for k, v in values.items()])


# --- regime messages ------------------------------------------------------------------------------

def test_a_regime_message_gives_its_regime_and_identified_modulus():
    reading = regime_reading([status('other', 'sliding'), status(device_modulus='2500000.0', stage='1')])
    assert reading == (Regime.STATIC, 2.5e6)


@pytest.mark.parametrize('values', [{}, {'device_modulus': 'n/a'}])
def test_a_missing_or_unreadable_modulus_is_nan(values):
    regime, modulus = regime_reading([status(message='sliding', **values)])
    assert regime is Regime.SLIDING and math.isnan(modulus)


@pytest.mark.parametrize('statuses', [[], [status('other')], [status(message='flying')]])
def test_a_message_without_a_regime_status_naming_a_regime_is_refused(statuses):
    assert regime_reading(statuses) is None


# --- pairing --------------------------------------------------------------------------------------

def test_own_pairing_without_wait_answers_at_once_with_the_samples_stamp():
    pairing = SamplePairing('own', 0.0)
    assert pairing.offer('a', 5 * MS, RegimeBuffer(), 0) == ('a', 5 * MS)
    assert pairing.look_period() is None


def test_a_sample_waits_for_its_regime_and_is_answered_when_it_comes():
    pairing, regimes = SamplePairing('own', 0.02), RegimeBuffer()
    regimes.add(1 * MS, Regime.STATIC)
    assert pairing.offer('a', 1 * MS, regimes, 0) == ('a', 1 * MS)  # its regime is there: no wait
    assert pairing.offer('b', 2 * MS, regimes, 0) is None
    assert pairing.arrived(3 * MS) is None
    assert pairing.arrived(2 * MS) == 'b'
    assert pairing.overdue(10**12) == []  # answered once only
    assert pairing.look_period() == pytest.approx(0.02 / PENDING_LOOKS)


def test_a_sample_whose_regime_does_not_come_is_answered_after_the_wait_oldest_first():
    pairing, regimes = SamplePairing('own', 0.02), RegimeBuffer()
    pairing.offer('a', 1 * MS, regimes, 0)
    pairing.offer('b', 2 * MS, regimes, 5 * MS)
    assert pairing.overdue(19 * MS) == []
    assert pairing.overdue(20 * MS) == [('a', 1 * MS)]  # it waited regime_wait
    assert pairing.overdue(24 * MS) == []
    assert pairing.overdue(25 * MS) == [('b', 2 * MS)]


def test_no_sample_waits_once_regime_wait_is_zero():
    pairing, regimes = SamplePairing('own', 0.5), RegimeBuffer()
    pairing.offer('a', 1 * MS, regimes, 0)
    pairing.offer('b', 2 * MS, regimes, 0)
    pairing.wait = 0.0
    assert pairing.overdue(0) == [('a', 1 * MS), ('b', 2 * MS)]


def test_previous_pairing_answers_with_the_regime_of_the_sample_before():
    pairing, regimes = SamplePairing('previous', 0.02), RegimeBuffer()
    assert pairing.offer('a', 1 * MS, regimes, 0) == ('a', None)  # the first: the default regime
    regimes.add(1 * MS, Regime.STATIC)
    assert pairing.offer('b', 2 * MS, regimes, 0) == ('b', 1 * MS)  # never waits for its own hop
    assert pairing.offer('c', 3 * MS, regimes, 0) is None  # the regime of 'b' has not come
    assert pairing.arrived(2 * MS) == 'c'


# --- the estimate ---------------------------------------------------------------------------------

def command(stamp: float, friction_ratio: float = 1.0, estimate: bool = True, grip_limits: int = 0) -> Command:
    belief = Estimate(stamp, friction_ratio, EstimateSource.ESTIMATED, 1.2, EstimateSource.MODEL, 3.5, 0.25, 0.01,
                      grip_limits)
    return Command(stamp, 40.0, 30.0, 0.8, 0.0, 0.0, 5.0, ControlStatus.OK, estimate=belief if estimate else None,
                   contact_modulus=2.5e6)


def test_the_estimate_goes_out_when_the_belief_changes_and_every_period_otherwise():
    gate = EstimateGate(period=0.1)
    assert gate.values(command(1.0)) == ('1.0', 'estimated', '1.2', 'model', '2500000.0', '3.5', '0.25', '0.01', '0')
    assert gate.values(command(1.05)) is None
    assert gate.values(command(1.06, friction_ratio=0.9)) is not None  # a new belief: at once
    assert gate.values(command(1.15, friction_ratio=0.9)) is None
    assert gate.values(command(1.17, friction_ratio=0.9)) is not None  # 0.11 s after the last one sent
    assert gate.values(command(1.18, friction_ratio=0.9, grip_limits=1))[-1] == '1'  # a grip limit: at once
    assert gate.values(command(2.0, estimate=False)) is None


# --- answers --------------------------------------------------------------------------------------

def test_an_answer_uses_the_paired_regime_and_its_identified_modulus():
    loop = ControllerLoop(PreloadController())
    loop.regimes.add(1 * MS, Regime.STEADY_ROLLING, 2.0e6)
    answer, error, notable = loop.answer(0.001, 1 * MS, STEADY_ROLLING, None, now=0.001)
    own = PreloadController().update(ControlInput(0.001, Regime.STEADY_ROLLING, *STEADY_ROLLING, 2.0e6), now=0.001)
    assert answer == own and error is None
    assert loop.thrust == own.thrust and loop.regime_used is Regime.STEADY_ROLLING
    assert loop.commands == 1 and loop.regimes.matched == 1


def test_a_controller_that_raises_holds_the_last_thrust_and_counts_an_error():
    controller = PreloadController()
    loop = ControllerLoop(controller)
    first, _, _ = loop.answer(0.001, None, STEADY_ROLLING, None, now=0.001)

    def broken(sample, now=None):
        raise ZeroDivisionError('division by zero')
    controller.update = broken
    held, error, notable = loop.answer(0.002, None, STEADY_ROLLING, None, now=0.002)
    assert held.status is ControlStatus.HELD_ERROR and held.thrust == first.thrust == loop.thrust
    assert error == 'controller failed on the sample at 0.002000 s: division by zero; thrust held'
    assert notable and loop.errors == 1 and loop.health.window['errors'] == 1
    assert loop.command_level(0.002)[0] == ERROR


def test_a_non_finite_command_is_never_sent():
    controller = PreloadController()
    loop = ControllerLoop(controller)
    loop.answer(0.001, None, STEADY_ROLLING, None, now=0.001)
    sent = loop.thrust
    controller.update = lambda sample, now=None: dataclasses.replace(command(0.002), thrust=math.nan)
    loop.answer(0.002, None, STEADY_ROLLING, None, now=0.002)
    assert loop.thrust == sent and loop.nonfinite == 1 and loop.commands == 2
    assert ('errors', '1') in loop.command_values(0.002)


def test_a_bad_sample_is_held_counted_and_reported_on_the_input_status():
    loop = ControllerLoop(PreloadController())
    values = (math.nan,) + STEADY_ROLLING[1:]
    held, _, notable = loop.answer(0.001, None, values, 'axial position is nan', now=0.001)
    assert held.status is ControlStatus.HELD_BAD_READING and notable
    problem, reported = loop.input_report()
    assert problem == (WARN, '1 bad sample(s) (last: axial position is nan)')
    assert ('bad_samples', '1') in reported


def test_a_stale_hold_far_from_the_node_clock_asks_for_use_sim_time():
    loop = ControllerLoop(PreloadController())
    loop.answer(1.0, None, STEADY_ROLLING, None, now=1.0 + CLOCK_MISMATCH_S + 1.0)
    level, message = loop.command_level(1.0 + CLOCK_MISMATCH_S + 1.0)
    assert level == ERROR and 'use_sim_time' in message
    assert 'use_sim_time' not in loop.command_level(2.0)[1]


def test_the_command_values_count_the_published_commands_and_show_the_limits():
    loop = ControllerLoop(PreloadController(ControllerParams(thrust_max=80.0)))
    for k in range(3):
        loop.answer(0.001 * (k + 1), None, STEADY_ROLLING, None, now=0.001 * (k + 1))
    values = dict(loop.command_values(0.5))
    assert values[f'published:{THRUST_TOPIC}'] == values['commands'] == '3'
    assert values['thrust_max_N'] == '80.0' and values['node_time_s'] == '0.500000000'
    assert values['regime'] == 'unloaded' and values['regime_none'] == '3'
