"""The plant node's policy, pure (no rclpy): when to step, what thrust to hold, how long answers take.

`StepScheduler` paces the steps on the steady clock (real time, or lockstep with the answers);
`CommandSupervisor` takes thrust commands (rejects non-finite ones, clamps to [0, thrust_max]) and
holds the last good one when commands go stale; `LatencyHistogram` and `LoopFigures` keep the loop's
figures (samples out and answered, latency sample -> command) in bounded memory; `GraphCounts`
says when the awaited peers have matched; `PlantReport` makes the statuses (levels from
`simulation_health` and `CommandSupervisor.health`) and the loop metrics; `PlantNodeParams` (the
node's own parameters, beside the scene's), `build_params`, `MUTABLE` and `sensor_model_for` serve
the node's parameters. Times are integer nanoseconds of the steady clock,
or seconds of sim time where named so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from tdrive_control.health import ERROR, OK, WARN, with_qos
from tdrive_control.interfaces import PLANT_COMMAND_STATUS, PLANT_SIMULATION_STATUS
from tdrive_control.parameters import ParameterError, build, declarations, param
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorModel, SensorParams
from tdrive_sim.scene import SENSOR_PREFIX, RunParams

MIN_TIMER_PERIOD = 5e-4
"""Shortest stepping-timer period (s); faster stepping takes several steps per tick."""
MAX_CATCH_UP_S = 0.05
"""Wall seconds of steps a real-time tick may catch up; more behind than that is dropped."""
LATENCY_LOG_STEP = math.log(1.02)
LATENCY_BINS = 815
"""Latency histogram: bins 2 % wide from 1 us to 10 s (the last holds anything slower)."""
PENDING_ANSWERS = 10000
"""Samples whose answer the loop figures wait for at most (10 s at 1 kHz)."""


@dataclass(frozen=True)
class PlantNodeParams:
    """The plant node's own parameters: how it paces, waits, publishes /clock and exits (the scene's
    are `PlantParams`, `RunParams` and `SensorParams`; offline, `tdrive sim` has no node and takes none)."""

    real_time_factor: float = param(1.0, '1', 0.0, 1000.0, 'sim speed over wall speed; 0 = free run')
    command_timeout: float = param(0.1, 's', 1e-3, 60.0,
                                   'commands older than this are stale: hold thrust, stop the drive')
    publish_clock: bool = param(True, '', doc='publish /clock (sim time)')
    clock_period: float = param(0.01, 's', 0.0, 1.0,
                                'sim time between /clock messages (0: every step); a node on sim time takes '
                                'each one, so at 1 kHz every step would cost it a message a sample')
    wait_for_subscribers: int = param(0, '1', 0, 100,
                                      'start stepping once this many subscribers have matched tdrive/sensors '
                                      '(and tdrive/thrust_cmd a publisher, if any is awaited)')
    wait_for_truth_subscribers: int = param(0, '1', 0, 100,
                                            'and this many have matched tdrive/sim/truth (a recorder)')
    graph_timeout: float = param(30.0, 's', 0.0, 3600.0,
                                 'wall time to wait for them before stepping anyway (with a warning)')
    exit_when_done: bool = param(False, '', doc='exit (status 0) when the duration is reached and the last sample '
                                                'answered (at most command_timeout later)')
    lockstep: bool = param(False, '', doc='step only once the command answering the last sample has arrived '
                                          '(deterministic closed loop; waits at most command_timeout of wall time)')
    metrics_file: str = param('', '', doc='write the loop figures (samples answered, latency from a sample to its '
                                          'command, rates) as JSON to this file at exit')


MUTABLE = frozenset({'real_time_factor', 'command_timeout'}
                    | {SENSOR_PREFIX + name for name in declarations(SensorParams)
                       if name.endswith('_noise') or name.endswith('_resolution')})
"""Plant-node parameters that may change while the node runs; every other one is read-only."""


def build_params(values: dict[str, Any]) -> tuple[PlantParams, RunParams, PlantNodeParams, SensorParams]:
    """The parameter dataclasses from flat plant-node values.

    Parameters
    ----------
    values
        Parameter name -> value, the sensors' under ``sensors.``.

    Returns
    -------
    tuple
        (PlantParams, RunParams, PlantNodeParams, SensorParams); ParameterError, naming the parameter,
        if not valid.

    """
    def build_own(cls):
        names = set(declarations(cls))
        return build(cls, {k: v for k, v in values.items() if k in names})
    plant, run, node = build_own(PlantParams), build_own(RunParams), build_own(PlantNodeParams)
    sensors = build(SensorParams, {k[len(SENSOR_PREFIX):]: v for k, v in values.items()
                                   if k.startswith(SENSOR_PREFIX)}, prefix=SENSOR_PREFIX)
    if not math.isfinite(run.duration * run.rate) or run.duration * run.rate > 1e8:
        raise ParameterError('duration: too many control ticks at this rate (at most 1e8)')
    return plant, run, node, sensors


def sensor_model_for(params: SensorParams, old: SensorModel) -> SensorModel:
    """The sensor model of new `params` (a run-time change) whose noise stream goes on from `old`'s."""
    model = SensorModel(params)
    if model.generator is not None and old.generator is not None:
        model.generator = old.generator
    return model


def truth_values(truth) -> tuple[str, ...]:
    """The truth status's values (`TRUTH_KEYS`) of one `Truth`, floats with repr (they read back exactly)."""
    return (str(truth.stage), repr(float(truth.position)), repr(float(truth.velocity)), repr(float(truth.preload)),
            repr(float(truth.normal_force)), repr(float(truth.traction)), repr(float(truth.mu)),
            repr(float(truth.thrust)), repr(float(truth.embedment)), _bool(truth.torque_saturated))


class StepScheduler:
    """How many steps are due: real time against an anchor on the steady clock, or lockstep.

    Parameters
    ----------
    rate
        Steps per second of sim time.
    real_time_factor
        Sim seconds per wall second; 0 runs free.

    """

    def __init__(self, rate: float, real_time_factor: float) -> None:
        self.rate = rate
        self.real_time_factor = real_time_factor
        self.anchor_ns = 0
        self.anchor_tick = 0
        self.lag_events = 0
        self.awaiting: float | None = None
        """Lockstep: the stamp (s) of the sample whose answer is awaited."""
        self.awaiting_since_ns = 0
        self.lockstep_timeouts = 0

    def timer_period(self) -> float:
        """The stepping timer's period (s): 0 when running free."""
        if self.real_time_factor == 0.0:
            return 0.0
        return max(1.0 / (self.rate * self.real_time_factor), MIN_TIMER_PERIOD)

    def restart(self, now_ns: int, tick: int, real_time_factor: float) -> None:
        """Anchor the pacing at `now_ns` and `tick`, at `real_time_factor`."""
        self.real_time_factor = real_time_factor
        self.anchor_ns, self.anchor_tick = now_ns, tick

    def due(self, now_ns: int, tick: int) -> int:
        """The steps to take now, at `tick`; when more than `MAX_CATCH_UP_S` behind, the debt is
        dropped (a lag event) and the anchor moves."""
        steps_per_s = self.rate * self.real_time_factor
        backlog = self.anchor_tick + int((now_ns - self.anchor_ns) * 1e-9 * steps_per_s) - tick
        limit = max(2, int(math.ceil(MAX_CATCH_UP_S * steps_per_s)))
        if backlog > limit:
            self.lag_events += 1
            backlog = limit
            self.anchor_ns, self.anchor_tick = now_ns, tick + limit
        return max(backlog, 0)

    def await_answer(self, stamp: float, now_ns: int) -> None:
        """Lockstep: the sample stamped `stamp` (s) went out; the next step waits for its answer."""
        self.awaiting, self.awaiting_since_ns = stamp, now_ns

    def answered(self, stamp: float, period: float) -> bool:
        """Whether a command stamped `stamp` (s) answers the awaited sample (then nothing is awaited)."""
        if self.awaiting is None or abs(stamp - self.awaiting) >= 0.5 * period:
            return False
        self.awaiting = None
        return True

    def overdue(self, now_ns: int, timeout: float) -> bool:
        """Whether the awaited answer is later than `timeout` wall seconds (counted; then not awaited)."""
        if self.awaiting is None or (now_ns - self.awaiting_since_ns) * 1e-9 <= timeout:
            return False
        self.lockstep_timeouts += 1
        self.awaiting = None
        return True


@dataclass(frozen=True)
class Verdict:
    """What became of one thrust command: the thrust applied (None: rejected), a warning, first one."""

    applied: float | None
    warning: str | None
    first: bool


class CommandSupervisor:
    """The plant's thrust commands: checked, clamped, and held when they go stale.

    Parameters
    ----------
    thrust_max
        N; commands are clamped to [0, thrust_max].
    command_timeout
        Sim seconds without a good command after which the commands are stale.
    has_profile
        Whether an open-loop profile gives the thrust until the first command.

    """

    def __init__(self, thrust_max: float, command_timeout: float, has_profile: bool) -> None:
        self.thrust_max = thrust_max
        self.command_timeout = command_timeout
        self.has_profile = has_profile
        self.received = self.rejected = self.clamped = 0
        self.window_rejected = self.window_clamped = 0
        self.last_bad = ''
        self.last_command: float | None = None
        """The last good (applied) command, N."""
        self.last_command_time = 0.0
        """Sim time it arrived."""
        self.last_command_stamp = 0.0
        """Stamp of the sample it answered."""
        self.stale = False
        self.stale_events = 0

    def take(self, value: float, stamp: float, sim_time: float) -> Verdict:
        """A command of `value` N answering the sample stamped `stamp` (s), arriving at `sim_time`."""
        self.received += 1
        if not math.isfinite(value):
            self.rejected += 1
            self.window_rejected += 1
            self.last_bad = f'rejected {value!r} N (not finite)'
            return Verdict(None, f'thrust command {value!r} N rejected: not finite', False)
        applied = min(max(value, 0.0), self.thrust_max)
        warning = None
        if applied != value:
            self.clamped += 1
            self.window_clamped += 1
            self.last_bad = f'clamped {value:g} N to {applied:g} N (range [0, {self.thrust_max:g}] N)'
            warning = f'thrust command {value:g} N clamped to {applied:g} N'
        first = self.last_command is None
        self.last_command, self.last_command_time, self.last_command_stamp = applied, sim_time, stamp
        return Verdict(applied, warning, first)

    def thrust(self, sim_time: float, profile: Callable[[float], float]) -> tuple[float, bool | None]:
        """The thrust to hold over the next step, and the new stale state if it changed (else None)."""
        if self.last_command is None:
            return (profile(sim_time) if self.has_profile else 0.0), None
        stale = sim_time - self.last_command_time > self.command_timeout + 1e-9
        if stale == self.stale:
            return self.last_command, None
        self.stale = stale
        if stale:
            self.stale_events += 1
        return self.last_command, stale

    def stale_note(self, sim_time: float) -> str:
        """The log line of commands gone stale."""
        return (f'no thrust command for {self.age(sim_time):.3f} s of sim time (command_timeout '
                f'{self.command_timeout:g} s): holding {self.last_command:g} N, drive stopped')

    def age(self, sim_time: float) -> float:
        """Sim seconds since the last good command (NaN before the first)."""
        return math.nan if self.last_command is None else sim_time - self.last_command_time

    def new_window(self) -> None:
        self.window_rejected = self.window_clamped = 0

    def health(self, sim_time: float) -> tuple[int, str]:
        """(level, message) of the command status."""
        bad = self.window_rejected or self.window_clamped
        if self.stale:
            return ERROR, (f'stale: no good command for {self.age(sim_time):.3f} s (command_timeout '
                           f'{self.command_timeout:g} s): thrust held at {self.last_command:g} N, drive stopped'
                           + (f'; {self.window_rejected} rejected, {self.window_clamped} clamped '
                              f'(last: {self.last_bad})' if bad else ''))
        if bad:
            parts = []
            if self.window_rejected:
                parts.append(f'{self.window_rejected} non-finite command(s) rejected')
            if self.window_clamped:
                parts.append(f'{self.window_clamped} command(s) clamped to [0, {self.thrust_max:g}] N')
            return WARN, '; '.join(parts) + f' (last: {self.last_bad})'
        if self.last_command is None:
            if self.has_profile:
                return OK, 'open-loop thrust profile until the first command'
            return WARN, 'waiting for the first command: zero thrust, drive stopped'
        return OK, 'ok'

    def values(self, sim_time: float, applied: float, drive_held: bool) -> list[tuple[str, str]]:
        """The command status's values; `applied` the thrust the plant holds (N)."""
        command = self.last_command
        source = 'commands' if command is not None else ('profile' if self.has_profile else 'none')
        return [('source', source), ('received', str(self.received)), ('rejected', str(self.rejected)),
                ('clamped', str(self.clamped)), ('stale', _bool(self.stale)), ('stale_events', str(self.stale_events)),
                ('last_command_N', '' if command is None else repr(float(command))),
                # the sample the last command answered: after a dropout, where the controller stopped
                ('last_command_stamp_s', '' if command is None else f'{self.last_command_stamp:.6f}'),
                ('applied_thrust_N', repr(float(applied))), ('command_age_s', f'{self.age(sim_time):.6f}'),
                ('command_timeout_s', f'{self.command_timeout:g}'), ('drive_held', _bool(drive_held))]


def _bool(value: bool) -> str:
    return 'true' if value else 'false'


class LatencyHistogram:
    """Latencies in log-spaced bins 2 % wide: bounded memory and a cheap quantile however long the run."""

    def __init__(self) -> None:
        self.counts = [0] * LATENCY_BINS
        self.count = 0

    def add(self, latency_ns: int) -> None:
        latency_us = max(latency_ns * 1e-3, 1.0)
        self.counts[min(int(math.log(latency_us) / LATENCY_LOG_STEP), LATENCY_BINS - 1)] += 1
        self.count += 1

    def quantile(self, q: float) -> float:
        """Upper edge (ms) of the bin holding the q-quantile: within 2 % of it; NaN when empty."""
        if not self.count:
            return math.nan
        rank, seen = min(int(q * self.count), self.count - 1), 0
        for index, count in enumerate(self.counts):
            seen += count
            if seen > rank:
                return math.exp((index + 1) * LATENCY_LOG_STEP) * 1e-3
        return math.exp(LATENCY_BINS * LATENCY_LOG_STEP) * 1e-3

    def summary(self) -> dict:
        return {'p50': self.quantile(0.5), 'p99': self.quantile(0.99), 'max': self.quantile(1.0),
                'count': self.count, 'relative_resolution': math.exp(LATENCY_LOG_STEP) - 1.0}


class LoopFigures:
    """Samples out, their answers, and the latency from a sample to the command answering it."""

    def __init__(self) -> None:
        self._sent_ns: dict[int, int] = {}
        self.published = 0
        self.clocks = 0
        self.latency = LatencyHistogram()
        self.started_ns: int | None = None
        self.stopped_ns: int | None = None
        """When stepping ended: the figures' window ends there."""

    @property
    def awaiting(self) -> bool:
        """Whether a published sample is still unanswered."""
        return bool(self._sent_ns)

    def sent(self, key: int, now_ns: int) -> None:
        """The sample stamped `key` (ns) went out at `now_ns`."""
        if self.started_ns is None:
            self.started_ns = now_ns
        self.published += 1
        self._sent_ns[key] = now_ns
        if len(self._sent_ns) > PENDING_ANSWERS:  # unanswered for long: forget the oldest
            del self._sent_ns[next(iter(self._sent_ns))]

    def answered(self, key: int, now_ns: int) -> None:
        """A command answering the sample stamped `key` (ns) arrived at `now_ns`."""
        sent = self._sent_ns.pop(key, None)
        if sent is not None:
            self.latency.add(now_ns - sent)

    def summary(self, now_ns: int) -> dict:
        end = self.stopped_ns if self.stopped_ns is not None else now_ns
        elapsed = (end - self.started_ns) * 1e-9 if self.started_ns is not None else 0.0
        return {'samples_published': self.published, 'clocks_published': self.clocks,
                'samples_answered': self.latency.count, 'latency_ms': self.latency.summary(),
                'sample_rate_hz': self.published / elapsed if elapsed > 0 else 0.0, 'wall_time_s': elapsed,
                # the stepping window on CLOCK_MONOTONIC, so that other processes' figures align with it
                'stepping_window_ns': [self.started_ns, end] if self.started_ns is not None else None}


@dataclass(frozen=True)
class GraphCounts:
    """The peers of the loop the plant has matched before it steps: the readers of its sensor and
    truth writers and the writers of the thrust it reads. The control nodes' own outputs are theirs
    to wait for (their ``wait_for_subscribers``): they take no sample before their readers matched,
    so the sensor readers the plant counts imply them."""

    sensor_readers: int
    truth_readers: int
    commanders: int

    def ready(self, node, has_profile: bool) -> bool:
        """Whether the peers `node` (`PlantNodeParams`) awaits are there (a thrust writer too,
        unless a profile drives)."""
        return (self.sensor_readers >= node.wait_for_subscribers and (has_profile or self.commanders >= 1)
                and self.truth_readers >= node.wait_for_truth_subscribers)

    def describe(self, node) -> str:
        return (f'{self.sensor_readers} of {node.wait_for_subscribers} sensor subscribers, {self.truth_readers} of '
                f'{node.wait_for_truth_subscribers} truth subscribers, {self.commanders} thrust publishers')


class PlantReport:
    """The plant's statuses and loop figures, from its simulator and the pure parts of its loop.

    Parameters
    ----------
    sim
        The `PlantSimulator`.
    commands, scheduler, figures
        The node's `CommandSupervisor`, `StepScheduler` and `LoopFigures`.

    """

    def __init__(self, sim, commands: CommandSupervisor, scheduler: StepScheduler, figures: LoopFigures) -> None:
        self.sim, self.commands, self.scheduler, self.figures = sim, commands, scheduler, figures
        self._window = (0, 0, 0.0)  # steady ns, tick and sim time where the reporting window started

    def new_window(self, now_ns: int) -> None:
        """A new window for the rates and the rejected/clamped counts."""
        self._window = (now_ns, self.sim.ticks, self.sim.time)
        self.commands.new_window()

    def rates(self, now_ns: int) -> tuple[float, float, float]:
        """Wall seconds of the window, steps per wall second and sim over wall speed in it."""
        start_ns, tick, sim_time = self._window
        wall = max((now_ns - start_ns) * 1e-9, 1e-9)
        return wall, (self.sim.ticks - tick) / wall, (self.sim.time - sim_time) / wall

    def health(self, state: str, run, node, now_ns: int, incompatible_qos: int) -> tuple[int, str]:
        """(level, message) of the simulation status."""
        wall, step_rate, _ = self.rates(now_ns)
        return simulation_health(state=state, failure=self.sim.failure, run=run, node=node,
                                 lockstep_timeouts=self.scheduler.lockstep_timeouts, wall=wall, step_rate=step_rate,
                                 deployed=self.sim.deployed, incompatible_qos=incompatible_qos)

    def levels(self, state: str, run, node, now_ns: int, incompatible_qos: int) -> tuple[int, int]:
        """The levels of the simulation and command statuses."""
        return self.health(state, run, node, now_ns, incompatible_qos)[0], self.commands.health(self.sim.time)[0]

    def statuses(self, state: str, run, node, now_ns: int, incompatible_qos: int) -> list[tuple]:
        """(level, name, message, values) of the simulation and the command status."""
        sim, latency = self.sim, self.figures.latency
        _, step_rate, rtf_achieved = self.rates(now_ns)
        simulation = [
            ('state', state), ('sim_time_s', f'{sim.time:.6f}'), ('ticks', str(sim.ticks)),
            ('rate_hz', f'{run.rate:g}'), ('step_rate_hz', f'{step_rate:.1f}'),
            ('real_time_factor', f'{node.real_time_factor:g}'), ('real_time_factor_achieved', f'{rtf_achieved:.3f}'),
            ('lag_events', str(self.scheduler.lag_events)), ('deployed', _bool(sim.deployed)),
            ('failure', sim.failure or ''), ('incompatible_qos', str(incompatible_qos))]
        command = [
            *self.commands.values(sim.time, sim.thrust_command, sim.model.drive_held),
            ('samples_published', str(self.figures.published)), ('samples_answered', str(latency.count)),
            ('latency_p50_ms', f'{latency.quantile(0.5):.3f}'), ('latency_p99_ms', f'{latency.quantile(0.99):.3f}')]
        level, message = self.health(state, run, node, now_ns, incompatible_qos)
        command_level, command_message = self.commands.health(sim.time)
        return [(level, PLANT_SIMULATION_STATUS, message, simulation),
                (command_level, PLANT_COMMAND_STATUS, command_message, command)]

    def loop_metrics(self, state: str, run, node, now_ns: int) -> dict:
        """The loop's figures: samples out and answered, latency sample -> command (steady clock)."""
        commands, scheduler = self.commands, self.scheduler
        return {**self.figures.summary(now_ns), 'commands_received': commands.received,
                'commands_rejected': commands.rejected, 'sim_time_s': self.sim.time, 'rate_hz': run.rate,
                'lockstep': node.lockstep, 'lockstep_timeouts': scheduler.lockstep_timeouts,
                'stale_events': commands.stale_events, 'lag_events': scheduler.lag_events, 'state': state}


def simulation_health(*, state: str, failure: str | None, run, node, lockstep_timeouts: int, wall: float,
                      step_rate: float, deployed: bool, incompatible_qos: int) -> tuple[int, str]:
    """(level, message) of the simulation status.

    Parameters
    ----------
    state
        running, finished, failed or what the plant waits for.
    failure
        The plant's failure, if any.
    run, node
        The scene's run (rate, duration) and the node's parameters (real_time_factor, lockstep).
    lockstep_timeouts
        Answers later than command_timeout in lockstep.
    wall, step_rate
        Wall seconds of the reporting window and the steps per second in it.
    deployed
        Whether the travel is complete.
    incompatible_qos
        Peers whose QoS cannot match.

    """
    target = run.rate * node.real_time_factor
    level, message = OK, 'running'
    if state == 'failed':
        level, message = ERROR, f'plant failed: {failure}; stepping stopped'
    elif state == 'finished':
        message = f'finished: duration {run.duration:g} s reached, stepping stopped'
    elif state != 'running':
        message = state
    elif node.lockstep:
        message = f'lockstep ({lockstep_timeouts} answers late past command_timeout)'
    elif node.real_time_factor == 0.0:
        message = 'running free (real_time_factor 0)'
    elif wall > 0.5 and step_rate < 0.9 * target:
        level, message = WARN, f'behind real time: {step_rate:.0f} of {target:.0f} steps/s'
    if deployed and state != 'failed':
        message += '; deployed'
    return with_qos(level, message, incompatible_qos)
