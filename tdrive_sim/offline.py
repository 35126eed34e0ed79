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
    names = ('t', 'position', 'velocity', 'preload', 'embedment', 'thrust_command', 'normal_force', 'traction',
             'mu', 'preload_target', 'wheel_velocity', 'measured_preload', 'step_fraction', 'friction_ratio',
             'demand_ratio', 'contact_modulus')
    columns = {name: np.zeros(n) for name in names}
    regime = np.zeros(n, dtype=np.int8)
    detected = np.zeros(n, dtype=np.int8)
    stage = np.zeros(n, dtype=np.int8)
    saturated = np.zeros(n, dtype=bool)
    held = 0
    command = 0.0
    started = time.perf_counter()
    count = 0
    report_every = max(n // 20, 1)
    for k in range(n):
        if mode == 'open-loop':
            command = scene.run.open_loop_thrust(sim.time)
        sim.step(command)
        if sim.failure:
            break
        truth = sim.truth()
        sample = sim.sensors()
        detection = detector.update(Reading(sample.stamp, sample.axial_velocity, sample.wheel_velocity,
                                            sample.arm_angle, sample.embedment, sample.preload))
        used_regime = detection.regime if regime_source == 'detector' else truth.regime
        if mode == 'closed-loop':
            out = controller.update(ControlInput(sample.stamp, used_regime, sample.axial_position,
                                                 sample.axial_velocity, sample.arm_angle, sample.embedment,
                                                 sample.preload, sample.wheel_velocity,
                                                 detection.features['device_modulus']))
            command = out.thrust
            held += out.status.held
            columns['preload_target'][k] = out.preload_target
            columns['friction_ratio'][k] = out.estimate.friction_ratio
            columns['demand_ratio'][k] = out.estimate.demand_ratio
            columns['contact_modulus'][k] = out.contact_modulus
        columns['t'][k] = truth.stamp
        columns['position'][k] = truth.position
        columns['velocity'][k] = truth.velocity
        columns['preload'][k] = truth.preload
        columns['embedment'][k] = truth.embedment
        columns['thrust_command'][k] = command
        columns['normal_force'][k] = truth.normal_force
        columns['traction'][k] = truth.traction
        columns['mu'][k] = truth.mu
        columns['wheel_velocity'][k] = sample.wheel_velocity
        columns['measured_preload'][k] = sample.preload
        columns['step_fraction'][k] = sim.observation().contact.step_fraction  # the truth's step share
        regime[k] = truth.regime.index
        detected[k] = detection.regime.index
        stage[k] = truth.stage
        saturated[k] = truth.torque_saturated
        count = k + 1
        if progress is not None and k % report_every == 0:
            progress(k / n)
    wall = time.perf_counter() - started
    plant = scene.plant
    record = RunRecord(t=columns['t'][:count], position=columns['position'][:count],
                       velocity=columns['velocity'][:count], preload=columns['preload'][:count],
                       embedment=columns['embedment'][:count], thrust_command=columns['thrust_command'][:count],
                       true_regime=regime[:count], true_stage=stage[:count], torque_saturated=saturated[:count],
                       detected_regime=detected[:count], drive_speed=plant.drive_speed, drive_start=plant.drive_start,
                       travel=plant.travel, failure=sim.failure,
                       extra={'mode': mode if constant_preload is None else f'constant preload {constant_preload:g} N',
                              'regime_source': regime_source, 'integrator': scene.run.integrator,
                              'rate_hz': scene.run.rate, 'rhs_calls': sim.rhs_calls, 'jacobians': sim.ros2.jacobians,
                              'step_splits': sim.ros2.splits, 'held_commands': held})
    record.columns = {name: values[:count] for name, values in columns.items()}
    return summarize(record, scene.name, wall), record


def stderr_progress(label: str) -> Callable[[float], None]:
    def show(fraction: float) -> None:
        print(f'\r{label}: {fraction:5.0%}', end='', file=sys.stderr, flush=True)
    return show


__all__ = ['MODES', 'REGIME_SOURCES', 'REGIMES', 'run_scene', 'simulator_for', 'stderr_progress']
