"""The loop bench's in-process profile: what each node's step of the loop costs without DDS traffic.

The three nodes are built in this process on a reserved domain and their public steps called in
loop order (`PlantNode.step_once`, `StageDetectorNode.on_sensors`, `PreloadControllerNode.on_regime`
and `on_sensors`, `PlantNode.on_thrust`), timed per sample and profiled with cProfile; beside them
the pure `PlantSimulator.step` (+ sensors and truth), `StageDetector.update`,
`PreloadController.update`, and the (de)serialization of every message of a sample (what each
subscriber pays on top of its callback). The rate is the bench's default. docs/loop.md reads them.
"""
from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

from tdrive_control.interfaces import JOINT_NAMES, REGIME_STATUS, TRUTH_KEYS, TRUTH_STATUS

PROFILE_RATE = 250.0
SCENE = 'prototype'
SEED = 1


def profile(samples: int, work: Path) -> dict:
    """Per-sample time of each node's callbacks (in loop order, no DDS traffic), their cProfile
    top entries, the pure code's per-sample time, and the per-message (de)serialization cost."""
    import cProfile
    import pstats

    out: dict = {'samples': samples}
    with contextlib.suppress(Exception):
        out['pure'] = profile_pure(samples)
    try:
        out['serialization_us'] = profile_serialization()
    except Exception as error:  # noqa: BLE001
        out['serialization_error'] = f'{type(error).__name__}: {error}'
    try:
        import rclpy

        from tdrive_control.nodes.preload_controller import PreloadControllerNode
        from tdrive_control.nodes.stage_detector import StageDetectorNode
        from tdrive_sim.nodes.plant import PlantNode
        from tdrive_sim.orchestrate import reserved_domain_id
    except Exception as error:  # noqa: BLE001
        out['callbacks_error'] = f'cannot import the nodes: {type(error).__name__}: {error}'
        return out
    run_dir = work / 'profile'
    run_dir.mkdir(parents=True, exist_ok=True)
    from tdrive_sim.bench.loop import write_params_file

    _, params_file = write_params_file(run_dir, [f'rate={PROFILE_RATE!r}', f'duration={samples / PROFILE_RATE + 1.0!r}',
                                                 'real_time_factor=1.0', f'sensors.seed={SEED}'],
                                       run_dir / 'bag', run_dir / 'metrics.json')
    import yaml
    document = yaml.safe_load(params_file.read_text())
    # one process calling the callbacks in turn: nothing to wait for in the graph
    document['plant']['ros__parameters'].update({'wait_for_subscribers': 0, 'wait_for_truth_subscribers': 0,
                                                 'exit_when_done': False, 'metrics_file': ''})
    for node in ('stage_detector', 'preload_controller'):
        document[node]['ros__parameters']['wait_for_subscribers'] = 0
    params_file.write_text(yaml.safe_dump(document, sort_keys=False))
    with reserved_domain_id() as domain:
        context = rclpy.Context()
        rclpy.init(args=['profile', '--ros-args', '--params-file', str(params_file), '--log-level', 'warn'],
                   context=context,
                   domain_id=domain)
        nodes = []
        try:
            plant = PlantNode(context=context)
            detector = StageDetectorNode(context=context)
            controller = PreloadControllerNode(context=context)
            nodes = [plant, detector, controller]
            parts = {name: [] for name in ('plant', 'stage_detector', 'preload_controller', 'plant_on_thrust')}
            profilers = {name: cProfile.Profile() for name in ('plant', 'stage_detector', 'preload_controller')}
            pc = time.perf_counter_ns

            def one(profiled: bool) -> bool:
                def node(name: str):
                    """The node's profiler on for the block (a cProfile.Profile is a context manager)."""
                    return profilers[name] if profiled else contextlib.nullcontext()

                a = pc()
                with node('plant'):
                    ok = plant.step_once()
                b = pc()
                if not ok:
                    return False
                with node('stage_detector'):
                    detector.on_sensors(plant.messages.joint)
                c = pc()
                with node('preload_controller'):
                    controller.on_regime(detector.regime_msg)
                    controller.on_sensors(plant.messages.joint)
                d = pc()
                with node('plant'):
                    plant.on_thrust(controller.thrust_msg)
                e = pc()
                if not profiled:
                    parts['plant'].append(b - a + e - d)
                    parts['stage_detector'].append(c - b)
                    parts['preload_controller'].append(d - c)
                    parts['plant_on_thrust'].append(e - d)
                return True

            timed = 0
            for _ in range(samples):
                if not one(False):
                    break
                timed += 1
            for _ in range(min(samples, 1000)):
                if not one(True):
                    break
            held = getattr(controller, 'held', None)
            # /clock: every node on sim time handles each of the plant's /clock messages (rclpy's TimeSource)
            from rosgraph_msgs.msg import Clock as ClockMsg
            clock_times = []
            source = getattr(controller, '_time_source', None)
            if source is not None:
                msg = ClockMsg()
                for k in range(min(samples, 2000)):
                    msg.clock.sec, msg.clock.nanosec = 0, k * 1000
                    a = pc()
                    source.clock_callback(msg)
                    clock_times.append(pc() - a)
            out['callbacks'] = {
                'timed_samples': timed,
                'us_per_sample': {name: _stats_us(values) for name, values in parts.items()},
                'clock_callback_us': _stats_us(clock_times),
                'controller_held': held,
                'note': 'plant = step_once + on_thrust; detector = on_sensors '
                        '(update + publish regime); controller = on_regime + on_sensors (update + publish '
                        'thrust); messages passed as objects: no deserialization (see serialization_us)',
            }
            top = {}
            for name, prof in profilers.items():
                stats = pstats.Stats(prof)
                total = stats.total_tt or 1e-12
                rows = sorted(((key, value) for key, value in stats.stats.items()), key=lambda kv: -kv[1][2])[:8]
                top[name] = [{'function': f'{Path(k[0]).name}:{k[1]}({k[2]})', 'calls': v[1],
                              'tottime_share': round(v[2] / total, 3)} for k, v in rows]
            out['cprofile_top_tottime'] = top
        except Exception as error:  # noqa: BLE001 - the nodes' internals changed: say so, keep the rest
            out['callbacks_error'] = f'{type(error).__name__}: {error}'
        finally:
            for node in nodes:
                with contextlib.suppress(Exception):
                    node.destroy_node()
            rclpy.try_shutdown(context=context)
            with contextlib.suppress(Exception):
                context.destroy()
    return out


def _stats_us(values_ns: list[int]) -> dict:
    if not values_ns:
        return {'median': math.nan, 'mean': math.nan, 'p99': math.nan}
    ordered = sorted(values_ns)
    n = len(ordered)
    return {'median': ordered[n // 2] * 1e-3, 'mean': sum(ordered) / n * 1e-3,
            'p99': ordered[min(int(0.99 * n), n - 1)] * 1e-3}


def profile_pure(samples: int) -> dict:
    """The pure per-sample work of the closed loop, as `tdrive sim` runs it."""
    from tdrive_control.controller import ControlInput, PreloadController
    from tdrive_control.detector import Reading, StageDetector
    from tdrive_sim.offline import controller_params, detector_params, simulator_for
    from tdrive_sim.scene import load_scene

    scene = load_scene(SCENE, [f'rate={PROFILE_RATE!r}', f'duration={samples / PROFILE_RATE + 1.0!r}'])
    sim = simulator_for(scene)
    detector, controller = StageDetector(detector_params(scene)), PreloadController(controller_params(scene))
    parts: dict[str, list[int]] = {'PlantSimulator.step': [], 'sensors+truth': [], 'StageDetector.update': [],
                                   'PreloadController.update': []}
    pc = time.perf_counter_ns
    command = 0.0
    for _ in range(samples):
        a = pc()
        sim.step(command)
        b = pc()
        sim.truth()
        s = sim.sensors()
        c = pc()
        detection = detector.update(Reading(s.stamp, s.axial_velocity, s.wheel_velocity, s.arm_angle, s.embedment,
                                            s.preload))
        d = pc()
        command = controller.update(ControlInput(s.stamp, detection.regime, s.axial_position, s.axial_velocity,
                                                 s.arm_angle, s.embedment, s.preload)).thrust
        e = pc()
        for name, dt in zip(parts, (b - a, c - b, d - c, e - d)):
            parts[name].append(dt)
    return {name: _stats_us(values) for name, values in parts.items()}


def profile_serialization(repeats: int = 2000) -> dict:
    """µs per message to serialize (publish) and deserialize (take) each message of one sample."""
    from rclpy.serialization import deserialize_message, serialize_message

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import JointState

    joint = JointState(name=list(JOINT_NAMES), position=[0.1] * 5, velocity=[0.2] * 5, effort=[0.3] * 5)
    truth = DiagnosticArray(status=[DiagnosticStatus(name=TRUTH_STATUS, message='steady_rolling', values=[
        KeyValue(key=k, value=repr(0.123456789012345)) for k in TRUTH_KEYS])])
    from tdrive_control.detector import REGIME_FEATURE_SETS

    def regime(features: str) -> DiagnosticArray:
        return DiagnosticArray(status=[DiagnosticStatus(name=REGIME_STATUS, message='steady_rolling', values=[
            KeyValue(key=k, value=repr(0.123456789012345))
            for k in ('stage', 'confidence', *REGIME_FEATURE_SETS[features])])])

    # the regime as the detector sends it by default, and with its decision features (`features: decision`)
    messages = {'sensors (JointState)': joint, 'truth (DiagnosticArray)': truth, 'clock (Clock)': ClockMsg(),
                'regime (DiagnosticArray)': regime('identification'),
                'regime, features: decision (DiagnosticArray)': regime('decision'),
                'thrust_cmd (WrenchStamped)': WrenchStamped()}
    out = {}
    for label, msg in messages.items():
        kind = type(msg)
        data = serialize_message(msg)
        started = time.perf_counter()
        for _ in range(repeats):
            serialize_message(msg)
        ser = (time.perf_counter() - started) / repeats * 1e6
        started = time.perf_counter()
        for _ in range(repeats):
            deserialize_message(data, kind)
        de = (time.perf_counter() - started) / repeats * 1e6
        out[label] = {'serialize': ser, 'deserialize': de, 'bytes': len(data)}
    return out
