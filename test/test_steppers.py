"""The integrator registry (`tdrive_sim.physics.steppers.STEPPERS`): every stepper holds the input over
its tick exactly, the carried solvers keep their history across the ticks, and the plant runs on each."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tdrive_sim.physics.simulator import INTEGRATORS, STATE_SCALES, PlantSimulator
from tdrive_sim.physics.steppers import STEPPERS, StepperOptions
from tdrive_sim.scene import load_scene

TICK = 1e-3
CARRIED = [name for name in STEPPERS if name.endswith('-carried')]


def held_input(k: int) -> float:
    """A held input that jumps at every tick, as a controller's thrust does."""
    return math.sin(0.7 * k) + 2.0 * (k % 3)


def test_the_registry_is_what_a_scene_may_name():
    assert INTEGRATORS == tuple(STEPPERS)
    assert {'ros2', 'LSODA', 'LSODA-carried', 'BDF-carried', 'Radau-carried'} <= set(STEPPERS)


@pytest.mark.parametrize('name', list(STEPPERS))
def test_a_held_input_that_jumps_every_tick_is_integrated_exactly(name):
    """The ODE y' = (u_k - y) / tau with u held over tick k: the exact solution relaxes towards each u_k in turn.
    A solver that stepped past a tick's end with the old input (scipy's default output mode) would
    be off by the jumps times the overshoot; every rhs call must lie inside its tick."""
    tau = 0.01
    # ROS2 is exact for its own stability function R(z) (gamma^2 - 2 gamma + 1/2 = 0 drops the z^2 term);
    # the scipy solvers at their tolerance for the exponential
    gamma, z = 1.0 + 1.0 / math.sqrt(2.0), -TICK / tau
    decay = (1.0 + (1.0 - 2.0 * gamma) * z) / (1.0 - gamma * z) ** 2 if name == 'ros2' else math.exp(z)
    stepper = STEPPERS[name](StepperOptions([1.0], rtol=1e-9, atol=1e-12))
    y, exact, outside = [0.0], 0.0, []
    for k in range(60):
        u, start = held_input(k), k * TICK

        def fun(t, s, u=u, start=start):
            if not start - 1e-12 <= t <= start + TICK + 1e-12:
                outside.append(t)
            return [(u - s[0]) / tau]
        y = stepper.advance(fun, start, y, TICK)
        exact = u + (exact - u) * decay
        # ROS2 to its difference Jacobian's rounding, the scipy solvers to their tolerance
        assert y[0] == pytest.approx(exact, abs=1e-9 if name == 'ros2' else 1e-6), (name, k)
    assert not outside, f'{name} evaluated outside the tick: {outside[:3]}'


@pytest.mark.parametrize('name', CARRIED)
def test_a_carried_solver_keeps_its_history_across_the_ticks(name):
    """On a smooth input the carried solver takes fewer rhs calls than the same method restarted
    (LSODA 855 against 1394 in 200 ticks: each tick's end is a step's end, so its steps stay short;
    Radau 1609 against 2007 with its derivative evaluated again each tick), and BDF and Radau keep
    their Jacobian (1 against one a tick)."""
    counts, jacobians = {}, {}
    for stepper_name in (name, name.replace('-carried', '')):
        stepper = STEPPERS[stepper_name](StepperOptions([1.0], rtol=1e-6, atol=1e-9))
        y = [1.0]
        for k in range(200):
            y = stepper.advance(lambda t, s: [-s[0] + math.cos(t)], k * TICK, y, TICK)
        counts[stepper_name], jacobians[stepper_name] = stepper.rhs_calls, stepper.jacobians
    restarted = name.replace('-carried', '')
    assert counts[name] * 1.2 < counts[restarted], counts
    if restarted != 'LSODA':  # LSODA stays with Adams on this non-stiff problem: no Jacobian either way
        assert jacobians[name] <= 2 and jacobians[restarted] == 200, jacobians


@pytest.mark.parametrize('name', CARRIED)
def test_the_plant_runs_on_a_carried_solver_and_agrees_with_ros2(name):
    """200 ms of the prototype's break-away under its open-loop thrust: the same state to the methods' errors."""
    scene = load_scene('prototype')
    states = {}
    for integrator in ('ros2', name):
        sim = PlantSimulator(scene.plant, period=TICK, integrator=integrator, rtol=1e-6)
        for _ in range(1200):
            sim.step(scene.run.open_loop_thrust(sim.time))
        assert sim.failure is None
        states[integrator] = sim.state
    assert sim.stepper.rhs_calls > 0
    scaled = np.abs(states[name] - states['ros2']) / np.asarray(STATE_SCALES)
    assert scaled.max() < 1e-2, scaled
