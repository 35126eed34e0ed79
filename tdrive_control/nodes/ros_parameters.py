"""Declared parameters (`tdrive_control.parameters.Declaration`) on the ROS side: the descriptor a
parameter keeps, its typed `Parameter`, and its value as the validator takes it. Shared by every
node's parameter handling (the control nodes' `ParameterBinding`, the plant's)."""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter

from tdrive_control.parameters import Declaration

ROS_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
             bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING,
             tuple: ParameterType.PARAMETER_DOUBLE_ARRAY}
PARAMETER_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
                   str: Parameter.Type.STRING, tuple: Parameter.Type.DOUBLE_ARRAY}


def describe(decl: Declaration) -> str:
    """A parameter's description: its doc, unit and allowed range."""
    unit = f' [{decl.unit}]' if decl.unit and decl.unit != '1' else ''
    return f'{decl.doc}{unit}; {decl.describe_range()}'


def final_descriptor(name: str, decl: Declaration, read_only: bool = False) -> ParameterDescriptor:
    """The descriptor a parameter keeps: static type, description, range or choices, read-only."""
    descriptor = ParameterDescriptor(name=name, type=ROS_TYPES[decl.kind], description=describe(decl),
                                     read_only=read_only)
    if decl.kind is float:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(decl.low), to_value=float(decl.high),
                                                              step=0.0)]
    elif decl.kind is int:
        descriptor.integer_range = [IntegerRange(from_value=int(decl.low), to_value=int(decl.high), step=1)]
    if decl.kind in (tuple, str) and (decl.choices or decl.kind is tuple):
        descriptor.additional_constraints = decl.describe_range()
    return descriptor


def typed_parameter(name: str, decl: Declaration, value: Any) -> Parameter:
    """A Parameter of the declared type: an int given for a double becomes a double, and a list is
    typed explicitly (rclpy would type an empty list as byte[])."""
    if decl.kind is tuple:
        value = [float(v) for v in value]
    return Parameter(name, PARAMETER_TYPES[decl.kind], value)


def parameter_value(parameter: Parameter, decl: Declaration) -> Any:
    """The Python value of a parameter, None when it has none; for a list parameter, no value is
    the empty list (rcl reads ``thrust_times: []`` in a params file as a parameter without a value)."""
    if parameter.type_ == Parameter.Type.NOT_SET:
        return () if decl.kind is tuple else None
    return parameter.value
