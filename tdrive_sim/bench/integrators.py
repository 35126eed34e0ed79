"""`tdrive bench integrators`: error against run time of the plant's integrators (the measuring half).

Two problems from rest over a window (default 10 s): the plant under the open-loop thrust evaluated
at the time itself (integration error alone; reference Radau at rtol 1e-10 over the window, checked
by DOP853 or BDF), and the thrust held over each 1 ms tick as the plant runs (the "held" runs;
reference Radau carried across the ticks at 1e-10, checked by LSODA). Methods: ROS2 at several steps
and Jacobian intervals, `PlantSimulator`, `solve_ivp` over the window and restarted every tick, and
the carried scipy solvers of `tdrive_sim.physics.steppers`. Each run: headline error (the largest
relative L2 of embedment, preload and x on the 1 ms grid), rhs calls, Jacobians, wall and CPU time.

The measured summary is the JSON; `integrators_report` judges its targets (as data) and renders the
markdown and the figure; ``--from FILE`` reports a kept summary again. docs/numerics.md says what the
figures mean and why the targets are these.
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdrive_sim.bench import integrators_report
from tdrive_sim.bench.common import (add_report_arguments, check_out_dir, machine_info, output_options, progress,
                                     read_measured, write_report)
from tdrive_sim.bench.integrators_report import RunRecord
from tdrive_sim.bench.report_common import finite_or_none
from tdrive_sim.cli import UsageError

NAME = 'integrators'
GRID_DT = 1e-3
"""s: the control grid (1 kHz ticks) on which every error is taken."""
DEFAULT_SCENES = ('prototype', 'stiff')
DEFAULT_WINDOW = 10.0
REFERENCE_METHOD, REFERENCE_RTOL = 'Radau', 1e-10
"""The reference's atol is STATE_SCALES x rtol (1e-10 of each state's typical size). Not 1e-12: at rest
the hub's velocity is a difference of ~1 N forces, its rhs noise (~1e-14 m/s^2) lies above what
atol = 1e-15 m/s asks of it, scipy's Radau then cannot converge its Newton iterations and creeps at
3e-8 s steps (a million rhs calls for the first millisecond)."""
REFERENCE_FALLBACK_RTOL = 1e-9
REFERENCE_BUDGET = 600_000
"""rhs calls the reference may take at rtol 1e-10 before it is stopped and redone at REFERENCE_FALLBACK_RTOL:
in the stiff scene's steady sliding the traction sits within ~1e-12 of its clamp at mu F_N, below what
rtol 1e-10 resolves, and scipy's Radau creeps (> 9 min CPU for 10 s; 1e-9 takes seconds)."""
CHECK_RTOL = 1e-10
PROGRESS_S = 15.0
FAST_RUN_S = 3.0
"""Runs shorter than this (wall, first run) are repeated --repeats times, and so are the runs the
targets compare; the median is reported."""

UNGUARDED = 1e300
"""Ros2's guard tolerance that accepts every finite step (math.inf would make 0 x inf = nan)."""


@dataclass(frozen=True)
class Settings:
    ros2_steps_ms: tuple = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
    ros2_intervals: tuple = (1, 5, 20, 100)
    unguarded_steps_ms: tuple = (1.0, 5.0)
    unguarded_interval: int = 20
    simulator_interval: int = 20
    whole_methods: tuple = ('RK45', 'DOP853', 'Radau', 'BDF', 'LSODA')
    whole_rtols: tuple = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
    explicit_rtols: tuple = (1e-3, 1e-4, 1e-6, 1e-8)
    """RK45 and DOP853: fewer tolerances (on these scenes their cost is set by stability, not by rtol)."""
    restarted: tuple = (('LSODA', (1e-3, 1e-4, 1e-6, 1e-8)), ('Radau', (1e-3, 1e-6)))
    explicit_budget: int = 2_000_000
    """rhs calls after which an explicit whole-window run is stopped (its count is then a lower bound)."""
    reference_rtol: float = REFERENCE_RTOL
    reference_fallback_rtol: float = REFERENCE_FALLBACK_RTOL
    reference_budget: int = REFERENCE_BUDGET
    check_rtol: float = CHECK_RTOL
    explicit_check_budget: int = 2_000_000
    """rhs calls DOP853 may take as the reference's check before BDF replaces it."""
    held: tuple = (('ros2', 1, (None,)), ('ros2', 2, (None,)),
                   ('LSODA-carried', 1, (1e-3, 1e-4, 1e-5, 1e-6, 1e-8)), ('BDF-carried', 1, (1e-4, 1e-6)),
                   ('Radau-carried', 1, (1e-4, 1e-6)), ('LSODA', 1, (1e-4,)))
    """The held-thrust runs: (`STEPPERS` name, substeps a tick, rtols; None for ROS2, which has none)."""
    held_reference: tuple = ('Radau-carried', 1e-10)
    held_check: tuple = ('LSODA-carried', 1e-10)


FULL = Settings()
QUICK = Settings(ros2_steps_ms=(1.0, 5.0), ros2_intervals=(20,), unguarded_steps_ms=(1.0,),
                 whole_methods=('RK45', 'LSODA'), whole_rtols=(1e-3, 1e-5), explicit_rtols=(1e-3,),
                 restarted=(('LSODA', (1e-3,)),), explicit_budget=20_000, reference_rtol=1e-8,
                 reference_fallback_rtol=1e-7, reference_budget=300_000, check_rtol=1e-8, explicit_check_budget=200_000,
                 held=(('ros2', 1, (None,)), ('LSODA-carried', 1, (1e-3, 1e-6))),
                 held_reference=('Radau-carried', 1e-8), held_check=('LSODA-carried', 1e-8))
QUICK_WINDOW = 0.6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--scene', action='append', default=None, metavar='SCENE',
                        help='scene file or shipped name (repeatable; default: prototype and stiff)')
    parser.add_argument('--window', type=float, default=None,
                        help=f'seconds of sim time from rest (default {DEFAULT_WINDOW:g}; '
                             f'{QUICK_WINDOW:g} with --quick); a multiple of 1 ms')
    parser.add_argument('--quick', action='store_true',
                        help='tiny settings (a short window, few methods, a looser reference): a smoke test')
    parser.add_argument('--repeats', type=int, default=3,
                        help=f'timing repeats of runs under {FAST_RUN_S:g} s; medians are reported (default 3)')
    parser.add_argument('--no-plot', action='store_true', help='skip the work-precision figure')
    add_report_arguments(parser, NAME, 'integrators.md, integrators.json and integrators.png')


# ---------------------------------------------------------------------------------------------------
# The problem


class BudgetExceeded(Exception):
    pass


class Problem:
    """One scene's ODE, its grid and the counting right-hand side every method calls."""

    def __init__(self, scene, window: float):
        from tdrive_sim.physics.plant import PlantModel
        from tdrive_sim.physics.simulator import STATE_SCALES

        self.scene = scene
        self.window = window
        self.thrust = scene.run.open_loop_thrust
        self.scales = np.asarray(STATE_SCALES, dtype=float)
        self.ticks = int(round(window / GRID_DT))
        self.grid = np.arange(self.ticks + 1) * GRID_DT
        self._model_class = PlantModel

    def model(self):
        return self._model_class(self.scene.plant)

    def initial_state(self) -> np.ndarray:
        return np.array(self.model().initial_state(), dtype=float)

    def counting_rhs(self, model, budget: int | None = None):
        """fun(t, s) for the methods, and the list whose first entry counts its calls."""
        count = [0]
        rhs, thrust = model.rhs, self.thrust

        def fun(t, s):
            count[0] += 1
            if budget is not None and count[0] > budget:
                raise BudgetExceeded(t)
            return rhs(t, s, thrust(t))
        return fun, count

    def observables(self, times: np.ndarray, states: np.ndarray) -> dict:
        """Embedment, preload and axial position at each time (states: n_times x 9)."""
        model = self.model()
        embedment = np.empty(len(times))
        preload = np.empty(len(times))
        for k, (t, s) in enumerate(zip(times, states)):
            o = model.observe(float(t), s)
            embedment[k], preload[k] = o.embedment, o.preload
        return {'embedment': embedment, 'preload': preload, 'x': states[:, 0].copy()}


@dataclass
class Trajectory:
    """States on (a subset of) the grid: grid indices and the states there."""

    index: np.ndarray
    states: np.ndarray


@dataclass
class Run(RunRecord):
    family: str
    method: str
    label: str
    h_ms: float | None = None
    jacobian_interval: int | None = None
    rtol: float | None = None
    status: str = 'ok'
    note: str = ''
    steps: int | None = None
    rhs_calls: int | None = None
    jacobians: int | None = None
    splits: int | None = None
    wall_s: list = field(default_factory=list)
    cpu_s: list = field(default_factory=list)
    error: dict | None = None
    lower_bound: bool = False
    """rhs_calls is a lower bound (the run was stopped at the budget)."""

    def as_dict(self, window: float) -> dict:
        out = {key: getattr(self, key) for key in ('family', 'method', 'label', 'h_ms', 'jacobian_interval', 'rtol',
                                                   'status', 'note', 'steps', 'rhs_calls', 'jacobians', 'splits',
                                                   'lower_bound')}
        out['wall_s'] = finite_or_none(self.wall)
        out['wall_s_runs'] = [round(w, 6) for w in self.wall_s]
        out['cpu_s'] = finite_or_none(self.cpu) if self.cpu_s else None
        out['real_time_factor'] = finite_or_none(window / self.wall) if self.wall_s and self.wall > 0 else None
        out['real_time_factor_cpu'] = finite_or_none(window / self.cpu) if self.cpu_s and self.cpu > 0 else None
        out['error'] = {k: finite_or_none(v) for k, v in self.error.items()} if self.error else None
        return out


def _timed(function):
    wall0, cpu0 = time.perf_counter(), time.process_time()
    result = function()
    return result, time.perf_counter() - wall0, time.process_time() - cpu0


# ---------------------------------------------------------------------------------------------------
# The methods. Each `*_job` returns (run, a function that integrates once and returns the trajectory).


def ros2_job(problem: Problem, h_ms: float, interval: int, guarded: bool = True):
    from tdrive_sim.physics.integrators import Ros2
    from tdrive_sim.physics.plant import THETA

    h = h_ms * 1e-3
    n = int(round(problem.window / h))
    stride = h / GRID_DT
    family = 'ros2' if guarded else 'ros2_unguarded'
    run = Run(family, 'ROS2', f'ROS2 h={h_ms:g} ms J={interval}' + ('' if guarded else ' no guard'),
              h_ms=h_ms, jacobian_interval=interval)
    if abs(n * h - problem.window) > 1e-9 or (stride >= 1 and abs(stride - round(stride)) > 1e-9) or (
            stride < 1 and abs(1 / stride - round(1 / stride)) > 1e-9):
        run.status, run.note = 'skipped', 'the step does not divide the window or the grid'
        return run, None

    def integrate():
        model = problem.model()
        ros2 = Ros2(problem.scales, interval, jacobian_key=lambda: model.jacobian_key,
                    guard_tolerance=0.05 if guarded else UNGUARDED, zero_columns=(THETA,))
        fun, count = problem.counting_rhs(model)
        y = problem.initial_state()
        states = [y]
        with np.errstate(all='ignore'):
            for k in range(n):
                y = ros2.step(fun, k * h, y, h)
                if not np.isfinite(y).all():
                    break
                states.append(y)
        run.steps, run.rhs_calls, run.jacobians, run.splits = n + ros2.splits, count[0], ros2.jacobians, ros2.splits
        states = np.array(states)
        if len(states) < n + 1:
            raise ArithmeticError(f'state not finite at t = {len(states) * h:.4f} s')
        if stride >= 1:
            step = int(round(stride))
            return Trajectory(np.arange(0, problem.ticks + 1, step), states)
        step = int(round(1 / stride))
        return Trajectory(np.arange(problem.ticks + 1), states[::step])
    return run, integrate


def simulator_job(problem: Problem, interval: int):
    from tdrive_sim.physics.simulator import PlantSimulator

    run = Run('simulator', 'ROS2', f'PlantSimulator ros2 1 ms J={interval}', h_ms=GRID_DT * 1e3,
              jacobian_interval=interval, note='thrust held over each tick; observe() every tick')

    def integrate():
        sim = PlantSimulator(problem.scene.plant, period=GRID_DT, integrator='ros2', jacobian_interval=interval)
        states = [sim.state.copy()]
        thrust = problem.thrust
        for _ in range(problem.ticks):
            sim.step(thrust(sim.time))
            if sim.failure:
                raise ArithmeticError(sim.failure)
            sim.observation()
            states.append(sim.state)
        run.steps, run.rhs_calls = problem.ticks + sim.stepper.splits, sim.rhs_calls
        run.jacobians, run.splits = sim.stepper.jacobians, sim.stepper.splits
        if not sim.deployed and states[-1][0] >= problem.scene.plant.travel:
            run.note += '; reached travel'
        return Trajectory(np.arange(problem.ticks + 1), np.array(states))
    return run, integrate


def whole_job(problem: Problem, method: str, rtol: float, budget: int | None, atol_factor: float | None = None):
    from scipy.integrate import solve_ivp

    run = Run('whole', method, f'{method} rtol={rtol:g}', rtol=rtol)
    atol = problem.scales * (rtol if atol_factor is None else atol_factor)

    def integrate():
        model = problem.model()
        fun, count = problem.counting_rhs(model, budget)
        try:
            with np.errstate(all='ignore'):
                result = solve_ivp(fun, (0.0, problem.window), problem.initial_state(), method=method, rtol=rtol,
                                   atol=atol, dense_output=True)
        except BudgetExceeded as stop:
            run.status, run.lower_bound = 'over budget', True
            run.rhs_calls = count[0] - 1
            run.note = f'stopped after {budget} rhs calls at t = {float(stop.args[0]):.4g} s'
            return None
        run.rhs_calls, run.steps, run.jacobians = count[0], len(result.t) - 1, int(result.njev)
        if not result.success:
            raise ArithmeticError(result.message)
        return Trajectory(np.arange(problem.ticks + 1), result.sol(problem.grid).T)
    return run, integrate


def restarted_job(problem: Problem, method: str, rtol: float):
    from scipy.integrate import solve_ivp

    run = Run('restarted', method, f'{method} rtol={rtol:g} every 1 ms', h_ms=GRID_DT * 1e3, rtol=rtol)
    atol = problem.scales * rtol

    def integrate():
        model = problem.model()
        fun, count = problem.counting_rhs(model)
        y = problem.initial_state()
        states = [y]
        steps = jacobians = 0
        with np.errstate(all='ignore'):
            for k in range(problem.ticks):
                result = solve_ivp(fun, (k * GRID_DT, (k + 1) * GRID_DT), y, method=method, rtol=rtol, atol=atol)
                if not result.success:
                    raise ArithmeticError(f'{result.message} at t = {k * GRID_DT:.4f} s')
                y = result.y[:, -1]
                states.append(y)
                steps += len(result.t) - 1
                jacobians += int(result.njev)
        run.rhs_calls, run.steps, run.jacobians = count[0], steps, jacobians
        return Trajectory(np.arange(problem.ticks + 1), np.array(states))
    return run, integrate


def held_states(problem: Problem, integrator: str, rtol: float | None, substeps: int = 1):
    """`PlantSimulator` on `integrator` over the window, the thrust held over each 1 ms tick; the states
    on the grid and the simulator (for its counts)."""
    from tdrive_sim.physics.simulator import PlantSimulator

    options = {} if rtol is None else {'rtol': rtol, 'atol': problem.scales * rtol}
    sim = PlantSimulator(problem.scene.plant, period=GRID_DT, integrator=integrator, substeps=substeps, **options)
    states = [sim.state]
    with np.errstate(all='ignore'):
        for _ in range(problem.ticks):
            sim.step(problem.thrust(sim.time))
            if sim.failure:
                raise ArithmeticError(sim.failure)
            sim.observation()
            states.append(sim.state)
    return np.array(states), sim


def held_job(problem: Problem, integrator: str, substeps: int, rtol: float | None):
    """The plant as a real-time loop runs it: the thrust held over each tick, the stepper carried or not."""
    step = f' h={GRID_DT * 1e3 / substeps:g} ms' if integrator == 'ros2' else f' rtol={rtol:g}'
    run = Run('held', integrator, f'held {integrator}{step}', h_ms=GRID_DT * 1e3 / substeps, rtol=rtol,
              jacobian_interval=20 if integrator == 'ros2' else None)

    def integrate():
        states, sim = held_states(problem, integrator, rtol, substeps)
        run.rhs_calls, run.jacobians, run.splits = sim.rhs_calls, sim.stepper.jacobians, sim.stepper.splits
        run.steps = problem.ticks * substeps + sim.stepper.splits if integrator == 'ros2' else None
        return Trajectory(np.arange(problem.ticks + 1), states)
    return run, integrate


def held_reference(problem: Problem, integrator: str, rtol: float, say) -> dict:
    """The held-thrust problem solved tightly, tick by tick (each tick's end a step's end)."""
    say(f'{problem.scene.name}: held-thrust reference {integrator} rtol {rtol:g}')
    (states, sim), wall, cpu = _timed(lambda: held_states(problem, integrator, rtol))
    out = problem.observables(problem.grid, states)
    out.update(states=states, method=integrator, rtol=rtol, atol=f'STATE_SCALES x {rtol:g}', wall_s=wall, cpu_s=cpu,
               rhs_calls=sim.rhs_calls, jacobians=sim.stepper.jacobians)
    return out


# ---------------------------------------------------------------------------------------------------
# Errors


def relative_l2(values: np.ndarray, reference: np.ndarray) -> float | None:
    """||values - reference|| / ||reference||; None where the reference is zero throughout (no contact
    in the window: the quantity has no relative error)."""
    norm = float(np.linalg.norm(reference))
    difference = float(np.linalg.norm(values - reference))
    if norm > 0.0:
        return difference / norm if math.isfinite(difference) else math.inf
    return None


def compare(problem: Problem, trajectory: Trajectory, reference: dict) -> dict:
    ours = problem.observables(problem.grid[trajectory.index], trajectory.states)
    out = {}
    for name in ('embedment', 'preload', 'x'):
        out[name] = relative_l2(ours[name], reference[name][trajectory.index])
    defined = [out[name] for name in ('embedment', 'preload', 'x') if out[name] is not None]
    out['headline'] = max(defined) if defined else math.inf
    out['final_state'] = float(np.max(np.abs(trajectory.states[-1] - reference['states'][-1]) / problem.scales))
    onset = getattr(problem, 'onset', None)
    if onset is not None:
        # where the error lies: the share of the squared preload error between the wheel meeting the wall and
        # half a second after it starts to move (contact made, break-away: the least smooth stretch)
        times = problem.grid[trajectory.index]
        squared = (ours['preload'] - reference['preload'][trajectory.index]) ** 2
        total = float(np.sum(squared))
        inside = (times >= onset[0]) & (times <= onset[1])
        out['share_at_onset'] = float(np.sum(squared[inside])) / total if total > 0 else None
    return out


# ---------------------------------------------------------------------------------------------------
# One scene


def reference_solution(problem: Problem, method: str, rtol: float, budget: int | None, say) -> dict:
    """A tight whole-window solution on the grid, with its cost; None if over budget."""
    from scipy.integrate import solve_ivp

    model = problem.model()
    fun, count = problem.counting_rhs(model, budget)
    # progress every PROGRESS_S of wall time: the furthest time reached (the first calls probe ahead)
    report = {'last': time.perf_counter(), 'reached': 0.0}

    def reporting(t, s):
        if count[0] > 3:
            report['reached'] = max(report['reached'], t)
        if time.perf_counter() - report['last'] > PROGRESS_S:
            report['last'] = time.perf_counter()
            say(f'{problem.scene.name}: {method} rtol {rtol:g}: t = {report["reached"]:.3f} s of {problem.window:g} s, '
                f'{count[0]} rhs calls')
        return fun(t, s)
    atol = problem.scales * rtol
    started = time.perf_counter()
    try:
        with np.errstate(all='ignore'):
            result, wall, cpu = _timed(lambda: solve_ivp(
                reporting, (0.0, problem.window), problem.initial_state(), method=method, rtol=rtol, atol=atol,
                t_eval=problem.grid))
    except BudgetExceeded:
        problem.stopped = {'wall_s': time.perf_counter() - started, 't_s': report['reached']}
        return None
    if not result.success:
        raise UsageError(f'{problem.scene.name}: the reference ({method} at rtol {rtol:g}) failed: {result.message}')
    states = result.y.T
    out = problem.observables(problem.grid, states)
    out.update(states=states, method=method, rtol=rtol, atol=f'STATE_SCALES x {rtol:g}',
               wall_s=wall, cpu_s=cpu, rhs_calls=count[0], jacobians=int(result.njev), lu=int(result.nlu))
    return out


def transitions(problem: Problem, reference: dict) -> list:
    """The reference's regime changes inside the window (what the window covers)."""
    model = problem.model()
    out, last = [], None
    for t, s in zip(problem.grid, reference['states']):
        regime = model.observe(float(t), s).regime
        if regime != last:
            out.append({'t_s': round(float(t), 3), 'regime': regime.name.lower()})
            last = regime
    return out


def bench_scene(name: str, window: float, settings: Settings, repeats: int, say) -> dict:
    from tdrive_control.parameters import ParameterError
    from tdrive_sim.scene import load_scene

    try:
        scene = load_scene(name)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    problem = Problem(scene, window)

    say(f'{scene.name}: reference {REFERENCE_METHOD} rtol {settings.reference_rtol:g}')
    reference = reference_solution(problem, REFERENCE_METHOD, settings.reference_rtol, settings.reference_budget, say)
    abandoned = None
    if reference is None:
        abandoned = {'rtol': settings.reference_rtol, 'rhs_calls': settings.reference_budget,
                     'wall_s': problem.stopped['wall_s'], 't_s': problem.stopped['t_s']}
        say(f'{scene.name}: {REFERENCE_METHOD} at rtol {settings.reference_rtol:g} stopped after '
            f'{settings.reference_budget} rhs calls at t = {abandoned["t_s"]:.3g} s ({abandoned["wall_s"]:.0f} s): '
            f'reference at rtol {settings.reference_fallback_rtol:g}')
        reference = reference_solution(problem, REFERENCE_METHOD, settings.reference_fallback_rtol, None, say)
    reference['abandoned'] = abandoned
    say(f'{scene.name}: reference took {reference["wall_s"]:.1f} s, {reference["rhs_calls"]} rhs calls')
    check = reference_solution(problem, 'DOP853', settings.check_rtol, settings.explicit_check_budget, say)
    if check is None:
        say(f'{scene.name}: DOP853 over {settings.explicit_check_budget} rhs calls: checking with BDF')
        check = reference_solution(problem, 'BDF', settings.check_rtol, None, say)
    check_difference = compare(problem, Trajectory(np.arange(problem.ticks + 1), check['states']), reference)
    say(f'{scene.name}: check {check["method"]} differs by {check_difference["headline"]:.2e} (headline)')

    spectrum = stiffness(problem, reference)
    regimes = transitions(problem, reference)
    touch = next((tr['t_s'] for tr in regimes if tr['regime'] != 'unloaded'), None)
    moving = next((tr['t_s'] for tr in regimes if touch is not None and tr['t_s'] > touch
                   and tr['regime'] not in ('unloaded', 'static')), None)
    problem.onset = (touch, moving + 0.5) if touch is not None and moving is not None else None
    say(f'{scene.name}: largest |eigenvalue| of the Jacobian along the reference {spectrum["max_abs_lambda"]:.3g} /s '
        f'({spectrum["mode"]} mode, t = {spectrum["at_t_s"]:g} s)')

    jobs = []
    for h_ms in settings.ros2_steps_ms:
        for interval in settings.ros2_intervals:
            jobs.append(ros2_job(problem, h_ms, interval))
    for h_ms in settings.unguarded_steps_ms:
        jobs.append(ros2_job(problem, h_ms, settings.unguarded_interval, guarded=False))
    jobs.append(simulator_job(problem, settings.simulator_interval))
    for method, rtols in settings.restarted:
        for rtol in rtols:
            jobs.append(restarted_job(problem, method, rtol))
    explicit = {'RK45', 'DOP853', 'RK23'}
    whole = [(method, rtol) for method in settings.whole_methods
             for rtol in (settings.explicit_rtols if method in explicit else settings.whole_rtols)]

    runs = []

    def execute(run, integrate, against=reference):
        runs.append(run)
        if integrate is None:
            say(f'{scene.name}: {run.label}: {run.status}')
            return
        try:
            trajectory, wall, cpu = _timed(integrate)
        except ArithmeticError as error:
            run.status, run.note = 'failed', str(error)
            say(f'{scene.name}: {run.label}: failed ({error})')
            return
        run.wall_s.append(wall)
        run.cpu_s.append(cpu)
        if trajectory is None:
            say(f'{scene.name}: {run.label}: {run.status} ({run.note}), {wall:.1f} s')
            return
        run.error = compare(problem, trajectory, against)
        run._integrate = integrate
        say(f'{scene.name}: {run.label}: error {run.headline:.2e}, {wall:.3f} s, {run.rhs_calls} rhs')

    for run, integrate in jobs:
        execute(run, integrate)
    over_budget = set()
    for method, rtol in whole:
        if method in over_budget:
            runs.append(Run('whole', method, f'{method} rtol={rtol:g}', rtol=rtol, status='skipped',
                            note='a looser tolerance was already over the rhs budget'))
            continue
        run, integrate = whole_job(problem, method, rtol, settings.explicit_budget if method in explicit else None)
        execute(run, integrate)
        if run.status == 'over budget':
            over_budget.add(method)

    held = held_reference(problem, *settings.held_reference, say)
    held_check = held_reference(problem, *settings.held_check, say)
    held_difference = compare(problem, Trajectory(np.arange(problem.ticks + 1), held_check['states']), held)
    say(f'{scene.name}: held check {held_check["method"]} differs by {held_difference["headline"]:.2e} (headline)')
    for integrator, substeps, rtols in settings.held:
        for rtol in rtols:
            execute(*held_job(problem, integrator, substeps, rtol), against=held)

    # Timing repeats of the fast runs, interleaved, so that load from elsewhere falls on all alike.
    # Repeated: the fast runs, and whatever the targets compare (every fixed-step and held-thrust run).
    fast = [run for run in runs if run.status == 'ok' and run.wall_s and (
        run.wall_s[0] < FAST_RUN_S or run.family in ('ros2', 'ros2_unguarded', 'simulator', 'held'))]
    if repeats > 1 and fast:
        say(f'{scene.name}: timing repeats of {len(fast)} fast runs')
        for _ in range(repeats - 1):
            for run in fast:
                _, wall, cpu = _timed(run._integrate)
                run.wall_s.append(wall)
                run.cpu_s.append(cpu)
    for run in runs:
        run.__dict__.pop('_integrate', None)

    final = reference['states'][-1]
    notes = []
    if final[0] >= scene.plant.travel:
        notes.append('the window reaches the end of travel: the deployment would complete inside it')
    return {
        'problem': problem,
        'scene': scene.name,
        'window_s': window,
        'reference': {key: reference[key] for key in ('method', 'rtol', 'atol', 'wall_s', 'cpu_s', 'rhs_calls',
                                                      'jacobians', 'lu', 'abandoned')},
        'check': {**{key: check[key] for key in ('method', 'rtol', 'atol', 'wall_s', 'cpu_s', 'rhs_calls')},
                  'difference': check_difference},
        'held_reference': {key: held[key] for key in ('method', 'rtol', 'atol', 'wall_s', 'cpu_s', 'rhs_calls',
                                                      'jacobians')},
        'held_check': {**{key: held_check[key] for key in ('method', 'rtol', 'atol', 'wall_s', 'cpu_s', 'rhs_calls')},
                       'difference': held_difference},
        'transitions': regimes,
        'onset_s': list(problem.onset) if problem.onset else None,
        'stiffness': spectrum,
        'final_reference_state': [float(v) for v in final],
        'notes': notes,
        'runs': runs,
    }


# ---------------------------------------------------------------------------------------------------
# Diagnostics: what limits the fixed-step method, and how stiff the scene is


def stiffness(problem: Problem, reference: dict, samples: int = 20) -> dict:
    """Eigenvalues of the finite-difference Jacobian along the reference: the largest |lambda| (what
    holds an explicit method's step: RK45 is stable for h |lambda| below about 3 on the negative real
    axis) and the state component that dominates its eigenvector."""
    from tdrive_sim.physics.plant import STATE_NAMES

    model = problem.model()
    points = []
    for k in np.linspace(0, problem.ticks, samples + 1).round().astype(int):
        t, y = float(problem.grid[k]), reference['states'][k]
        thrust = problem.thrust(t)
        f0 = np.asarray(model.rhs(t, y, thrust))
        increments = np.sqrt(np.finfo(float).eps) * np.maximum(np.abs(y), problem.scales)
        jac = np.empty((y.size, y.size))
        for j in range(y.size):
            shifted = y.copy()
            shifted[j] += increments[j]
            jac[:, j] = (np.asarray(model.rhs(t, shifted, thrust)) - f0) / increments[j]
        values, vectors = np.linalg.eig(jac)
        i = int(np.argmax(np.abs(values)))
        # the eigenvector in scaled units, so that the dominant component is meaningful
        scaled = np.abs(vectors[:, i]) / problem.scales
        points.append({'t_s': round(t, 3), 'max_abs_lambda': float(abs(values[i])),
                       'lambda': [float(values[i].real), float(values[i].imag)],
                       'mode': STATE_NAMES[int(np.argmax(scaled))]})
    top = max(points, key=lambda point: point['max_abs_lambda'])
    return {'samples': points, 'max_abs_lambda': top['max_abs_lambda'], 'at_t_s': top['t_s'], 'mode': top['mode'],
            'rk45_step_bound_s': 3.3 / top['max_abs_lambda']}


def convergence(result) -> list:
    """Observed order of the ROS2 headline error between successive steps, per Jacobian interval."""
    out = []
    ros2 = [run for run in result['runs'] if run.family == 'ros2' and run.status == 'ok']
    for interval in sorted({run.jacobian_interval for run in ros2}):
        series = sorted((run for run in ros2 if run.jacobian_interval == interval), key=lambda run: run.h_ms)
        for a, b in zip(series, series[1:]):
            if a.headline > 0 and b.headline > 0:
                out.append({'J': interval, 'h_ms': [a.h_ms, b.h_ms],
                            'order': math.log(b.headline / a.headline) / math.log(b.h_ms / a.h_ms)})
    return out


def command_line(args: argparse.Namespace) -> str:
    parts = ['tdrive bench integrators']
    for scene in args.scene or []:
        parts.append(f'--scene {scene}')
    if args.window is not None:
        parts.append(f'--window {args.window:g}')
    if args.quick:
        parts.append('--quick')
    parts.append(f'--repeats {args.repeats}')
    parts += output_options(args)
    if args.no_plot:
        parts.append('--no-plot')
    return ' '.join(parts)


def run(args: argparse.Namespace) -> int:
    if args.from_json is not None:
        return report(read_measured(args.from_json, args.out), args)
    settings = QUICK if args.quick else FULL
    window = args.window if args.window is not None else (QUICK_WINDOW if args.quick else DEFAULT_WINDOW)
    if not (math.isfinite(window) and window > 0.0):
        raise UsageError(f'--window must be a positive number of seconds; got {args.window}')
    if window > 600.0:
        raise UsageError(f'--window must be at most 600 s; got {window:g}')
    if abs(window / GRID_DT - round(window / GRID_DT)) > 1e-6:
        raise UsageError(f'--window must be a multiple of the 1 ms control period; got {window:g}')
    if args.repeats < 1:
        raise UsageError(f'--repeats must be at least 1; got {args.repeats}')
    check_out_dir(args.out)
    scenes = args.scene or list(DEFAULT_SCENES)
    if len(set(scenes)) != len(scenes):
        raise UsageError(f'--scene: each scene once; got {", ".join(scenes)}')

    def say(message):
        progress(NAME, message)

    machine = machine_info()
    results = {}
    for name in scenes:
        result = bench_scene(name, window, settings, args.repeats, say)
        results[result['scene']] = result
    for result in results.values():
        result['check_difference'] = result['check']['difference']
        result['convergence'] = convergence(result)

    summary = {
        'bench': NAME,
        'command': command_line(args),
        'machine': machine,
        'window_s': window,
        'grid_dt_s': GRID_DT,
        'reference_method': REFERENCE_METHOD,
        'reference_rtol': settings.reference_rtol,
        'fast_run_s': FAST_RUN_S,
        'quick': bool(args.quick),
        'scenes': {},
    }
    for name, result in results.items():
        summary['scenes'][name] = {
            'window_s': result['window_s'],
            'reference': result['reference'],
            'check': result['check'],
            'held_reference': result['held_reference'],
            'held_check': result['held_check'],
            'ticks': result['problem'].ticks,
            'plant': {name: getattr(result['problem'].scene.plant, name)
                      for name in ('hub_damping', 'hub_mass', 'travel')},
            'transitions': result['transitions'],
            'onset_s': result['onset_s'],
            'stiffness': result['stiffness'],
            'final_reference_state': result['final_reference_state'],
            'notes': result['notes'],
            'convergence': result['convergence'],
            'runs': [run.as_dict(result['window_s']) for run in result['runs']],
        }
    return report(_clean(summary), args)


def report(summary: dict, args: argparse.Namespace) -> int:
    """Judge a measured summary, write its markdown, JSON and figure, and print the verdicts."""
    summary['targets'] = integrators_report.judge(summary)
    summary['targets_met'] = all(target['passed'] for target in summary['targets'].values())
    figure = None
    if not args.no_plot:
        from tdrive_sim.bench.common import default_out_dir
        directory = Path(args.out) if args.out is not None else default_out_dir()
        directory.mkdir(parents=True, exist_ok=True)
        integrators_report.plot(summary, directory / f'{NAME}.png')
        figure = f'{NAME}.png'
    markdown_path, json_path = write_report(NAME, integrators_report.markdown(summary, figure), summary, args.out,
                                            json_copy=args.json)
    for name, scene in summary['scenes'].items():
        print(f'{name}: reference {scene["reference"]["method"]} {scene["reference"]["wall_s"]:.1f} s; check '
              f'{scene["check"]["method"]} differs by {scene["check"]["difference"]["headline"]:.1e}')
        for run in scene['runs']:
            if run['status'] == 'ok' and (run['family'] in ('ros2', 'simulator', 'held') or (
                    run['family'] == 'restarted' and run['method'] == 'LSODA')):
                print(f'  {run["label"]:34} error {run["error"]["headline"]:.2e}  '
                      f'{run["real_time_factor"]:8.1f}x real time  {run["rhs_calls"]:9d} rhs')
    for key, target in summary['targets'].items():
        print(f'{key}: {target["text"]}')
    print(f'report: {markdown_path}, {json_path}' + (f', {Path(markdown_path).parent / figure}' if figure else ''))
    return 0


def _clean(value):
    """JSON-safe: numpy scalars to floats, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return finite_or_none(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
