"""The `stage_detector` node: a thin rclpy shell over `tdrive_control.detector.StageDetector`.

Run it the standard way::

    ros2 run tdrive stage_detector --ros-args -p use_sim_time:=true [--params-file FILE]

Each sensor sample (joints read by name) is classified and answered with one regime message of the
same stamp on ``tdrive/regime``: status ``tdrive/regime``, message = the regime's name, level WARN
below `LOW_CONFIDENCE`, values ``stage``, ``confidence`` and the features of `REGIME_FEATURE_SETS` (by
default what the controller takes; ``features: all``, every one). A sample it cannot read is
skipped, counted and reported (WARN).
Parameters: the fields of `DetectorParams` and `DetectorNodeParams`, all changeable while running,
and `OutputWaitParams` (when to take the first sample, read-only).
Topics, QoS, the stale-input watchdog and the parameter handling: docs/design.md.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from tdrive_control.detector import REGIME_FEATURE_SETS, Detection, DetectorParams, Reading, StageDetector
from tdrive_control.health import WARN
from tdrive_control.interfaces import HARDWARE_ID, REGIME_STATUS, REGIME_TOPIC, SENSORS_TOPIC
from tdrive_control.nodes.control_node import ControlNode, fmt, read_joints, run_node
from tdrive_control.nodes.qos import LATCHED_STREAM_QOS
from tdrive_control.nodes.stamps import stamp_seconds
from tdrive_control.parameters import param

NODE_NAME = 'stage_detector'
LOW_CONFIDENCE = 0.6
"""Below this confidence a regime message has level WARN."""

DETECTOR_NEEDS = (('axial', 'velocity'), ('wheel', 'velocity'), ('arm', 'position'), ('embedment', 'position'),
                  ('preload', 'effort'))
"""The (joint, field) pairs a `Reading` is made of, in its field order after the stamp."""


@dataclass(frozen=True)
class DetectorNodeParams:
    """The node's own parameters (the detector's are `DetectorParams`)."""

    stale_timeout: float = param(0.1, 's', 1e-3, 60.0,
                                 'sensor input is stale after this long without a sample (steady wall-clock '
                                 'time, which runs on when sim time stops with the plant)')
    features: str = param('identification', '',
                          doc='the features tdrive/regime carries: identification (only what the controller '
                              'takes: device_modulus, damping_time), decision (also those the regime is decided '
                              'on) or all (every feature the detector computes); each value costs every reader',
                          choices=('identification', 'decision', 'all'))


# --- the stage detector ---------------------------------------------------------------------------

class StageDetectorNode(ControlNode):
    """Classifies every sensor sample; publishes tdrive/regime and /diagnostics."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, (DetectorParams, DetectorNodeParams), **kwargs)
        objects = self.parameters.objects
        self.detector = StageDetector(objects[DetectorParams])
        self.node_params: DetectorNodeParams = objects[DetectorNodeParams]
        self.stale_timeout = self.node_params.stale_timeout
        self.classified = 0
        self.skipped = 0
        self._window_skipped = 0
        self._last_skip = ''
        self.last_detection: Detection | None = None

        self._values: list[KeyValue] = []
        self._keys: tuple[str, ...] = ()
        self._status = DiagnosticStatus(name=REGIME_STATUS, hardware_id=HARDWARE_ID)
        self.regime_msg = DiagnosticArray(status=[self._status])

        self._regime_pub = self.create_publisher(DiagnosticArray, REGIME_TOPIC, LATCHED_STREAM_QOS,
                                                 event_callbacks=self.diagnostics.publisher_events())
        self.outputs = (self._regime_pub,)
        self._take_sensors(self._regime_pub, self.on_sensors)
        self._start_watchdog()
        self.get_logger().info(f'classifying {SENSORS_TOPIC} into {REGIME_TOPIC}; stale after '
                               f'{self.stale_timeout:g} s without a sample (wall clock)')

    def _on_parameters(self, objects: dict, changed: set) -> None:
        new = objects[DetectorParams]
        if new != self.detector.params:
            self.detector.set_params(new)  # the pure detector's run-time change: keeps what it learned
        self.node_params = objects[DetectorNodeParams]
        if self.node_params.stale_timeout != self.stale_timeout:
            self.stale_timeout = self.node_params.stale_timeout
            self._start_watchdog()

    def on_sensors(self, msg: JointState) -> None:
        """Classify one sensor sample and publish its regime (`regime_msg`, reused)."""
        self._note_arrival()
        values, problem = read_joints(msg, DETECTOR_NEEDS)
        if problem is not None:
            self._skip(problem)
            return
        stamp = msg.header.stamp
        detection = self.detector.update(Reading(stamp_seconds(stamp), *values))
        self.classified += 1
        self.last_detection = detection
        self._publish_regime(stamp, detection)

    def _skip(self, reason: str) -> None:
        self.skipped += 1
        self._window_skipped += 1
        self._last_skip = reason
        self.throttled_log.warning('sample skipped', f'sensor sample skipped: {reason}')
        if self._window_skipped == 1:
            self.diagnostics.publish_if_levels_changed()

    def _publish_regime(self, stamp, detection: Detection) -> None:
        status = self._status
        confidence = float(detection.confidence)
        status.level = DiagnosticStatus.WARN if confidence < LOW_CONFIDENCE else DiagnosticStatus.OK
        status.message = detection.regime.value
        features = detection.features
        names = REGIME_FEATURE_SETS.get(self.node_params.features) or tuple(features)
        keys = ('stage', 'confidence', *names)
        if keys != self._keys:  # the same keys every sample: the KeyValues are reused
            self._keys = keys
            self._values = [KeyValue(key=key) for key in keys]
            status.values = self._values
        values = self._values
        values[0].value = str(int(detection.stage))
        values[1].value = repr(confidence)
        for item, name in zip(values[2:], names):
            item.value = fmt(features[name])
        self.regime_msg.header.stamp = stamp
        self._regime_pub.publish(self.regime_msg)

    def _reset_window(self) -> None:
        self._window_skipped = 0

    def _statuses(self) -> list[DiagnosticStatus]:
        problem = None
        if self._window_skipped:
            problem = (WARN, f'{self._window_skipped} sample(s) skipped (last: {self._last_skip})')
        detection = self.last_detection
        values = [
            ('classified', str(self.classified)),
            (f'published:{REGIME_TOPIC}', str(self.classified)),  # the recorder's and the report's loss count
            ('skipped', str(self.skipped)),
            ('skipped_window', str(self._window_skipped)),
            ('last_skip', self._last_skip),
            ('regime', detection.regime.value if detection else ''),
            ('stage', str(detection.stage) if detection else ''),
            ('confidence', fmt(float(detection.confidence)) if detection else ''),
            ('last_stamp_s', f'{detection.stamp:.9f}' if detection else ''),
            ('steps_crossed', str(self.detector.steps_crossed)),
        ]
        return [self._input_status(values, problem)]


def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME,
        usage=f'{NODE_NAME} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive stage detector: classifies every tdrive/sensors sample into a friction\n'
                    'regime (docs/model.md, "Regimes and stages") and publishes it on tdrive/regime,\n'
                    'with /diagnostics.',
        epilog='Examples:\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p use_sim_time:=true\n'
               f'  ros2 run tdrive {NODE_NAME} --ros-args -p dwell_time:=0.005 -p stale_timeout:=0.5\n'
               f'Parameters, units and ranges: ros2 param describe /{NODE_NAME} NAME.\n'
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    return run_node(StageDetectorNode, build_arg_parser(), args)


if __name__ == '__main__':
    sys.exit(main())
