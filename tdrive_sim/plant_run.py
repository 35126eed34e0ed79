"""One run of the plant node, pure (no rclpy): the simulator with the parts of its loop, and their decisions.

`PlantRun` builds the `PlantSimulator`, `CommandSupervisor`, `StepScheduler`, `LoopFigures` and
`PlantReport` of `tdrive_sim.plant_loop` from the node's parameters (the scene's and its own
`PlantNodeParams`), and says what the node does
next: the thrust of a step (and whether the drive stops), what a thrust command changes (and
whether the next step is due now, in lockstep), when /clock goes out, whether an exit waits for the
last answer. It returns the lines to log; the node logs and publishes them. Times are integer
nanoseconds of the steady clock, or seconds of sim time where named so (docs/design.md, "The plant").
"""
from __future__ import annotations

import json
from pathlib import Path

from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorParams
from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.plant_loop import (CommandSupervisor, GraphCounts, LoopFigures, PlantNodeParams, PlantReport,
                                   StepScheduler, Verdict, sensor_model_for)
from tdrive_sim.scene import RunParams

FREE_RUN_STEPS = 1
"""Steps per call of the free-running timer (1: the executor serves other work between every step)."""


class PlantRun:
    """The plant's simulator and loop for one run.

    Parameters
    ----------
    plant, run, node, sensors
        The node's parameter objects (`build_params`): the scene's device, run and sensors, and the
        node's own.

    """

    def __init__(self, plant: PlantParams, run: RunParams, node: PlantNodeParams, sensors: SensorParams) -> None:
        self.run, self.node, self.sensors = run, node, sensors
        self.sim = PlantSimulator(plant, sensors, period=run.period, integrator=run.integrator, substeps=run.substeps)
        self.end_tick = int(round(run.duration * run.rate))
        self.commands = CommandSupervisor(plant.thrust_max, node.command_timeout, bool(run.thrust_times))
        if not self.commands.has_profile:
            self.sim.hold_drive(True)  # no profile: zero thrust, drive stopped until the first command
        self.scheduler = StepScheduler(run.rate, node.real_time_factor)
        self.figures = LoopFigures()
        self.report = PlantReport(self.sim, self.commands, self.scheduler, self.figures)
        self.clock_every = max(1, round(node.clock_period * run.rate))
        """Steps between /clock messages."""

    def start_note(self) -> str:
        """The log line of the run's start."""
        run, rtf = self.run, self.node.real_time_factor
        return (f'stepping {run.integrator} at {run.rate:g} Hz for {run.duration:g} s of sim time, '
                f'real_time_factor {rtf:g}{" (free run)" if rtf == 0 else ""}; '
                'thrust before the first command: '
                + ('the open-loop profile' if self.commands.has_profile else '0 N, drive held'))

    def set_params(self, node: PlantNodeParams, sensors: SensorParams) -> bool:
        """An accepted run-time change (only `MUTABLE` parameters change, none of `RunParams`); True when
        the pace changed."""
        old, self.node = self.node, node
        self.commands.command_timeout = node.command_timeout
        if sensors != self.sensors:
            self.sensors = sensors
            self.sim.sensor_model = sensor_model_for(sensors, self.sim.sensor_model)
        return node.real_time_factor != old.real_time_factor

    def graph_ready(self, counts: GraphCounts) -> bool:
        """Whether the awaited peers are in the graph (a thrust writer too, unless a profile drives)."""
        return counts.ready(self.node, self.commands.has_profile)

    def thrust_for_step(self) -> tuple[float, bool | None, str]:
        """The thrust to hold over the next step; the new stale state of the commands if it changed
        (stale: the drive stops; back: it resumes), else None; and the log line of that change."""
        sim, commands = self.sim, self.commands
        thrust, stale = commands.thrust(sim.time, self.run.open_loop_thrust)
        if stale is None:
            return thrust, None, ''
        sim.hold_drive(stale)
        return thrust, stale, commands.stale_note(sim.time) if stale else 'thrust commands are back: drive resumed'

    def restart_pace(self, now_ns: int) -> float:
        """Anchor the pacing and the reporting window at `now_ns`; the stepping timer's period (s)."""
        self.scheduler.restart(now_ns, self.sim.ticks, self.node.real_time_factor)
        self.report.new_window(now_ns)  # the achieved rate is measured from here
        return self.scheduler.timer_period()

    def steps_due(self, now_ns: int) -> int:
        """The steps the stepping timer takes now: those due in real time, `FREE_RUN_STEPS` running free."""
        scheduler = self.scheduler
        return FREE_RUN_STEPS if scheduler.real_time_factor == 0.0 else scheduler.due(now_ns, self.sim.ticks)

    @property
    def finished(self) -> bool:
        """Whether the run's duration is reached."""
        return self.sim.ticks >= self.end_tick

    def clock_due(self) -> bool:
        """Whether the sample just made gets a /clock message (every `clock_every` steps, and the last)."""
        return self.sim.ticks % self.clock_every == 0 or self.finished

    def sent(self, key: int, stamp: float, now_ns: int, awaiting: bool) -> None:
        """The sample stamped `key` (ns; `stamp` in s) went out; `awaiting`: the next step waits for its answer."""
        self.figures.sent(key, now_ns)
        if awaiting:
            self.scheduler.await_answer(stamp, now_ns)

    def take_command(self, value: float, stamp: float, key: int, now_ns: int) -> tuple[Verdict, str, bool]:
        """A thrust command of `value` N answering the sample stamped `stamp` (s; `key` in ns).

        Returns
        -------
        tuple
            Its `Verdict`; the log line of the first command applied ('' for the others); and
            whether it answers the sample lockstep awaits, so that the next step is due now.

        """
        verdict = self.commands.take(value, stamp, self.sim.time)
        if verdict.applied is None:
            return verdict, '', False
        note = ''
        if verdict.first:
            has_profile = self.commands.has_profile
            note = 'first thrust command: following the commands' + (' (open-loop profile ends)' if has_profile
                                                                     else '; drive released')
            if not has_profile:
                self.sim.hold_drive(False)
        self.figures.answered(key, now_ns)
        return verdict, note, self.scheduler.answered(stamp, self.run.period)

    def stop(self, state: str, now_ns: int) -> bool:
        """Stepping ended in `state` at `now_ns`; True when an exit should wait for the answer to the
        last sample, which is on its way (else it would count as lost for no fault of the loop)."""
        self.figures.stopped_ns = now_ns
        self.scheduler.awaiting = None
        return state == 'finished' and self.commands.last_command is not None and self.figures.awaiting

    def levels(self, state: str, now_ns: int, incompatible_qos: int) -> tuple[int, int]:
        """`PlantReport.levels` under this run's parameters."""
        return self.report.levels(state, self.run, self.node, now_ns, incompatible_qos)

    def statuses(self, state: str, now_ns: int, incompatible_qos: int) -> list[tuple]:
        """`PlantReport.statuses` under this run's parameters."""
        return self.report.statuses(state, self.run, self.node, now_ns, incompatible_qos)

    def loop_metrics(self, state: str, now_ns: int) -> dict:
        """`PlantReport.loop_metrics` under this run's parameters."""
        return self.report.loop_metrics(state, self.run, self.node, now_ns)

    def write_metrics(self, state: str, now_ns: int) -> None:
        """The loop's figures (`loop_metrics`) as JSON to metrics_file, if one is set."""
        if self.node.metrics_file:
            Path(self.node.metrics_file).write_text(json.dumps(self.loop_metrics(state, now_ns), indent=2,
                                                               allow_nan=True))
