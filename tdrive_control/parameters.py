"""Declared parameters: a default, a unit, an allowed range and a description for each.

One declaration serves three places: scene files and `--set` overrides (validated here), the ROS
nodes (which turn each declaration into a ParameterDescriptor with a FloatingPointRange or
IntegerRange), and the docs. A rejected value raises `ParameterError` with a one-line message naming
the parameter and its allowed range, and nothing is changed.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


class ParameterError(ValueError):
    """A parameter value outside its declaration: one line naming the parameter and the range."""


@dataclass(frozen=True)
class Declaration:
    """One parameter: its name, default (whose type is the parameter's), unit, closed range
    [low, high] for numbers and lists of numbers, description, and the allowed strings if any."""

    name: str
    default: Any
    unit: str
    low: float | None
    high: float | None
    doc: str
    choices: tuple[str, ...] = ()

    @property
    def kind(self) -> type:
        """The parameter's type: the default's (float, int, bool, str or tuple of floats)."""
        return type(self.default)

    def describe_range(self) -> str:
        """The allowed values in words, as the one-line errors give them."""
        if self.kind is tuple:
            return f'a list of numbers in [{self.low:g}, {self.high:g}]'
        if self.kind is bool:
            return 'true or false'
        if self.kind is str:
            return f"one of {', '.join(self.choices)}" if self.choices else 'a string'
        unit = f' {self.unit}' if self.unit and self.unit != '1' else ''
        low, high = (int(self.low), int(self.high)) if self.kind is int else (self.low, self.high)
        return f'[{low:g}, {high:g}]{unit}' if self.kind is float else f'[{low}, {high}]{unit}'

    def validate(self, value: Any) -> Any:
        """Check a value against the declaration.

        Parameters
        ----------
        value : Any
            A value as a scene file, ``--set`` or ROS gives it (an int for a float is taken, an
            integral float for an int; never a bool for a number).

        Returns
        -------
        Any
            The value converted to the declared type (a tuple of floats for a list).

        Raises
        ------
        ParameterError
            The value is not of the type or not in the range; one line naming the parameter.

        """
        expected = self.kind
        if expected is tuple:
            if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
                raise ParameterError(f'{self.name}: must be {self.describe_range()}, got {value!r}')
            items = tuple(value)
            for item in items:
                if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item) \
                        or not (self.low <= item <= self.high):
                    raise ParameterError(f'{self.name}: must be {self.describe_range()}, got {value!r}')
            return tuple(float(item) for item in items)
        if expected is bool:
            if isinstance(value, bool):
                return value
            raise ParameterError(f'{self.name}: must be true or false, got {value!r}')
        if expected is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise ParameterError(f'{self.name}: must be {self.describe_range()}, got {value!r}')
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{self.name}: must be a number in {self.describe_range()}, got {value!r}')
        if expected is int:
            if float(value) != int(value):
                raise ParameterError(f'{self.name}: must be an integer in {self.describe_range()}, got {value!r}')
            value = int(value)
        else:
            value = float(value)
        if not math.isfinite(value) or not (self.low <= value <= self.high):
            raise ParameterError(f'{self.name}: must be in {self.describe_range()}, got {value!r}')
        return value


def param(default: Any, unit: str = '', low: float | None = None, high: float | None = None, doc: str = '',
          choices: tuple[str, ...] = ()):
    """A dataclass field carrying its declaration (completed with the field's name by `declarations`).

    Parameters
    ----------
    default : Any
        The default; its type is the parameter's.
    unit : str
        The unit ('1' for a dimensionless number).
    low, high : float, optional
        The closed range of a number or of each item of a list.
    doc : str
        The description a user reads, with the threshold's rationale.
    choices : tuple of str
        The allowed values of a string; any string if empty.

    Returns
    -------
    dataclasses.Field
        The field, its declaration in the metadata.

    """
    return dataclasses.field(default=default, metadata={'unit': unit, 'low': low, 'high': high, 'doc': doc,
                                                        'choices': choices})


def declarations(cls) -> dict[str, Declaration]:
    """The declarations of a parameter dataclass, by name, in field order."""
    out = {}
    for field in dataclasses.fields(cls):
        meta = field.metadata
        out[field.name] = Declaration(field.name, field.default, meta.get('unit', ''), meta.get('low'),
                                      meta.get('high'), meta.get('doc', ''), meta.get('choices', ()))
    return out


def build(cls, values: dict[str, Any], *, prefix: str = ''):
    """An instance of the parameter dataclass `cls` from the defaults updated by `values`.

    Parameters
    ----------
    cls : type
        A dataclass of `param` fields, optionally with a ``check()`` of the fields together.
    values : dict of str to Any
        The values that differ from the defaults, by field name.
    prefix : str
        Put before the name in error messages (a section of a scene, say).

    Returns
    -------
    object
        The instance, every value validated and ``check()`` passed.

    Raises
    ------
    ParameterError
        An unknown name, a value outside its declaration or a failed ``check()``, naming
        ``prefix + name``.

    """
    decls = declarations(cls)
    checked = {}
    for name, value in values.items():
        if name not in decls:
            raise ParameterError(f'{prefix}{name}: unknown parameter (known: {", ".join(decls)})')
        try:
            checked[name] = decls[name].validate(value)
        except ParameterError as error:
            raise ParameterError(f'{prefix}{error}') from None
    instance = cls(**checked)
    check = getattr(instance, 'check', None)
    if check is not None:
        try:
            check()
        except ParameterError as error:
            raise ParameterError(f'{prefix}{error}') from None
    return instance


def changed(instance) -> dict[str, Any]:
    """The fields of a parameter dataclass that differ from their defaults."""
    return {f.name: getattr(instance, f.name) for f in dataclasses.fields(instance)
            if getattr(instance, f.name) != f.default}
