"""`tdrive bench integrators`: error against run time of the plant's integrators.

The ODE is the plant alone (`PlantModel.rhs`) under the scene's open-loop thrust, evaluated at the
time itself (``fun(t, s) = model.rhs(t, s, scene.run.open_loop_thrust(t))``: piecewise linear and
continuous, so every method integrates the same smooth-in-time problem and the figures are
integration error only, not the zero-order hold of a control loop). The window (default the first
10 s) starts from rest and covers the break-away, rolling and, on the prototype, the first step
transition; it ends before the deployment completes (the drive switching off at `travel` is a
discontinuity; the bench's ODE never switches it, and the report says if the window reaches it).

- Reference: `solve_ivp` Radau over the whole window at rtol 1e-10, atol = STATE_SCALES x 1e-10,
  evaluated on the control grid (1 ms ticks) by its dense output; checked by a second method
  (DOP853 on a scene whose explicit cost is bearable, BDF otherwise; both at 1e-10). The table gives
  their difference, which has to lie far below the errors it judges.
- Methods: the project's fixed-step ROS2 (`Ros2`, as `PlantSimulator` builds it) at several steps and
  Jacobian intervals, also without its step guard; `PlantSimulator` itself at the control period (as
  the plant node runs it: thrust held over each tick, observation every tick); `solve_ivp` RK45,
  DOP853, Radau, BDF and LSODA over the whole window at rtol 1e-3 ... 1e-8 (atol = STATE_SCALES x
  rtol); and LSODA and Radau restarted every control tick, as a real-time plant built on scipy would
  run (`PlantSimulator(integrator='LSODA')` makes the same calls).
- Error: relative L2 over the common grid of embedment and preload (`model.observe`) and of the
  axial position (state 0), ``||a - a_ref|| / ||a_ref||``; the headline error is the largest of the
  three. Also the final state's error, max_i |s_i - s_ref,i| / STATE_SCALES_i.
- Cost: steps, rhs evaluations (every call, finite-difference Jacobians included), Jacobian
  evaluations, wall time (median of --repeats runs for runs under FAST_RUN_S, interleaved at the end
  so that load from elsewhere falls on all alike) and CPU time, real-time factor = window / wall.
  Explicit methods on a stiff scene stop at an rhs budget: their count is then a lower bound.

Targets (judged in the report, PASS or FAIL with the margin):
1. prototype: headline error <= 1e-3 at >= 50x real time with the fixed-step method;
2. the fixed-step method >= 5x faster than LSODA restarted every control tick at equal or better error;
3. stiff: the fixed-step method stable at the control period (1 ms), and RK45 needing > 20x its rhs
   evaluations (at the tolerance giving comparable error, or at its loosest tolerance).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdrive_sim.bench.common import check_out_dir, machine_info, output_options, progress, write_report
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

ERROR_TARGET = 1e-3
REAL_TIME_TARGET = 50.0
SPEEDUP_TARGET = 5.0
RK45_RHS_RATIO_TARGET = 20.0
UNGUARDED = 1e300
"""Ros2's guard tolerance that accepts every finite step (math.inf would make 0 x inf = nan)."""
STABLE_ERROR = 0.1
"""A run whose headline error exceeds this is counted as not stable (or not meaningful)."""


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


FULL = Settings()
QUICK = Settings(ros2_steps_ms=(1.0, 5.0), ros2_intervals=(20,), unguarded_steps_ms=(1.0,),
                 whole_methods=('RK45', 'LSODA'), whole_rtols=(1e-3, 1e-5), explicit_rtols=(1e-3,),
                 restarted=(('LSODA', (1e-3,)),), explicit_budget=20_000, reference_rtol=1e-8,
                 reference_fallback_rtol=1e-7, reference_budget=300_000, check_rtol=1e-8, explicit_check_budget=200_000)
QUICK_WINDOW = 0.6

FAMILIES = {
    # family -> (label in the table and the plot, plot style)
    'ros2': 'ROS2 fixed step',
    'ros2_unguarded': 'ROS2 fixed step, no guard',
    'simulator': 'PlantSimulator (ROS2, held thrust)',
    'whole': 'solve_ivp, whole window',
    'restarted': 'solve_ivp restarted every tick',
}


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
    parser.add_argument('--out', type=Path, default=None,
                        help='directory of integrators.md/.json/.png (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary to FILE')
    parser.add_argument('--no-plot', action='store_true', help='skip the work-precision figure')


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
class Run:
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

    @property
    def wall(self) -> float:
        return statistics.median(self.wall_s) if self.wall_s else math.nan

    @property
    def cpu(self) -> float:
        return statistics.median(self.cpu_s) if self.cpu_s else math.nan

    @property
    def headline(self) -> float:
        return self.error['headline'] if self.error else math.inf

    def as_dict(self, window: float) -> dict:
        out = {key: getattr(self, key) for key in ('family', 'method', 'label', 'h_ms', 'jacobian_interval', 'rtol',
                                                   'status', 'note', 'steps', 'rhs_calls', 'jacobians', 'splits',
                                                   'lower_bound')}
        out['wall_s'] = _finite(self.wall)
        out['wall_s_runs'] = [round(w, 6) for w in self.wall_s]
        out['cpu_s'] = _finite(statistics.median(self.cpu_s)) if self.cpu_s else None
        out['real_time_factor'] = _finite(window / self.wall) if self.wall_s and self.wall > 0 else None
        out['real_time_factor_cpu'] = _finite(window / self.cpu) if self.cpu_s and self.cpu > 0 else None
        out['error'] = {k: _finite(v) for k, v in self.error.items()} if self.error else None
        return out


def _finite(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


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

    def execute(run, integrate):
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
        run.error = compare(problem, trajectory, reference)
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

    # Timing repeats of the fast runs, interleaved, so that load from elsewhere falls on all alike.
    # Repeated: the fast runs, and whatever the targets compare (every fixed-step run, LSODA every tick).
    fast = [run for run in runs if run.status == 'ok' and run.wall_s and (
        run.wall_s[0] < FAST_RUN_S or run.family in ('ros2', 'ros2_unguarded', 'simulator')
        or (run.family == 'restarted' and run.method == 'LSODA'))]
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
        'transitions': regimes,
        'onset_s': list(problem.onset) if problem.onset else None,
        'stiffness': spectrum,
        'final_reference_state': [float(v) for v in final],
        'notes': notes,
        'runs': runs,
    }


# ---------------------------------------------------------------------------------------------------
# Targets


def _ros2_runs(result, family='ros2'):
    return [run for run in result['runs'] if run.family == family and run.status == 'ok']


def _seconds(run, clock: str) -> float:
    return run.wall if clock == 'wall' else run.cpu


def target_real_time(result, clock: str = 'wall') -> dict:
    """Target 1 on `clock` ('wall' or 'cpu' medians)."""
    window = result['window_s']
    ros2 = _ros2_runs(result)
    meeting = [run for run in ros2
               if run.headline <= ERROR_TARGET and window / _seconds(run, clock) >= REAL_TIME_TARGET]
    accurate = [run for run in ros2 if run.headline <= ERROR_TARGET]
    fastest_accurate = max(accurate, key=lambda run: window / _seconds(run, clock), default=None)
    fast = [run for run in ros2 if window / _seconds(run, clock) >= REAL_TIME_TARGET]
    most_accurate_fast = min(fast, key=lambda run: run.headline, default=None)
    out = {'scene': result['scene'], 'clock': clock, 'error_target': ERROR_TARGET, 'real_time_target': REAL_TIME_TARGET,
           'passed': bool(meeting)}
    if meeting:
        best = max(meeting, key=lambda run: window / _seconds(run, clock))
        out.update(run=best.label, error=best.headline, real_time_factor=window / _seconds(best, clock))
        out['text'] = (f'PASS: {best.label} reaches error {best.headline:.2e} at '
                       f'{window / _seconds(best, clock):.0f}x real time '
                       f'(targets <= {ERROR_TARGET:g} at >= {REAL_TIME_TARGET:g}x)')
    else:
        parts = []
        if fastest_accurate is not None:
            parts.append(f'the fastest run within {ERROR_TARGET:g} is {fastest_accurate.label} at '
                         f'{window / _seconds(fastest_accurate, clock):.0f}x real time '
                         f'({REAL_TIME_TARGET / (window / _seconds(fastest_accurate, clock)):.2f}x short)')
        if most_accurate_fast is not None:
            parts.append(f'the most accurate run at >= {REAL_TIME_TARGET:g}x is {most_accurate_fast.label} with '
                         f'error {most_accurate_fast.headline:.2e} ({most_accurate_fast.headline / ERROR_TARGET:.1f}x '
                         f'the target)')
        if not parts and ros2:
            best = min(ros2, key=lambda run: run.headline)
            quick = max(ros2, key=lambda run: window / _seconds(run, clock))
            parts.append(f'no ROS2 run is within {ERROR_TARGET:g} or at >= {REAL_TIME_TARGET:g}x: the most accurate, '
                         f'{best.label}, has error {best.headline:.2e}; the fastest, {quick.label}, runs at '
                         f'{window / _seconds(quick, clock):.0f}x real time')
        out['text'] = 'FAIL: ' + ('; '.join(parts) if parts else 'no ROS2 run finished')
    return out


def target_speedup(result, clock: str = 'wall') -> dict:
    """ROS2 against LSODA restarted every tick, at each LSODA tolerance: the fastest ROS2 run with an
    error at most LSODA's, and the ratio of their times on `clock`."""
    ros2 = _ros2_runs(result)
    pairs = []
    for lsoda in result['runs']:
        if lsoda.family != 'restarted' or lsoda.method != 'LSODA' or lsoda.status != 'ok':
            continue
        matching = [run for run in ros2 if run.headline <= lsoda.headline]
        best = min(matching, key=lambda run: _seconds(run, clock), default=None)
        pairs.append({'lsoda': lsoda.label, 'lsoda_error': lsoda.headline, 'lsoda_s': _seconds(lsoda, clock),
                      'ros2': best.label if best else None, 'ros2_error': best.headline if best else None,
                      'ros2_s': _seconds(best, clock) if best else None,
                      'speedup': _seconds(lsoda, clock) / _seconds(best, clock) if best else None})
    comparable = [pair for pair in pairs if pair['speedup'] is not None]
    out = {'scene': result['scene'], 'clock': clock, 'speedup_target': SPEEDUP_TARGET, 'pairs': pairs,
           'passed': bool(comparable) and all(pair['speedup'] >= SPEEDUP_TARGET for pair in comparable)}
    if not comparable:
        out['text'] = 'FAIL: no ROS2 run is as accurate as any LSODA-every-tick run'
        return out
    worst = min(comparable, key=lambda pair: pair['speedup'])
    unmatched = [pair['lsoda'] for pair in pairs if pair['speedup'] is None]
    text = (f'{"PASS" if out["passed"] else "FAIL"}: at every LSODA tolerance a ROS2 run at equal or better error '
            f'is {worst["speedup"]:.0f}x faster or more (least: {worst["ros2"]} against {worst["lsoda"]}, '
            f'{worst["ros2_s"]:.3g} s against {worst["lsoda_s"]:.3g} s; target >= {SPEEDUP_TARGET:g}x)')
    if unmatched:
        text += f'; no ROS2 run is as accurate as {", ".join(unmatched)}'
    out['text'] = text
    return out


def target_stiff(result) -> dict:
    ros2 = [run for run in result['runs'] if run.family in ('ros2', 'ros2_unguarded') and run.h_ms == 1.0]
    stable = [run for run in ros2 if run.status == 'ok' and run.headline <= STABLE_ERROR]
    guarded = [run for run in stable if run.family == 'ros2']
    out = {'scene': result['scene'], 'stable_error': STABLE_ERROR, 'rhs_ratio_target': RK45_RHS_RATIO_TARGET,
           'ros2_at_1ms': [{'run': run.label, 'status': run.status, 'error': _finite(run.headline),
                            'rhs_calls': run.rhs_calls, 'splits': run.splits} for run in ros2]}
    default = next((run for run in guarded if run.jacobian_interval == 20), guarded[0] if guarded else None)
    if default is None:
        out['passed'], out['text'] = False, 'FAIL: ROS2 at 1 ms did not run stably'
        return out
    rk45 = [run for run in result['runs'] if run.family == 'whole' and run.method == 'RK45'
            and run.status in ('ok', 'over budget')]
    comparable = [run for run in rk45 if run.status == 'ok' and run.headline <= default.headline]
    if comparable:
        chosen = min(comparable, key=lambda run: run.rhs_calls)
        how = f'at {chosen.label}, the cheapest RK45 run with error <= ROS2\'s ({chosen.headline:.2e})'
    elif rk45:
        chosen = max(rk45, key=lambda run: run.rtol)
        how = f'at its loosest tolerance ({chosen.label}{", stopped at the budget" if chosen.lower_bound else ""})'
    else:
        out['passed'], out['text'] = False, 'FAIL: no RK45 run to compare with'
        return out
    ratio = chosen.rhs_calls / default.rhs_calls
    out.update(ros2=default.label, ros2_error=default.headline, ros2_rhs_calls=default.rhs_calls,
               ros2_splits=default.splits, rk45=chosen.label, rk45_rhs_calls=chosen.rhs_calls,
               rk45_lower_bound=chosen.lower_bound, rhs_ratio=ratio,
               passed=ratio > RK45_RHS_RATIO_TARGET)
    bound = '>= ' if chosen.lower_bound else ''
    out['text'] = (f'{"PASS" if out["passed"] else "FAIL"}: {default.label} is stable (error {default.headline:.2e}, '
                   f'{default.splits} guard splits) with {default.rhs_calls} rhs calls; RK45 needs {bound}'
                   f'{chosen.rhs_calls} {how}: {bound}{ratio:.0f}x (target > {RK45_RHS_RATIO_TARGET:g}x)')
    unguarded = [run for run in ros2 if run.family == 'ros2_unguarded']
    if unguarded:
        run = unguarded[0]
        out['text'] += (f'; without the guard: {run.status}, error {run.headline:.2e}'
                        if run.status == 'ok' else f'; without the guard: {run.status}')
    return out


def _with_cpu(on_wall: dict, on_cpu: dict) -> dict:
    """The wall-time verdict, with the CPU-time one beside it (a loaded shared machine stretches wall
    times unevenly; CPU time is the steadier measure of the work)."""
    on_wall['on_cpu_time'] = on_cpu
    on_wall['text'] += f' [on CPU time: {on_cpu["text"].split(":")[0]}' + (
        f', {on_cpu["text"].split(": ", 1)[1]}]' if on_cpu['passed'] != on_wall['passed'] else ']')
    return on_wall


def evaluate_targets(results: dict) -> dict:
    targets = {}
    if 'prototype' in results:
        targets['1_prototype_real_time'] = _with_cpu(target_real_time(results['prototype']),
                                                     target_real_time(results['prototype'], 'cpu'))
    for name, result in results.items():
        targets[f'2_speedup_vs_lsoda_every_tick_{name}'] = _with_cpu(target_speedup(result),
                                                                     target_speedup(result, 'cpu'))
    if 'stiff' in results:
        targets['3_stiff_stable_and_rk45_cost'] = target_stiff(results['stiff'])
    return targets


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
    ros2 = _ros2_runs(result)
    for interval in sorted({run.jacobian_interval for run in ros2}):
        series = sorted((run for run in ros2 if run.jacobian_interval == interval), key=lambda run: run.h_ms)
        for a, b in zip(series, series[1:]):
            if a.headline > 0 and b.headline > 0:
                out.append({'J': interval, 'h_ms': [a.h_ms, b.h_ms],
                            'order': math.log(b.headline / a.headline) / math.log(b.h_ms / a.h_ms)})
    return out


# ---------------------------------------------------------------------------------------------------
# Report


def _fmt(value, spec='.2e', none='-'):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return none
    return format(value, spec)


def table(result: dict) -> str:
    window = result['window_s']
    lines = ['| family | run | status | headline error | embedment | preload | x | final state | steps | rhs calls '
             '| Jacobians | splits | wall s | x real time | CPU s |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for run in result['runs']:
        error = run.error or {}
        rhs = _fmt(run.rhs_calls, 'd') if run.rhs_calls is not None else '-'
        if run.lower_bound:
            rhs = '> ' + rhs
        wall = run.wall
        rtf = window / wall if run.wall_s and wall > 0 else None
        status = run.status if not run.note or run.status == 'ok' else f'{run.status}: {run.note}'
        lines.append(f'| {FAMILIES[run.family]} | {run.label} | {status} | {_fmt(error.get("headline"))} | '
                     f'{_fmt(error.get("embedment"))} | {_fmt(error.get("preload"))} | {_fmt(error.get("x"))} | '
                     f'{_fmt(error.get("final_state"))} | {_fmt(run.steps, "d")} | {rhs} | '
                     f'{_fmt(run.jacobians, "d")} | {_fmt(run.splits, "d")} | '
                     f'{_fmt(wall if run.wall_s else None, ".3g")} | '
                     f'{_fmt(rtf, ".1f")} | {_fmt(run.cpu if run.cpu_s else None, ".3g")} |')
    return '\n'.join(lines)


def reading(summary: dict, results: dict) -> list[str]:
    """What the numbers say, in sentences computed from them (the report's "Reading" section)."""
    lines = ['## Reading the results', '']
    for name, result in results.items():
        window = result['window_s']
        runs = [run for run in result['runs'] if run.status == 'ok' and run.error]
        by_label = {run.label: run for run in runs}
        ros2_1ms = by_label.get('ROS2 h=1 ms J=20')
        simulator = next((run for run in runs if run.family == 'simulator'), None)
        items = []
        if ros2_1ms is not None:
            text = (f'At the control period (1 ms) ROS2 runs at {window / ros2_1ms.wall:.0f}x real time '
                    f'({window / ros2_1ms.cpu:.0f}x on CPU time) with error {ros2_1ms.headline:.1e}, '
                    f'{ros2_1ms.rhs_calls / max(ros2_1ms.steps, 1):.2f} rhs calls a step (2 a step and 8 per '
                    'Jacobian).')
            if simulator is not None:
                text += (f' The plant node\'s loop (`PlantSimulator`, thrust held over each tick, an observation every '
                         f'tick) has error {simulator.headline:.1e} on the same step'
                         + (': the zero-order hold of the thrust (half a tick behind its ramp), not the integrator, '
                            'sets the loop\'s accuracy at this period.' if simulator.headline > 2 * ros2_1ms.headline
                            else ': the hold of the thrust adds little at this period.'))
            onset = result['onset_s']
            shares = [(run.label, run.error.get('share_at_onset')) for run in (ros2_1ms, simulator) if run is not None]
            if onset and all(share is not None for _, share in shares):
                text += (' The error lies where the motion is least smooth: '
                         + ', '.join(f'{share:.1%} of {label}\'s squared preload error' for label, share in shares)
                         + f' falls between the wheel meeting the wall ({onset[0]:g} s) and half a second after it '
                         f'starts to move ({onset[1]:g} s); this is also why ROS2\'s observed order (above) is '
                         'irregular rather than 2.')
            items.append(text)
        fast = [run for run in runs if run.family == 'ros2' and run.headline <= ERROR_TARGET]
        if fast:
            best = max(fast, key=lambda run: window / run.wall)
            text = (f'The fastest ROS2 run within error {ERROR_TARGET:g} is {best.label}: '
                    f'{window / best.wall:.0f}x real time.')
            if best.h_ms > GRID_DT * 1e3:
                text += (' A step longer than the control period serves an offline run (sweeps, tests); a 1 kHz loop '
                         'has to produce a state every tick.')
            items.append(text)
        whole = [run for run in runs if run.family == 'whole']
        if whole and fast:
            cheapest = min((run for run in whole if run.headline <= ERROR_TARGET), key=lambda run: run.wall,
                           default=None)
            fastest_ros2 = min(fast, key=lambda run: run.wall)
            if cheapest is not None and cheapest.wall < fastest_ros2.wall:
                items.append(f'Over the whole window at once, adaptive implicit methods reach error {ERROR_TARGET:g} '
                             f'more cheaply than any fixed-step run ({cheapest.label}: error '
                             f'{cheapest.headline:.1e} in {cheapest.wall:.2g} s, {cheapest.rhs_calls} rhs calls, '
                             f'against {fastest_ros2.label}\'s '
                             f'{fastest_ros2.wall:.2g} s): they take long steps through the smooth rolling. A '
                             'real-time plant cannot: its thrust command changes every tick, so scipy\'s solvers '
                             'would restart every tick (the "restarted every tick" rows), and their start-up cost '
                             'is paid a thousand times a second.')
        rk45 = [run for run in result['runs'] if run.family == 'whole' and run.method == 'RK45' and run.rhs_calls
                and run.status == 'ok']
        stiff = result['stiffness']
        if rk45:
            counts = [run.rhs_calls for run in rk45]
            plant = result['problem'].scene.plant
            rate = plant.hub_damping / plant.hub_mass
            span = (f'{min(counts) / window:.3g} to {max(counts) / window:.3g} rhs calls per simulated second from '
                    f'rtol {max(run.rtol for run in rk45):g} to {min(run.rtol for run in rk45):g}: its cost is set by '
                    'stability, not by the tolerance' if len(rk45) > 1 else
                    f'{counts[0] / window:.3g} rhs calls per simulated second at rtol {rk45[0].rtol:g}')
            items.append(f'RK45 needs {span}. The largest |eigenvalue| along the '
                         f'reference is {stiff["max_abs_lambda"]:.3g} /s, in the {stiff["mode"]} state: the hub\'s '
                         f'radial motion, whose rate is set by the hub damping over the hub mass '
                         f'({plant.hub_damping:g} N s/m / {plant.hub_mass:g} kg = {rate:.3g} /s) with the contact\'s '
                         'stiffness and damping on top.')
        if items:
            lines.append(f'**{name}**')
            lines.append('')
            lines += [f'- {item}' for item in items]
            lines.append('')
    if 'prototype' in results and 'stiff' in results:
        proto, stiff = results['prototype']['stiffness'], results['stiff']['stiffness']
        if stiff['max_abs_lambda'] < 1.5 * proto['max_abs_lambda']:
            text = (f'The stiff scene is not stiffer for an explicit method than the prototype: its largest '
                    f'|eigenvalue| is {stiff["max_abs_lambda"]:.3g} /s against the prototype\'s '
                    f'{proto["max_abs_lambda"]:.3g} /s. Its rubber is 100 times stiffer, but its relaxation time (and '
                    'so the contact\'s Kelvin-Voigt damping time) 100 times shorter, so the contact\'s damped mode '
                    'does not outrun the hub\'s own.')
        else:
            text = (f'The stiff scene\'s largest |eigenvalue| is {stiff["max_abs_lambda"]:.3g} /s, '
                    f'{stiff["max_abs_lambda"] / proto["max_abs_lambda"]:.1f} times the prototype\'s.')
        final_x = results['stiff']['final_reference_state'][0]
        if final_x < 0.0:
            text += (' Under the open-loop thrust its carriage never leaves the stowed stop (x stays '
                     f'{final_x * 1e6:.1f} um): the wheel slides in place, a steady state after the first seconds.')
        text += (' The RK45-to-ROS2 ratio of target 3 is therefore about (RK45 rhs per simulated second) / (ROS2\'s '
                 '~2.4 rhs per 1 ms step): set by the physics\' structure (the stiffest mode), not by the speed of '
                 'either code.')
        lines += [text, '']
    return lines


def markdown(summary: dict, results: dict, figure: str | None) -> str:
    machine = summary['machine']
    lines = [
        '# Benchmark: the plant\'s integrators, error against run time',
        '',
        f'Command: `{summary["command"]}`',
        '',
        'The plant alone (`PlantModel.rhs`) under the scene\'s open-loop thrust evaluated at the time itself, from '
        f'rest over the first {summary["window_s"]:g} s. Every error is taken on the control grid (1 ms ticks) '
        f'against a `solve_ivp` {REFERENCE_METHOD} solution at rtol {summary["reference_rtol"]:g} (or looser where '
        'a scene says so): relative L2 over time of embedment, preload and axial position x; the headline error is '
        'the largest of the three; "final state" is max_i |s_i - s_ref,i| / STATE_SCALES_i at the window\'s end. '
        'rhs calls count every call, finite-difference Jacobians included. Wall (and CPU) times are medians of '
        f'--repeats interleaved runs for the runs under {FAST_RUN_S:g} s and for every run a target compares, '
        'single runs otherwise; ratios within this run are what to read, not the '
        'absolute times (a shared machine, see below). "x real time" = window / wall.',
        '',
        'Methods: `ROS2 fixed step` is `Ros2` as `PlantSimulator` builds it (step guard on, lagged finite-difference '
        'Jacobian refreshed every J steps or when `jacobian_key` changes), on the same ODE as the reference; '
        '"no guard" turns its step guard off. `PlantSimulator` is the plant node\'s loop at the control period: '
        'thrust held over each tick (zero-order hold, so its error includes the hold\'s, not integration alone) '
        'and an observation every tick. `solve_ivp, whole window` runs over the window at once with atol = '
        'STATE_SCALES x rtol; explicit methods stop at an rhs budget (their count is then a lower bound, marked >). '
        '`solve_ivp restarted every tick` restarts at each 1 ms tick, as a real-time plant on scipy would '
        '(`PlantSimulator(integrator=\'LSODA\')` makes the same calls).',
        '',
        '## Targets',
        '',
    ]
    for key, target in summary['targets'].items():
        lines.append(f'- **{key}**: {target["text"]}')
    lines.append('')
    for name, result in results.items():
        s = summary['scenes'][name]
        ref, check = s['reference'], s['check']
        diff = check['difference']
        smallest = min((r['error']['headline'] for r in s['runs'] if r['error'] and r['error']['headline'] is not None),
                       default=None)
        lines += [
            f'## Scene `{name}`',
            '',
            f'Window 0 - {result["window_s"]:g} s; the reference\'s regimes: '
            + ', '.join(f'{tr["regime"]} from {tr["t_s"]:g} s' for tr in s['transitions']) + '.',
            '',
            f'Reference: {ref["method"]} rtol {ref["rtol"]:g}, atol {ref["atol"]}: {ref["wall_s"]:.1f} s wall, '
            f'{ref["rhs_calls"]} rhs calls, {ref["jacobians"]} Jacobians. Check: {check["method"]} rtol '
            f'{check["rtol"]:g} ({check["wall_s"]:.1f} s, {check["rhs_calls"]} rhs calls) differs from it by '
            f'{_fmt(diff["headline"], ".1e")} '
            f'(embedment {_fmt(diff["embedment"], ".1e")}, preload {_fmt(diff["preload"], ".1e")}, '
            f'x {_fmt(diff["x"], ".1e")}; final state {_fmt(diff["final_state"], ".1e")}); the smallest headline '
            f'error below is {_fmt(smallest, ".1e")}.',
            '',
        ]
        if ref.get('abandoned'):
            gone = ref['abandoned']
            lines += [f'{ref["method"]} at rtol {gone["rtol"]:g} was stopped after {gone["rhs_calls"]} rhs calls at '
                      f't = {gone["t_s"]:.3g} s ({gone["wall_s"]:.0f} s wall): in steady sliding the traction sits '
                      f'within ~1e-12 of its clamp at mu F_N, below what that tolerance resolves, and scipy\'s Radau '
                      f'creeps; the reference is {ref["method"]} at rtol {ref["rtol"]:g}, and the check above says '
                      'how far that is from the truth.', '']
        stiff = s['stiffness']
        lines += [f'Stiffness: the largest |eigenvalue| of the Jacobian along the reference is '
                  f'{stiff["max_abs_lambda"]:.3g} /s (mostly the {stiff["mode"]} state, at t = {stiff["at_t_s"]:g} s): '
                  f'an explicit method such as RK45 is held to steps of about 3.3 / |lambda| = '
                  f'{stiff["rk45_step_bound_s"] * 1e3:.3g} ms by stability, whatever its tolerance.', '']
        for note in s['notes']:
            lines += [f'Note: {note}.', '']
        lines += [table(result), '']
        if s['convergence']:
            lines += ['Observed order of ROS2\'s headline error between successive steps: '
                      + ', '.join(f'J={c["J"]} {c["h_ms"][0]:g}->{c["h_ms"][1]:g} ms: {c["order"]:.2f}'
                                  for c in s['convergence']) + '.', '']
    lines += reading(summary, results)
    if figure:
        lines += ['## Work-precision', '', f'![error against wall time]({figure})', '',
                  'Headline error against wall time, one curve per method family (points of a curve: the steps or '
                  'tolerances). Dotted: the targets (error 1e-3, 50x real time); dash-dot: the reference check.', '']
    lines += ['## Machine', '']
    lines += [f'- {key}: {value}' for key, value in machine.items()]
    lines.append('')
    return '\n'.join(lines)


CURVE_STYLES = {
    # curve -> (colour, marker, line style): fixed-step runs solid, whole-window dash-dot, restarted dashed
    'ROS2 J=1': ('#9ecae1', 'o', '-'),
    'ROS2 J=5': ('#4292c6', 's', '-'),
    'ROS2 J=20': ('#08306b', 'D', '-'),
    'ROS2 J=100': ('#41ab5d', '^', '-'),
    'ROS2 J=20 no guard': ('#807dba', 'v', '-'),
    'PlantSimulator ROS2 1 ms': ('#8c510a', 'P', ''),
    'LSODA every tick': ('#e7298a', '>', '--'),
    'Radau every tick': ('#969696', '<', '--'),
    'RK45': ('#bcbd22', 'p', '-.'),
    'DOP853': ('#17becf', '*', '-.'),
    'Radau': ('#d62728', 'h', '-.'),
    'BDF': ('#ff7f0e', 'X', '-.'),
    'LSODA': ('#000000', 'd', '-.'),
}


def _curve(run) -> tuple[str, float]:
    """The curve a run belongs to, and its position along it (step, or tolerance)."""
    if run.family in ('ros2', 'ros2_unguarded'):
        return f'ROS2 J={run.jacobian_interval}' + (' no guard' if run.family == 'ros2_unguarded' else ''), run.h_ms
    if run.family == 'simulator':
        return 'PlantSimulator ROS2 1 ms', 0.0
    if run.family == 'restarted':
        return f'{run.method} every tick', -run.rtol
    return run.method, -run.rtol


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, len(results), figsize=(6.5 * len(results), 6.0), squeeze=False)
    handles = {}
    for ax, (name, result) in zip(axes[0], results.items()):
        window = result['window_s']
        curves = {}
        for run in result['runs']:
            if run.status != 'ok' or not run.error or not math.isfinite(run.headline) or run.headline <= 0:
                continue
            key, position = _curve(run)
            curves.setdefault(key, []).append((position, run))
        for key, members in curves.items():
            colour, marker, line = CURVE_STYLES.get(key, ('#444444', 'o', '-'))
            order = [run for _, run in sorted(members, key=lambda member: member[0])]
            (handle,) = ax.loglog([run.wall for run in order], [run.headline for run in order], marker=marker,
                                  color=colour, linestyle=line or 'none', markersize=6 if marker != '*' else 8,
                                  linewidth=1.2)
            handles[key] = handle
            if key == 'ROS2 J=20':
                for run in order:
                    ax.annotate(f'{run.h_ms:g} ms', (run.wall, run.headline), textcoords='offset points',
                                xytext=(5, -9), fontsize=7, color=colour)
        ax.axhline(ERROR_TARGET, color='grey', linestyle=':', linewidth=1)
        ax.axvline(window / REAL_TIME_TARGET, color='grey', linestyle=':', linewidth=1)
        ax.text(window / REAL_TIME_TARGET, ax.get_ylim()[1], f' {REAL_TIME_TARGET:g}x real time', fontsize=7,
                color='grey', va='top')
        difference = result['check_difference']['headline']
        if difference and difference > 0:
            ax.axhline(difference, color='black', linestyle='-.', linewidth=0.7)
            ax.text(ax.get_xlim()[0], difference, ' reference check', fontsize=7, va='bottom')
        ax.set_title(f'{name}: first {window:g} s')
        ax.set_xlabel('wall time (s)')
        ax.set_ylabel('headline error (largest relative L2 of embedment, preload, x)')
        ax.grid(True, which='both', alpha=0.25)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    keys = [key for key in CURVE_STYLES if key in handles] + [key for key in handles if key not in CURVE_STYLES]
    fig.legend([handles[key] for key in keys], keys, loc='lower center', ncol=min(len(keys), 7), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
        'reference_rtol': settings.reference_rtol,
        'quick': bool(args.quick),
        'targets': evaluate_targets(results),
        'scenes': {},
    }
    for name, result in results.items():
        summary['scenes'][name] = {
            'window_s': result['window_s'],
            'reference': result['reference'],
            'check': result['check'],
            'transitions': result['transitions'],
            'onset_s': result['onset_s'],
            'stiffness': result['stiffness'],
            'final_reference_state': result['final_reference_state'],
            'notes': result['notes'],
            'convergence': result['convergence'],
            'runs': [run.as_dict(result['window_s']) for run in result['runs']],
        }
    summary['targets_met'] = all(target['passed'] for target in summary['targets'].values())
    summary = _clean(summary)

    out_dir = args.out
    figure = None
    if not args.no_plot:
        from tdrive_sim.bench.common import default_out_dir
        directory = Path(out_dir) if out_dir is not None else default_out_dir()
        directory.mkdir(parents=True, exist_ok=True)
        plot(results, directory / f'{NAME}.png')
        figure = f'{NAME}.png'
    markdown_path, json_path = write_report(NAME, markdown(summary, results, figure), summary, out_dir)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2, allow_nan=False) + '\n', encoding='utf-8')

    for name, result in results.items():
        s = summary['scenes'][name]
        print(f'{name}: reference {s["reference"]["method"]} {s["reference"]["wall_s"]:.1f} s; check '
              f'{s["check"]["method"]} differs by {s["check"]["difference"]["headline"]:.1e}')
        for run in result['runs']:
            if run.family in ('ros2', 'simulator') or (run.family == 'restarted' and run.method == 'LSODA'):
                if run.status == 'ok':
                    print(f'  {run.label:34} error {run.headline:.2e}  {result["window_s"] / run.wall:8.1f}x real time'
                          f'  {run.rhs_calls:9d} rhs')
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
        return _finite(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
