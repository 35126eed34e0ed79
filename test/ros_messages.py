"""Reading the stack's messages in tests: diagnostic statuses, their values and levels, joints by
name, and parameter overrides typed as the nodes declare them."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState


def level(status: DiagnosticStatus) -> int:
    """A status level as an int (rclpy gives a byte)."""
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def values_of(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def joint(msg: JointState, name: str, field: str) -> float:
    """A joint's `field` (position, velocity, effort) by joint NAME."""
    return float(getattr(msg, field)[list(msg.name).index(name)])


def overrides(**values) -> list[Parameter]:
    """Parameter overrides, ``sensors__noise`` for ``sensors.noise``; an empty list is typed
    double[] (rclpy would guess byte[])."""
    out = []
    for name, value in values.items():
        name = name.replace('__', '.')
        if isinstance(value, list) and not value:
            out.append(Parameter(name, Parameter.Type.DOUBLE_ARRAY, []))
        else:
            out.append(Parameter(name, value=value))
    return out
