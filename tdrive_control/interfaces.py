"""The names the stack's nodes, bags and reports agree on, without rclpy (docs/design.md, "Topics").

Topic names and their message types, the sensor sample's joints, the truth status's keys, and the
names and hardware ids of the diagnostic statuses. The QoS profiles are ROS objects and live in
`tdrive_control.nodes.qos`; stamps are converted by `tdrive_control.nodes.stamps`.
"""
from __future__ import annotations

SENSORS_TOPIC = 'tdrive/sensors'
REGIME_TOPIC = 'tdrive/regime'
THRUST_TOPIC = 'tdrive/thrust_cmd'
ESTIMATE_TOPIC = 'tdrive/estimate'
TRUTH_TOPIC = 'tdrive/sim/truth'
CLOCK_TOPIC = '/clock'
DIAGNOSTICS_TOPIC = '/diagnostics'

TOPIC_TYPES = {
    SENSORS_TOPIC: 'sensor_msgs/msg/JointState',
    REGIME_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    THRUST_TOPIC: 'geometry_msgs/msg/WrenchStamped',
    ESTIMATE_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    TRUTH_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    CLOCK_TOPIC: 'rosgraph_msgs/msg/Clock',
    DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
}
"""Every topic of the stack and its message type (rosbag2's spelling)."""

JOINT_NAMES = ('axial', 'wheel', 'arm', 'embedment', 'preload')
"""The joints of a sensor sample, in the plant's order (readers look them up by name)."""

TRUTH_STATUS = 'tdrive/sim/truth'
TRUTH_KEYS = ('stage', 'position', 'velocity', 'preload', 'normal_force', 'traction', 'mu', 'thrust',
              'embedment', 'torque_saturated')
"""The values of the truth status, in order; all but stage and torque_saturated are floats."""
TRUTH_FLOAT_KEYS = TRUTH_KEYS[1:-1]

REGIME_STATUS = 'tdrive/regime'
IDENTIFICATION_KEYS = ('device_modulus', 'damping_time')
"""Regime values always carried: what the detector identified of the device (E* in Pa, tau_c in s)."""
ESTIMATE_STATUS = 'tdrive/estimate'
ESTIMATE_KEYS = ('friction_ratio', 'friction_source', 'demand_ratio', 'demand_source', 'contact_modulus',
                 'traction', 'utilisation', 'age', 'grip_limits')
"""The values of the controller's estimate status, in order (sources are 'model' or 'estimated')."""
THRUST_FRAME_ID = 'tdrive_preload'
HARDWARE_ID = 'tdrive'
"""hardware_id of the control nodes' statuses."""
SIM_HARDWARE_ID = 'tdrive_sim'
"""hardware_id of the plant's and the recorder's statuses."""

PLANT_SIMULATION_STATUS = 'plant: simulation'
PLANT_COMMAND_STATUS = 'plant: thrust command'
SAMPLES_PUBLISHED_KEY = 'samples_published'
"""The key under which the plant's command status counts the sensor samples it published."""


def sensors_status(node_name: str) -> str:
    """The name of a control node's sensor-input status: '<node_name>: sensors'."""
    return f'{node_name}: sensors'


def command_status(node_name: str) -> str:
    """The name of the preload controller's thrust-command status: '<node_name>: thrust command'."""
    return f'{node_name}: thrust command'
