"""The closed loop in one process, without ROS: `tdrive sim`, the sweeps, the tests.

Until the detector and controller run here, the thrust is the scene's open-loop profile.
"""
from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.scene import Scene
from tdrive_sim.summary import RunRecord, summarize


def simulator_for(scene: Scene) -> PlantSimulator:
    run = scene.run
    return PlantSimulator(scene.plant, scene.sensors, period=run.period, integrator=run.integrator,
                          substeps=run.substeps)


def run_scene(scene: Scene, progress: Callable[[float], None] | None = None) -> tuple[dict, RunRecord]:
    """Run a scene to its duration (or until the plant fails); the summary and the record."""
    sim = simulator_for(scene)
    n = int(round(scene.run.duration * scene.run.rate))
    columns = {name: np.zeros(n) for name in ('t', 'position', 'velocity', 'preload', 'embedment', 'thrust_command')}
    regime = np.zeros(n, dtype=np.int8)
    stage = np.zeros(n, dtype=np.int8)
    saturated = np.zeros(n, dtype=bool)
    started = time.perf_counter()
    count = 0
    report_every = max(n // 20, 1)
    for k in range(n):
        command = scene.run.open_loop_thrust(sim.time)
        sim.step(command)
        if sim.failure:
            break
        truth = sim.truth()
        columns['t'][k] = truth.stamp
        columns['position'][k] = truth.position
        columns['velocity'][k] = truth.velocity
        columns['preload'][k] = truth.preload
        columns['embedment'][k] = truth.embedment
        columns['thrust_command'][k] = command
        regime[k] = truth.regime.index
        stage[k] = truth.stage
        saturated[k] = truth.torque_saturated
        count = k + 1
        if progress is not None and k % report_every == 0:
            progress(k / n)
    wall = time.perf_counter() - started
    plant = scene.plant
    record = RunRecord(**{name: values[:count] for name, values in columns.items()}, true_regime=regime[:count],
                       true_stage=stage[:count], torque_saturated=saturated[:count], drive_speed=plant.drive_speed,
                       drive_start=plant.drive_start, travel=plant.travel, failure=sim.failure,
                       extra={'integrator': scene.run.integrator, 'rate_hz': scene.run.rate,
                              'rhs_calls': sim.rhs_calls, 'jacobians': sim.ros2.jacobians,
                              'step_splits': sim.ros2.splits})
    return summarize(record, scene.name, wall), record


def stderr_progress(label: str) -> Callable[[float], None]:
    def show(fraction: float) -> None:
        print(f'\r{label}: {fraction:5.0%}', end='', file=sys.stderr, flush=True)
    return show
