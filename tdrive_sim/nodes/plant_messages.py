"""The plant's outgoing messages, made once and written in place every step (no rclpy node here).

`PlantMessages` holds one sensor JointState (`JOINT_NAMES`; position, velocity and effort always
five entries, NaN where a joint has no such quantity), one truth DiagnosticArray (status
`TRUTH_STATUS`, values `TRUTH_KEYS`) and one /clock message. Publishing serializes at once, so the
same objects serve every step; the JointState's arrays are its own array('d') fields, written by
index (assigning a list would re-validate every element).
"""
from __future__ import annotations

import math
from array import array

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tdrive_control.interfaces import JOINT_NAMES, SIM_HARDWARE_ID, TRUTH_KEYS, TRUTH_STATUS
from tdrive_control.nodes.stamps import time_from_seconds
from tdrive_sim.plant_loop import truth_values


class PlantMessages:
    """The sensor, truth and clock messages of the plant, rewritten for each sample."""

    def __init__(self) -> None:
        nan = math.nan
        self.joint = JointState(name=list(JOINT_NAMES), position=array('d', [0.0, 0.0, 0.0, 0.0, nan]),
                                velocity=array('d', [0.0, 0.0, nan, nan, nan]),
                                effort=array('d', [nan, nan, nan, nan, 0.0]))
        self._truth_values = [KeyValue(key=key) for key in TRUTH_KEYS]
        self._truth_status = DiagnosticStatus(level=DiagnosticStatus.OK, name=TRUTH_STATUS,
                                              hardware_id=SIM_HARDWARE_ID, values=self._truth_values)
        self.truth = DiagnosticArray(status=[self._truth_status])
        self.clock = Clock()

    def write_sensors(self, sample) -> Time:
        """Write one sensor sample (and the /clock message) in place; their stamp."""
        stamp = time_from_seconds(sample.stamp)
        joint = self.joint
        joint.header.stamp = stamp
        position, velocity = joint.position, joint.velocity
        position[0], position[1], position[2], position[3] = (sample.axial_position, sample.wheel_position,
                                                              sample.arm_angle, sample.embedment)
        velocity[0], velocity[1] = sample.axial_velocity, sample.wheel_velocity
        joint.effort[4] = sample.preload
        self.clock.clock = stamp
        return stamp

    def write_truth(self, truth, stamp: Time) -> None:
        """Write the truth of the sample stamped `stamp` in place."""
        self.truth.header.stamp = stamp
        self._truth_status.message = truth.regime.value
        for item, value in zip(self._truth_values, truth_values(truth)):
            item.value = value
