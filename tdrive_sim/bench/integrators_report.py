"""The integrator bench's report: its measured JSON (`tdrive_sim.bench.integrators`) to markdown and a plot.

`TARGETS` holds the targets as data; `judge` applies them to a summary, `markdown` and `plot` render
it. Every ratio is between runs of the same measurement. Run it again on a kept JSON with
``tdrive bench integrators --from FILE``. What the figures mean: docs/numerics.md.
"""
from __future__ import annotations

import math
import statistics
from pathlib import Path

from tdrive_sim.bench.report_common import finite_or_none

TARGETS = {
    'error': 1e-3,  # 1: the prototype's headline error at most this ...
    'real_time': 50.0,  # ... at this real-time factor or more, with the fixed-step method
    'plant_vs_peer': 1.0,  # 2: the cheapest carried scipy run at the plant's error takes this many times its time
    'rk45_rhs_ratio': 20.0,  # 3: on the stiff scene RK45 needs more than this many times ROS2's rhs calls ...
    'stable_error': 0.1,  # ... and ROS2 at 1 ms is stable: a headline error at most this
}
"""The targets (docs/numerics.md says why these)."""

FAMILIES = {
    # family -> (label in the table and the plot, plot style)
    'ros2': 'ROS2 fixed step',
    'ros2_unguarded': 'ROS2 fixed step, no guard',
    'simulator': 'PlantSimulator (ROS2, held thrust)',
    'whole': 'solve_ivp, whole window',
    'restarted': 'solve_ivp restarted every tick',
    'held': 'held thrust, against the held reference',
}


class RunRecord:
    """A run's wall and CPU time (medians of its `wall_s` and `cpu_s` lists) and headline error (of its
    `error` dict; infinity without one): what the targets read, of a run measured or read back."""

    wall_s: list
    cpu_s: list
    error: dict | None

    @property
    def wall(self) -> float:
        return statistics.median(self.wall_s) if self.wall_s else math.nan

    @property
    def cpu(self) -> float:
        return statistics.median(self.cpu_s) if self.cpu_s else math.nan

    @property
    def headline(self) -> float:
        headline = self.error['headline'] if self.error else None
        return math.inf if headline is None else headline


class RunView(RunRecord):
    """One run of the measured JSON, with the attributes the report reads (as `integrators.Run` has them)."""

    def __init__(self, data: dict):
        self.__dict__.update(data)
        self.wall_s = data['wall_s_runs']
        self.cpu_s = [data['cpu_s']] if data['cpu_s'] is not None else []
        self.error = data['error']


def results_of(summary: dict) -> dict:
    """Each scene of a summary, its runs as `RunView`s."""
    return {name: {**scene, 'scene': name, 'grid_dt_s': summary['grid_dt_s'],
                   'runs': [RunView(run) for run in scene['runs']], 'check_difference': scene['check']['difference']}
            for name, scene in summary['scenes'].items()}


def _ros2_runs(result, family='ros2'):
    return [run for run in result['runs'] if run.family == family and run.status == 'ok']


def _seconds(run, clock: str) -> float:
    return run.wall if clock == 'wall' else run.cpu


def target_real_time(result, clock: str = 'wall') -> dict:
    """Target 1 on `clock` ('wall' or 'cpu' medians)."""
    window = result['window_s']
    ros2 = _ros2_runs(result)
    meeting = [run for run in ros2
               if run.headline <= TARGETS["error"] and window / _seconds(run, clock) >= TARGETS["real_time"]]
    accurate = [run for run in ros2 if run.headline <= TARGETS["error"]]
    fastest_accurate = max(accurate, key=lambda run: window / _seconds(run, clock), default=None)
    fast = [run for run in ros2 if window / _seconds(run, clock) >= TARGETS["real_time"]]
    most_accurate_fast = min(fast, key=lambda run: run.headline, default=None)
    out = {'scene': result['scene'], 'clock': clock, 'error_target': TARGETS['error'],
           'real_time_target': TARGETS['real_time'],
           'passed': bool(meeting)}
    if meeting:
        best = max(meeting, key=lambda run: window / _seconds(run, clock))
        out.update(run=best.label, error=best.headline, real_time_factor=window / _seconds(best, clock))
        out['text'] = (f'PASS: {best.label} reaches error {best.headline:.2e} at '
                       f'{window / _seconds(best, clock):.0f}x real time '
                       f'(targets <= {TARGETS["error"]:g} at >= {TARGETS["real_time"]:g}x)')
    else:
        parts = []
        if fastest_accurate is not None:
            parts.append(f'the fastest run within {TARGETS["error"]:g} is {fastest_accurate.label} at '
                         f'{window / _seconds(fastest_accurate, clock):.0f}x real time '
                         f'({TARGETS["real_time"] / (window / _seconds(fastest_accurate, clock)):.2f}x short)')
        if most_accurate_fast is not None:
            parts.append(f'the most accurate run at >= {TARGETS["real_time"]:g}x is {most_accurate_fast.label} with '
                         f'error {most_accurate_fast.headline:.2e} '
                         f'({most_accurate_fast.headline / TARGETS["error"]:.1f}x '
                         f'the target)')
        if not parts and ros2:
            best = min(ros2, key=lambda run: run.headline)
            quick = max(ros2, key=lambda run: window / _seconds(run, clock))
            parts.append(f'no ROS2 run is within {TARGETS["error"]:g} or at >= {TARGETS["real_time"]:g}x: '
                         'the most accurate, '
                         f'{best.label}, has error {best.headline:.2e}; the fastest, {quick.label}, runs at '
                         f'{window / _seconds(quick, clock):.0f}x real time')
        out['text'] = 'FAIL: ' + ('; '.join(parts) if parts else 'no ROS2 run finished')
    return out


def target_plant_vs_peer(result, clock: str = 'wall') -> dict:
    """The plant's stepper as it runs (held thrust, one ROS2 step a 1 ms tick) against the carried scipy
    solvers on the same held problem: the cheapest carried run at the plant's error or better, and the
    ratio of its time to the plant's on `clock`."""
    held = [run for run in result['runs'] if run.family == 'held' and run.status == 'ok']
    plant = next((run for run in held if run.method == 'ros2' and run.h_ms == result['grid_dt_s'] * 1e3), None)
    out = {'scene': result['scene'], 'clock': clock, 'target': TARGETS["plant_vs_peer"], 'passed': False}
    if plant is None:
        out['text'] = 'FAIL: the plant\'s held-thrust run did not finish'
        return out
    carried = [run for run in held if run.method.endswith('-carried')]
    matching = [run for run in carried if run.headline <= plant.headline]
    out.update(plant=plant.label, plant_error=plant.headline, plant_s=_seconds(plant, clock))
    if not matching:
        closest = min(carried, key=lambda run: run.headline, default=None)
        out['passed'] = closest is not None
        out['text'] = ('PASS: no carried scipy run reaches the plant\'s error '
                       f'{plant.headline:.2e} (the most accurate: {closest.label}, {closest.headline:.2e})'
                       if closest else 'FAIL: no carried scipy run to compare with')
        return out
    peer = min(matching, key=lambda run: _seconds(run, clock))
    ratio = _seconds(peer, clock) / _seconds(plant, clock)
    out.update(peer=peer.label, peer_error=peer.headline, peer_s=_seconds(peer, clock), ratio=ratio,
               passed=ratio >= TARGETS["plant_vs_peer"])
    out['text'] = (f'{"PASS" if out["passed"] else "FAIL"}: the plant\'s {plant.label} (error {plant.headline:.2e}, '
                   f'{_seconds(plant, clock):.3g} s) against the cheapest carried scipy run at equal or better error, '
                   f'{peer.label} ({peer.headline:.2e}, {_seconds(peer, clock):.3g} s): the peer takes {ratio:.2f}x '
                   f'the plant\'s time (target >= {TARGETS["plant_vs_peer"]:g}x: the plant the faster of the two)')
    return out


def target_stiff(result) -> dict:
    ros2 = [run for run in result['runs'] if run.family in ('ros2', 'ros2_unguarded') and run.h_ms == 1.0]
    stable = [run for run in ros2 if run.status == 'ok' and run.headline <= TARGETS["stable_error"]]
    guarded = [run for run in stable if run.family == 'ros2']
    out = {'scene': result['scene'], 'stable_error': TARGETS['stable_error'],
           'rhs_ratio_target': TARGETS['rk45_rhs_ratio'],
           'ros2_at_1ms': [{'run': run.label, 'status': run.status, 'error': finite_or_none(run.headline),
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
               passed=ratio > TARGETS["rk45_rhs_ratio"])
    bound = '>= ' if chosen.lower_bound else ''
    out['text'] = (f'{"PASS" if out["passed"] else "FAIL"}: {default.label} is stable (error {default.headline:.2e}, '
                   f'{default.splits} guard splits) with {default.rhs_calls} rhs calls; RK45 needs {bound}'
                   f'{chosen.rhs_calls} {how}: {bound}{ratio:.0f}x (target > {TARGETS["rk45_rhs_ratio"]:g}x)')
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


def judge(summary: dict) -> dict:
    """Each target's verdict on a measured summary (PASS or FAIL in `text`, the figures beside it)."""
    results = results_of(summary)
    targets = {}
    if 'prototype' in results:
        targets['1_prototype_real_time'] = _with_cpu(target_real_time(results['prototype']),
                                                     target_real_time(results['prototype'], 'cpu'))
    for name, result in results.items():
        targets[f'2_plant_vs_carried_scipy_{name}'] = _with_cpu(target_plant_vs_peer(result),
                                                                target_plant_vs_peer(result, 'cpu'))
    if 'stiff' in results:
        targets['3_stiff_stable_and_rk45_cost'] = target_stiff(results['stiff'])
    return targets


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
        fast = [run for run in runs if run.family == 'ros2' and run.headline <= TARGETS["error"]]
        if fast:
            best = max(fast, key=lambda run: window / run.wall)
            text = (f'The fastest ROS2 run within error {TARGETS["error"]:g} is {best.label}: '
                    f'{window / best.wall:.0f}x real time.')
            if best.h_ms > result['grid_dt_s'] * 1e3:
                text += (' A step longer than the control period serves an offline run (sweeps, tests); a 1 kHz loop '
                         'has to produce a state every tick.')
            items.append(text)
        whole = [run for run in runs if run.family == 'whole']
        if whole and fast:
            cheapest = min((run for run in whole if run.headline <= TARGETS["error"]), key=lambda run: run.wall,
                           default=None)
            fastest_ros2 = min(fast, key=lambda run: run.wall)
            if cheapest is not None and cheapest.wall < fastest_ros2.wall:
                items.append('Over the whole window at once, adaptive implicit methods reach error '
                             f'{TARGETS["error"]:g} '
                             f'more cheaply than any fixed-step run ({cheapest.label}: error '
                             f'{cheapest.headline:.1e} in {cheapest.wall:.2g} s, {cheapest.rhs_calls} rhs calls, '
                             f'against {fastest_ros2.label}\'s '
                             f'{fastest_ros2.wall:.2g} s): they take long steps through the smooth rolling. A '
                             'real-time plant cannot: its thrust command may change every tick, so a scipy solver '
                             'must end a step at every tick, carried across the ticks or restarted (the "held" '
                             'rows).')
        held = [run for run in runs if run.family == 'held']
        plant = next((run for run in held if run.method == 'ros2' and run.h_ms == result['grid_dt_s'] * 1e3), None)
        carried = [run for run in held if run.method.endswith('-carried')]
        if plant is not None and carried:
            best = min(carried, key=lambda run: run.wall)
            items.append('Thrust held over each tick, as the plant runs: '
                         f'{plant.label} has error {plant.headline:.1e} at {window / plant.wall:.1f}x real time; '
                         'the carried scipy solvers, each tick\'s end a step\'s end, '
                         + ', '.join(f'{run.label} {run.headline:.1e} at {window / run.wall:.1f}x'
                                     for run in sorted(carried, key=lambda run: run.wall))
                         + f'. The fastest, {best.label}, takes {best.rhs_calls / result["ticks"]:.1f} rhs '
                         f'calls and {best.jacobians / result["ticks"]:.2f} Jacobians a tick: a step that must '
                         'end at every tick changes size often, and LSODA then re-forms its iteration matrix from a '
                         'new difference Jacobian.')
        rk45 = [run for run in result['runs'] if run.family == 'whole' and run.method == 'RK45' and run.rhs_calls
                and run.status == 'ok']
        stiff = result['stiffness']
        if rk45:
            counts = [run.rhs_calls for run in rk45]
            plant = result['plant']
            rate = plant["hub_damping"] / plant["hub_mass"]
            span = (f'{min(counts) / window:.3g} to {max(counts) / window:.3g} rhs calls per simulated second from '
                    f'rtol {max(run.rtol for run in rk45):g} to {min(run.rtol for run in rk45):g}: its cost is set by '
                    'stability, not by the tolerance' if len(rk45) > 1 else
                    f'{counts[0] / window:.3g} rhs calls per simulated second at rtol {rk45[0].rtol:g}')
            items.append(f'RK45 needs {span}. The largest |eigenvalue| along the '
                         f'reference is {stiff["max_abs_lambda"]:.3g} /s, in the {stiff["mode"]} state: the hub\'s '
                         f'radial motion, whose rate is set by the hub damping over the hub mass '
                         f'({plant["hub_damping"]:g} N s/m / {plant["hub_mass"]:g} kg = {rate:.3g} /s) '
                         'with the contact\'s '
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


def markdown(summary: dict, figure: str | None) -> str:
    """The report of a judged summary (`judge`), with the figure's file name if there is one."""
    results = results_of(summary)
    machine = summary['machine']
    lines = [
        '# Benchmark: the plant\'s integrators, error against run time',
        '',
        f'Command: `{summary["command"]}`',
        '',
        'The plant alone (`PlantModel.rhs`) under the scene\'s open-loop thrust evaluated at the time itself, from '
        f'rest over the first {summary["window_s"]:g} s. Every error is taken on the control grid (1 ms ticks) '
        f'against a `solve_ivp` {summary["reference_method"]} solution at rtol {summary["reference_rtol"]:g} '
        '(or looser where '
        'a scene says so): relative L2 over time of embedment, preload and axial position x; the headline error is '
        'the largest of the three; "final state" is max_i |s_i - s_ref,i| / STATE_SCALES_i at the window\'s end. '
        'rhs calls count every call, finite-difference Jacobians included. Wall (and CPU) times are medians of '
        f'--repeats interleaved runs for the runs under {summary["fast_run_s"]:g} s and for every run a target '
        'compares, '
        'single runs otherwise; ratios within this run are what to read, not the '
        'absolute times (a shared machine, see below). "x real time" = window / wall.',
        '',
        'Methods: `ROS2 fixed step` is `Ros2` as `PlantSimulator` builds it (step guard on, lagged finite-difference '
        'Jacobian refreshed every J steps or when `jacobian_key` changes), on the same ODE as the reference; '
        '"no guard" turns its step guard off. `PlantSimulator` is the plant node\'s loop at the control period: '
        'thrust held over each tick (zero-order hold, so its error includes the hold\'s, not integration alone) '
        'and an observation every tick. `solve_ivp, whole window` runs over the window at once with atol = '
        'STATE_SCALES x rtol; explicit methods stop at an rhs budget (their count is then a lower bound, marked >). '
        '`solve_ivp restarted every tick` restarts at each 1 ms tick (`PlantSimulator(integrator=\'LSODA\')` makes '
        'the same calls). The "held" rows solve another problem, the one a real-time plant solves: the thrust '
        'held over each tick, against that problem\'s own reference; `held ros2` is `PlantSimulator` as shipped, '
        'the `-carried` ones keep one scipy solver across the ticks and end a step at each tick '
        '(`tdrive_sim.physics.steppers`).',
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
        held, held_check = s['held_reference'], s['held_check']
        lines += [f'Held-thrust reference (the "held" rows, thrust held over each 1 ms tick): {held["method"]} rtol '
                  f'{held["rtol"]:g} ({held["wall_s"]:.1f} s, {held["rhs_calls"]} rhs calls); its check '
                  f'{held_check["method"]} rtol {held_check["rtol"]:g} differs from it by '
                  f'{_fmt(held_check["difference"]["headline"], ".1e")}.', '']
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
    'held ros2': ('#8c510a', 'P', '-'),
    'held LSODA-carried': ('#e7298a', 'o', ':'),
    'held BDF-carried': ('#ff7f0e', 's', ':'),
    'held Radau-carried': ('#d62728', 'h', ':'),
    'held LSODA': ('#e7298a', '>', 'none'),
}


def _curve(run) -> tuple[str, float]:
    """The curve a run belongs to, and its position along it (step, or tolerance)."""
    if run.family in ('ros2', 'ros2_unguarded'):
        return f'ROS2 J={run.jacobian_interval}' + (' no guard' if run.family == 'ros2_unguarded' else ''), run.h_ms
    if run.family == 'simulator':
        return 'PlantSimulator ROS2 1 ms', 0.0
    if run.family == 'restarted':
        return f'{run.method} every tick', -run.rtol
    if run.family == 'held':
        return f'held {run.method}', run.h_ms if run.rtol is None else -run.rtol
    return run.method, -run.rtol


def plot(summary: dict, path: Path) -> None:
    """The work-precision figure of a summary, one panel a scene."""
    results = results_of(summary)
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
        ax.axhline(TARGETS["error"], color='grey', linestyle=':', linewidth=1)
        ax.axvline(window / TARGETS["real_time"], color='grey', linestyle=':', linewidth=1)
        ax.text(window / TARGETS["real_time"], ax.get_ylim()[1], f' {TARGETS["real_time"]:g}x real time', fontsize=7,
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
