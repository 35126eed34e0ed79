"""The closed loop in one process, without ROS: `tdrive sim`, the sweeps, the tests.

Each control tick: the plant steps with the last thrust command (zero-order hold), the sensors are
read, the stage detector classifies the sample, and the preload controller computes the next thrust
from the detected regime and the readings - the same pure objects the ROS nodes wrap. The loop can
also run the scene's open-loop thrust profile, take the regime from the plant's truth instead of the
detector (to separate the controller's performance from the detector's), or a constant-preload
baseline.
"""
from __future__ import annotations

import sys
import time
from typing import Callable

import numpy as np

from tdrive_control.controller import ControlInput, ControllerParams, PreloadController
from tdrive_control.detector import DetectorParams, Reading, StageDetector
from tdrive_control.model.regimes import REGIMES
from tdrive_control.parameters import ParameterError, build
from tdrive_sim.baselines import ConstantPreloadController
from tdrive_sim.physics.simulator import PlantSimulator
from tdrive_sim.scene import Scene
from tdrive_sim.summary import RunRecord, summarize

MODES = ('closed-loop', 'open-loop')
REGIME_SOURCES = ('detector', 'truth')
DETECTOR_NODE, CONTROLLER_NODE = 'stage_detector', 'preload_controller'
TRUTH_COLUMNS = ('t', 'position', 'velocity', 'preload', 'embedment', 'thrust_command', 'normal_force', 'traction',
                 'mu', 'wheel_velocity', 'measured_preload', 'step_fraction',
                 'true_regime', 'detected_regime', 'true_stage', 'torque_saturated')
"""What the record keeps of each tick: the per-sample columns, then the four per-sample labels."""
CONTROL_COLUMNS = ('preload_target', 'friction_ratio', 'demand_ratio', 'contact_modulus')
"""The controller's per-sample columns (zero in open loop)."""
TICK_PARTS = ('plant_step', 'truth', 'sensors', 'detector', 'controller', 'loop')
"""The parts of a tick the summary's `tick_us` times (wall microseconds a tick, `loop`: the record)."""


def simulator_for(scene: Scene) -> PlantSimulator:
    run = scene.run
    return PlantSimulator(scene.plant, scene.sensors, period=run.period, integrator=run.integrator,
                          substeps=run.substeps)


def detector_params(scene: Scene) -> DetectorParams:
    return build(DetectorParams, scene.node_values(DETECTOR_NODE), prefix=f'{DETECTOR_NODE}.')


def controller_params(scene: Scene, **changes) -> ControllerParams:
    values = scene.node_values(CONTROLLER_NODE)
    values.update(changes)
    return build(ControllerParams, values, prefix=f'{CONTROLLER_NODE}.')


def run_scene(scene: Scene, progress: Callable[[float], None] | None = None, *, mode: str | None = None,
              regime_source: str = 'detector', constant_preload: float | None = None) -> tuple[dict, RunRecord]:
    """Run a scene to its duration (or until the plant fails); the summary and the record.

    constant_preload: a baseline that holds this preload target in every regime (N).
    """
    mode = scene.run.control if mode is None else mode
    if mode not in MODES:
        raise ParameterError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    if regime_source not in REGIME_SOURCES:
        raise ParameterError(f"regime_source: must be one of {', '.join(REGIME_SOURCES)}, got {regime_source!r}")
    sim = simulator_for(scene)
    detector = StageDetector(detector_params(scene))
    if constant_preload is None:
        controller = PreloadController(controller_params(scene))
    else:
        controller = ConstantPreloadController(constant_preload, controller_params(scene, adapt=False))
    n = int(round(scene.run.duration * scene.run.rate))
    # one tuple a tick (TRUTH_COLUMNS, then CONTROL_COLUMNS in closed loop), made arrays at the end:
    # a tuple costs a tenth of sixteen writes into numpy arrays
    truth_rows, control_rows = [], []
    held = 0
    command = 0.0
    closed_loop, open_loop, from_detector = mode == 'closed-loop', mode == 'open-loop', regime_source == 'detector'
    started = time.perf_counter()
    report_every = max(n // 20, 1)
    clock = time.perf_counter
    spent = dict.fromkeys(TICK_PARTS, 0.0)  # seconds in each part of the tick, for tick_us
    for k in range(n):
        t0 = clock()
        if open_loop:
            command = scene.run.open_loop_thrust(sim.time)
        sim.step(command)
        if sim.failure:
            break
        t1 = clock()
        truth = sim.truth()
        t2 = clock()
        sample = sim.sensors()
        t3 = clock()
        detection = detector.update(Reading(sample.stamp, sample.axial_velocity, sample.wheel_velocity,
                                            sample.arm_angle, sample.embedment, sample.preload))
        t4 = clock()
        if closed_loop:
            out = controller.update(ControlInput(sample.stamp, detection.regime if from_detector else truth.regime,
                                                 sample.axial_position, sample.axial_velocity, sample.arm_angle,
                                                 sample.embedment, sample.preload, sample.wheel_velocity,
                                                 detection.features['device_modulus']))
            command = out.thrust
            held += out.status.held
            control_rows.append((out.preload_target, out.estimate.friction_ratio, out.estimate.demand_ratio,
                                 out.contact_modulus))
        t5 = clock()
        truth_rows.append((truth.stamp, truth.position, truth.velocity, truth.preload, truth.embedment, command,
                           truth.normal_force, truth.traction, truth.mu, sample.wheel_velocity, sample.preload,
                           sim.observation().contact.step_fraction,  # the truth's step share
                           truth.regime.index, detection.regime.index, truth.stage, truth.torque_saturated))
        if progress is not None and k % report_every == 0:
            progress(k / n)
        spent['plant_step'] += t1 - t0
        spent['truth'] += t2 - t1
        spent['sensors'] += t3 - t2
        spent['detector'] += t4 - t3
        spent['controller'] += t5 - t4
        spent['loop'] += clock() - t5
    count = len(truth_rows)
    table = np.array(truth_rows, dtype=float).reshape(count, len(TRUTH_COLUMNS))
    columns = {name: table[:, j].copy() for j, name in enumerate(TRUTH_COLUMNS[:-4])}
    regime, detected, stage = (table[:, j].astype(np.int8) for j in range(-4, -1))
    saturated = table[:, -1].astype(bool)
    control = np.array(control_rows, dtype=float).reshape(len(control_rows), len(CONTROL_COLUMNS))
    columns.update({name: control[:, j].copy() if closed_loop else np.zeros(count)
                    for j, name in enumerate(CONTROL_COLUMNS)})
    wall = time.perf_counter() - started
    plant = scene.plant
    record = RunRecord(t=columns['t'], position=columns['position'], velocity=columns['velocity'],
                       preload=columns['preload'], embedment=columns['embedment'],
                       thrust_command=columns['thrust_command'],
                       true_regime=regime, true_stage=stage, torque_saturated=saturated,
                       detected_regime=detected, drive_speed=plant.drive_speed, drive_start=plant.drive_start,
                       travel=plant.travel, failure=sim.failure,
                       extra={'mode': mode if constant_preload is None else f'constant preload {constant_preload:g} N',
                              'regime_source': regime_source, 'integrator': scene.run.integrator,
                              'rate_hz': scene.run.rate, 'rhs_calls': sim.rhs_calls, 'jacobians': sim.stepper.jacobians,
                              'step_splits': sim.stepper.splits, 'held_commands': held,
                              'tick_us': {part: round(seconds / max(count, 1) * 1e6, 2)
                                          for part, seconds in spent.items()}})
    record.columns = columns
    return summarize(record, scene.name, wall), record


def stderr_progress(label: str) -> Callable[[float], None]:
    def show(fraction: float) -> None:
        print(f'\r{label}: {fraction:5.0%}', end='', file=sys.stderr, flush=True)
    return show


__all__ = ['MODES', 'REGIME_SOURCES', 'REGIMES', 'run_scene', 'simulator_for', 'stderr_progress']
