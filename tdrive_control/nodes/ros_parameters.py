"""Declared parameters (`tdrive_control.parameters.Declaration`) on the ROS side: the descriptor a
parameter keeps, its typed `Parameter`, and its value as the validator takes it. Shared by every
node's parameter handling (the control nodes' `ParameterBinding`, the plant's)."""
from __future__ import annotations

from typing import Any, Callable, Collection, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from tdrive_control.parameters import Declaration, ParameterError, build, declarations

ROS_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
             bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING,
             tuple: ParameterType.PARAMETER_DOUBLE_ARRAY, list: ParameterType.PARAMETER_STRING_ARRAY}
PARAMETER_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
                   str: Parameter.Type.STRING, tuple: Parameter.Type.DOUBLE_ARRAY, list: Parameter.Type.STRING_ARRAY}
"""By a declaration's `kind`: tuple is a list of numbers, list a list of names."""
ARRAY_KINDS = (tuple, list)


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
    if decl.kind in ARRAY_KINDS or (decl.kind is str and decl.choices):
        descriptor.additional_constraints = decl.describe_range()
    return descriptor


def typed_parameter(name: str, decl: Declaration, value: Any) -> Parameter:
    """A Parameter of the declared type: an int given for a double becomes a double, and a list is
    typed explicitly (rclpy would type an empty list as byte[])."""
    if decl.kind is tuple:
        value = [float(v) for v in value]
    elif decl.kind is list:
        value = [str(v) for v in value]
    return Parameter(name, PARAMETER_TYPES[decl.kind], value)


def parameter_value(parameter: Parameter, decl: Declaration) -> Any:
    """The Python value of a parameter, None when it has none; for a list parameter, no value is
    the empty list (rcl reads ``thrust_times: []`` in a params file as a parameter without a value)."""
    if parameter.type_ == Parameter.Type.NOT_SET:
        return () if decl.kind in ARRAY_KINDS else None
    return parameter.value


class ParameterBinding:
    """Declarations (`decls`, name -> Declaration) declared as ROS parameters of `node` and kept valid.

    `values` holds the flat values, `objects` what `build(values)` makes of them (the parameter
    dataclasses; `build` raises ParameterError naming the parameter, cross-field rules included).
    After an accepted set at run time, `on_change(objects, changed_names)`, if given, is called with
    the new objects (post-set callback). Names in `read_only` cannot be set once declared. Raises
    ParameterError at construction when the start-up values are not valid.

    How: the on-set callback is registered before declaring (declare_parameter applies an override
    and then runs it); the parameters are declared dynamically typed, so an integer given for a
    double reaches our check instead of rclpy's type error, then given their final static-typed
    descriptor with the converted value; at run time a pre-set callback converts, and for a bad
    value passes the current one on and notes the reason, which the on-set callback returns - in
    our words, naming the parameter and its range, with the old value kept.
    """

    def __init__(self, node: Node, decls: dict[str, Declaration], build: Callable[[dict[str, Any]], Any],
                 on_change: Callable[[Any, set], None] | None = None, read_only: Collection[str] = ()):
        self._node = node
        self._on_change = on_change
        self.decls = dict(decls)
        self.build = build
        self._declaring = True
        self._last_rejection: str | None = None
        self._pending_rejections: dict[str, str] = {}
        # Before declaring: declare_parameter runs the on-set callbacks on the override (docs/design.md, "Parameters").
        node.add_on_set_parameters_callback(self._on_set)
        self.values = self._declare()
        self.objects = self.build(self.values)
        for name, decl in self.decls.items():
            node.set_descriptor(name, final_descriptor(name, decl, read_only=name in read_only),
                                typed_parameter(name, decl, self.values[name]).get_parameter_value())
        self._declaring = False
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_post_set_parameters_callback(self._post_set)
        self._warn_unknown_overrides()

    @classmethod
    def for_classes(cls, node: Node, classes: Sequence[type], on_change: Callable[[dict, set], None],
                    read_only: Collection[str] = ()):
        """The fields of `classes` as parameters; `objects` maps each class to its instance."""
        decls: dict[str, Declaration] = {}
        owner: dict[str, type] = {}
        for dataclass in classes:
            for name, decl in declarations(dataclass).items():
                if name in decls:
                    raise ValueError(f'parameter {name} declared by both {owner[name].__name__} and '
                                     f'{dataclass.__name__}')
                decls[name], owner[name] = decl, dataclass

        def build_all(values: dict[str, Any]) -> dict[type, Any]:
            return {dataclass: build(dataclass, {n: v for n, v in values.items() if owner.get(n) is dataclass})
                    for dataclass in classes}
        return cls(node, decls, build_all, on_change, read_only)

    def _declare(self) -> dict[str, Any]:
        for name, decl in self.decls.items():
            default = list(decl.default) if decl.kind in ARRAY_KINDS else decl.default
            # Dynamically typed while declaring, so an integer override for a double reaches our
            # check instead of rclpy's type error; no range yet, so our check words any rejection.
            descriptor = ParameterDescriptor(name=name, dynamic_typing=True, description=describe(decl))
            self._last_rejection = None
            try:
                self._node.declare_parameter(name, default, descriptor)
            except InvalidParameterValueException as error:
                raise ParameterError(self._last_rejection or str(error)) from None
        return {name: decl.validate(parameter_value(self._node.get_parameter(name), decl))
                for name, decl in self.decls.items()}

    def _warn_unknown_overrides(self) -> None:
        overrides = getattr(self._node, '_parameter_overrides', {}) or {}  # rclpy keeps them privately
        unknown = sorted(name for name in overrides if not self._node.has_parameter(name))
        if unknown:
            self._node.get_logger().warning(f'ignoring parameters this node does not have: {", ".join(unknown)}')

    def _pre_set(self, parameters: list[Parameter]) -> list[Parameter]:
        """Convert to the declared type; for a bad value note the reason and pass the current value
        on in its place, so that the on-set callback rejects it in our words (not rclpy's)."""
        self._pending_rejections = {}
        out = []
        for parameter in parameters:
            decl = self.decls.get(parameter.name)
            if decl is None or not self._node.has_parameter(parameter.name):
                out.append(parameter)
                continue
            try:
                value = decl.validate(parameter_value(parameter, decl))
            except ParameterError as error:
                self._pending_rejections[parameter.name] = str(error)
                out.append(self._node.get_parameter(parameter.name))
                continue
            out.append(typed_parameter(parameter.name, decl, value))
        return out

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        proposed = {}
        for parameter in parameters:
            decl = self.decls.get(parameter.name)
            if decl is None:
                continue
            reason = self._pending_rejections.pop(parameter.name, None)
            if reason is None:
                try:
                    proposed[parameter.name] = decl.validate(parameter_value(parameter, decl))
                except ParameterError as error:
                    reason = str(error)
            if reason is not None:
                self._last_rejection = reason
                self._pending_rejections = {}
                return SetParametersResult(successful=False, reason=reason)
        if not self._declaring and proposed:
            try:  # the cross-field rules (check()) with the other current values
                self.build({**self.values, **proposed})
            except ParameterError as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _post_set(self, parameters: list[Parameter]) -> None:
        changed = {p.name for p in parameters if p.name in self.decls}
        if not changed:
            return
        for name in changed:
            decl = self.decls[name]
            self.values[name] = decl.validate(parameter_value(self._node.get_parameter(name), decl))
        self.objects = self.build(self.values)
        self._node.get_logger().info('set ' + ', '.join(f'{n} = {self.values[n]!r}' for n in sorted(changed)))
        if self._on_change is not None:
            self._on_change(self.objects, changed)
