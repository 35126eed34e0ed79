"""The plant on stiff and extreme cases: whole runs through `load_scene` + `tdrive_sim.offline.run_scene`
with the scene's open-loop thrust (the plant's behaviour, not the controller's, is under test), and
the `PlantSimulator` contract (never raises, never lets a NaN out).

Every run must end with a finite record and the status the physics implies. Where a status is
asserted, the docstring says why; the friction bounds come from the model's laws
(`tdrive_control.model.friction`), not from the plant.
"""
from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from tdrive_control.model.contact import HertzContact
from tdrive_control.model.friction import RubberModel, friction_coefficient
from tdrive_control.model.regimes import Regime
from tdrive_sim.offline import run_scene
from tdrive_sim.physics.plant import PlantModel
from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.scene import load_scene

STATUSES = {'deployed', 'jammed', 'slipped', 'incomplete', 'infeasible'}


def run(name, overrides=()):
    scene = load_scene(name, ['sensors.noise=false', *overrides])
    # the open-loop thrust profile where run_scene can also close the loop with the controller
    options = {'mode': 'open-loop'} if 'mode' in inspect.signature(run_scene).parameters else {}
    summary, record = run_scene(scene, **options)
    return scene, summary, record


def assert_finite_record(summary, record):
    assert summary.get('failure') is None, summary.get('failure')
    assert summary['status'] in STATUSES
    arrays = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)
              if isinstance(getattr(record, f.name), np.ndarray)}
    arrays.update(getattr(record, 'columns', {}) or {})
    assert record.t.size > 0
    for name, values in arrays.items():
        if values.dtype.kind == 'f':
            assert np.all(np.isfinite(values)), name
    assert summary['sim_time_s'] == pytest.approx(float(record.t[-1]))


def resistance_at_stow(plant):
    model = PlantModel(plant)
    return model.resistance(0.0) if callable(model.resistance) else model.resistance


def best_traction(plant, normal_force):
    """An upper bound on the traction the wheel can have at a normal force: the largest combined
    coefficient of any regime (eq. 44-47, at the Hertz mean pressure, rolling at up to twice the
    drive speed, sliding at any speed) times the force and the plant's friction scale."""
    rubber = RubberModel(e_star=plant.contact_modulus, relaxation_time=plant.relaxation_time,
                         modulus_ratio=plant.modulus_ratio)
    pressure = float(HertzContact(e_star=plant.contact_modulus, radius=plant.wheel_radius)
                     .mean_pressure_at_force(normal_force))
    speeds = np.concatenate(([0.0], np.logspace(-6, 1, 50)))
    mu = max(float(np.max(friction_coefficient(regime, pressure=pressure, speed=2 * plant.drive_speed,
                                               slip_speed=speeds, rubber=rubber, radius=plant.wheel_radius)))
             for regime in (Regime.STATIC, Regime.SLIDING, Regime.STEADY_ROLLING, Regime.TRANSITIONAL_ROLLING))
    return plant.friction_scale * mu * normal_force


# --- stiff rubber ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('name,overrides', [
    ('prototype', ['contact_modulus=86.64e6', 'rate=500', 'duration=8']),
    ('prototype', ['contact_modulus=86.64e6', 'rate=200', 'duration=8']),
    ('stiff', ['rate=200']),
], ids=['stiff-rubber-500Hz', 'stiff-rubber-200Hz', 'stiff-scene-200Hz'])
def test_stiff_rubber_cannot_carry_the_load_and_slips_in_place(name, overrides):
    """Rubber 100 times stiffer: at the same preload the contact is smaller and its pressure about
    21 times higher, so every friction law of the model gives far less grip (static and adhesion fall
    with pressure, adhesion and hysteresis scale with E''/E*). Even at twice the largest thrust as
    normal force the best traction is below the load share plus the carriage's weight: the carriage
    can never leave its stowed stop (x <= 0), and the driven wheel spins in the contact - 'slipped'.
    A numerical failure that throws the carriage up the tube (a spurious jump of energy) fails here."""
    scene, summary, record = run(name, overrides)
    plant = scene.plant
    largest_force = 2.0 * max(scene.run.thrust_values)
    assert best_traction(plant, largest_force) < resistance_at_stow(plant)
    assert_finite_record(summary, record)
    assert float(np.max(record.position)) <= 0.0, f'carriage lifted to {np.max(record.position) * 1e3:.3g} mm'
    assert summary['status'] == 'slipped'
    assert summary['transitions'] == []


def test_short_relaxation_time_still_deploys():
    """A relaxation time tau 100 times shorter. The grip laws the wheel relies on - static, adhesion, hysteresis and
    elastic rolling (eq. 3, 34, 42, 43) - do not contain tau; it enters only the contact's damping, the
    rolling resistance (100 times smaller: less to overcome) and the Zener sliding term (a few
    thousandths). So the prototype's thrust must still take the wheel through its three steps."""
    scene, summary, record = run('prototype', ['relaxation_time=5e-4', 'rate=200'])
    assert_finite_record(summary, record)
    assert summary['status'] == 'deployed'
    assert len(summary['transitions']) == scene.plant.step_count


# --- start from rest, loads, speeds, thrusts --------------------------------------------------------------

def test_start_from_rest_is_regular():
    """The default start: carriage stowed, wheel retracted, all at rest. The break-away (creep is
    singular at zero speed in eq. 32) must pass without a slip or a backward run: the prototype's
    profile then deploys. The first samples are at rest and unloaded, the wheel bears before the
    drive starts (static), and it rolls after."""
    scene, summary, record = run('prototype', ['rate=200'])
    assert_finite_record(summary, record)
    assert summary['status'] == 'deployed' and summary['slip_events'] == 0
    assert record.true_regime[0] == Regime.UNLOADED.index
    assert abs(record.velocity[0]) < 1e-6
    before_drive = record.t < scene.plant.drive_start
    assert Regime.STATIC.index in set(record.true_regime[before_drive])
    assert np.max(np.abs(record.position[before_drive])) < 1e-4  # nothing moves before the drive starts
    assert float(np.min(record.velocity)) > -2e-3  # never runs back


@pytest.mark.parametrize('overrides', [['load=0'], ['load=0', 'gravity=0']], ids=['no-load', 'no-load-orbit'])
def test_zero_load_deploys(overrides):
    """Less to push than the prototype (nothing at all in orbit): the wheel rolls the carriage up at
    its drive speed and through every step."""
    scene, summary, record = run('prototype', ['rate=200', *overrides])
    assert_finite_record(summary, record)
    assert summary['status'] == 'deployed'
    assert summary['slip_events'] == 0 and summary['jam_events'] == 0
    assert float(np.max(record.position)) >= scene.plant.travel


def test_zero_drive_speed_goes_nowhere_without_slipping():
    """Speed set point zero: the PI loop holds the wheel, nothing asks for traction beyond holding
    the load, so the carriage stays stowed, the wheel never slides and the motor never saturates.
    Not deployed, no slip and no jam: the time ran out, 'incomplete'."""
    scene, summary, record = run('prototype', ['drive_speed=0', 'rate=200', 'duration=6'])
    assert_finite_record(summary, record)
    assert summary['status'] == 'incomplete'
    assert summary['slip_events'] == 0 and summary['jam_events'] == 0
    assert Regime.SLIDING.index not in set(record.true_regime)
    assert float(np.max(np.abs(record.position))) < 1e-4


def test_a_step_too_tall_and_steep_is_never_climbed():
    """A 20 mm sharp (90 degree) step. The hub can retract only to hub_retracted (-10 mm), so the
    undeformed wheel would still overlap the next stage's wall by 10 mm: the face must be climbed,
    and a vertical face gives the wheel nothing to climb on. The carriage cannot get past the edge:
    'jammed' or 'slipped', never 'deployed'."""
    scene, summary, record = run('prototype', ['step_height=0.02', 'step_angle=1.5707963267948966', 'rate=200',
                                               'duration=12'])
    assert_finite_record(summary, record)
    assert summary['status'] in {'jammed', 'slipped'}
    assert float(np.max(record.position)) < scene.plant.first_step


def test_thrust_too_small_to_hold_the_wheel():
    """5 N of thrust: the normal force can be at most about that, and the best traction at 5 N is
    below the load share plus the carriage's weight. The carriage never leaves its stop."""
    scene, summary, record = run('prototype', ['thrust_values=[0, 5]', 'rate=200', 'duration=6'])
    plant = scene.plant
    assert best_traction(plant, 2 * 5.0) < resistance_at_stow(plant)
    assert_finite_record(summary, record)
    assert summary['status'] in {'jammed', 'slipped', 'incomplete'}
    assert float(np.max(record.position)) <= 0.0
    assert float(np.max(record.preload)) <= 5.0


def test_a_load_the_wheel_cannot_carry():
    """1e4 N on the device, 1667 N on this wheel: far beyond both the friction at the prototype's
    thrust and what the motor's torque limit can put through the wheel (1 N m / 25 mm = 40 N)."""
    scene, summary, record = run('prototype', ['load=1e4', 'rate=200', 'duration=6'])
    plant = scene.plant
    assert best_traction(plant, 2.0 * max(scene.run.thrust_values)) < resistance_at_stow(plant)
    assert_finite_record(summary, record)
    assert summary['status'] in {'jammed', 'slipped'}
    assert float(np.max(record.position)) <= 0.0


def test_huge_thrust_jams_or_crushes_but_stays_finite():
    """1e4 N of thrust: the hub runs to its stroke end and the rubber is crushed deep (more than the
    step height), the stop carrying the rest. At the first step the wall comes 4 mm further in, which
    would take a radial retreat against 1e4 N: the motor's 40 N of traction cannot do that, so the
    carriage stops at the first step. Finite throughout; the wheel is never pushed past its hub."""
    scene, summary, record = run('prototype', ['thrust_max=1e4', 'thrust_values=[0.0, 10000.0]', 'rate=200',
                                               'duration=12'])
    plant = scene.plant
    assert_finite_record(summary, record)
    assert summary['status'] in {'jammed', 'slipped'}
    assert float(np.max(record.position)) < plant.first_step
    assert float(np.max(record.embedment)) > plant.step_height  # crushed deeper than a step
    assert float(np.max(record.embedment)) < plant.wheel_radius
    assert float(np.max(record.preload)) <= plant.thrust_max


# --- the PlantSimulator contract -------------------------------------------------------------------------------

def _simulator(ticks=200):
    scene = load_scene('prototype', ['rate=200', 'sensors.noise=false'])
    sim = PlantSimulator(scene.plant, scene.sensors, period=scene.run.period)
    for _ in range(ticks):
        sim.step(85.0)
    return sim


@pytest.mark.parametrize('command', [math.nan, math.inf, -math.inf])
def test_a_non_finite_thrust_command_counts_as_zero(command):
    """The state after a non-finite command is the state after a zero command, to the bit, and stays
    finite: nothing non-finite reaches the plant's thrust target."""
    poisoned, clean = _simulator(), _simulator()
    assert np.array_equal(poisoned.state, clean.state)
    for _ in range(20):
        poisoned.step(command)
        clean.step(0.0)
        assert poisoned.failure is None
        assert np.all(np.isfinite(poisoned.state))
    assert poisoned.thrust_command == 0.0
    assert np.array_equal(poisoned.state, clean.state)
    assert poisoned.time == clean.time


def test_a_single_nan_from_the_right_hand_side_never_gets_out():
    sim = _simulator()
    real = sim.model.rhs
    calls = []

    def once(t, s, command):
        calls.append(t)
        return [math.nan] * len(s) if len(calls) == 1 else real(t, s, command)
    sim.model.rhs = once
    before, t0 = sim.state.copy(), sim.time
    sim.step(85.0)  # must not raise
    assert calls
    assert np.all(np.isfinite(sim.state))
    if sim.failure is None:  # recovered (e.g. a retried step): it advanced one tick
        assert sim.time == pytest.approx(t0 + sim.period)
    else:
        assert np.array_equal(sim.state, before) and sim.time == t0


def test_a_state_going_non_finite_sets_failure_instead_of_raising():
    sim = _simulator()
    sim.model.rhs = lambda t, s, command: [math.nan] * len(s)
    before, t0, ticks = sim.state.copy(), sim.time, sim.ticks
    sim.step(85.0)
    assert sim.failure is not None and 'not finite' in sim.failure
    assert np.array_equal(sim.state, before)  # the last finite state stays
    assert sim.time == t0 and sim.ticks == ticks
    sim.step(85.0)  # a failed simulator does nothing more
    assert sim.time == t0 and np.array_equal(sim.state, before)


def test_an_arithmetic_error_in_the_right_hand_side_sets_failure():
    sim = _simulator()

    def broken(t, s, command):
        raise ZeroDivisionError('float division by zero')
    sim.model.rhs = broken
    before = sim.state.copy()
    sim.step(85.0)
    assert sim.failure is not None and 'division' in sim.failure
    assert np.array_equal(sim.state, before)


def test_a_failing_plant_ends_the_run_with_status_error(monkeypatch):
    real = PlantModel.rhs

    def late_nan(self, t, s, command):
        return [math.nan] * len(s) if t > 0.5 else real(self, t, s, command)
    monkeypatch.setattr(PlantModel, 'rhs', late_nan)
    scene = load_scene('prototype', ['rate=200', 'duration=2', 'sensors.noise=false'])
    options = {'mode': 'open-loop'} if 'mode' in inspect.signature(run_scene).parameters else {}
    summary, record = run_scene(scene, **options)
    assert summary['status'] == 'error'
    assert 'not finite' in summary['failure']
    assert record.t.size == pytest.approx(0.5 * scene.run.rate, abs=2)  # stopped where it failed
    assert np.all(np.isfinite(record.position)) and np.all(np.isfinite(record.preload))
