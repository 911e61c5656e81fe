"""Parameters declared with descriptors and checked at start-up.

docs/architecture.md, "Parameters": every parameter is declared with a
descriptor (range, read-only where a change at run time is unsafe); a value
outside its range stops the node at start-up with a message naming the
parameter, the value and the range. At run time rclpy itself refuses a
``set_parameters`` outside a declared range; :func:`declare_parameters` adds
the same check for choices and custom validators through an
``on_set_parameters`` callback.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)


def regex_problem(value: str) -> str | None:
    """Validator for regex parameters: None if ``value`` compiles, else the allowed range in words."""
    try:
        re.compile(value)
    except re.error as exc:
        return f'a valid Python regular expression ({exc})'
    return None


class ParameterRangeError(ValueError):
    """A parameter value outside its allowed range or set of choices."""

    def __init__(self, node_name: str, name: str, value: Any, allowed: str):
        self.node_name = node_name
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(
            f'{node_name}: parameter {name!r} = {value!r} is out of range; allowed: {allowed}')


@dataclass(frozen=True)
class Param:
    """One parameter: name, default, description and its constraints.

    ``low``/``high`` give an inclusive numeric range (either may be None);
    ``choices`` a set of allowed values; ``validate`` a callable returning an
    error string (the allowed range, in words) or None for array values.
    """

    name: str
    default: Any
    description: str
    low: float | int | None = None
    high: float | int | None = None
    choices: Sequence[Any] | None = None
    read_only: bool = False
    validate: Callable[[Any], str | None] | None = field(default=None, compare=False)

    def allowed(self) -> str:
        if self.choices is not None:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        lo = '-inf' if self.low is None else repr(self.low)
        hi = 'inf' if self.high is None else repr(self.high)
        return f'[{lo}, {hi}]'

    def check(self, value: Any) -> str | None:
        """Return the allowed range (in words) if ``value`` violates it, else None."""
        if self.choices is not None and value not in self.choices:
            return self.allowed()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if isinstance(value, float) and not math.isfinite(value):
                return self.allowed() + ' (finite)'
            if self.low is not None and value < self.low:
                return self.allowed()
            if self.high is not None and value > self.high:
                return self.allowed()
        if self.validate is not None:
            return self.validate(value)
        return None

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices is None and (self.low is not None or self.high is not None):
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(
                    from_value=int(self.low if self.low is not None else -(2**63)),
                    to_value=int(self.high if self.high is not None else 2**63 - 1),
                    step=0)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low if self.low is not None else -math.inf),
                    to_value=float(self.high if self.high is not None else math.inf),
                    step=0.0)]
        if self.choices is not None:
            d.additional_constraints = self.allowed()
        return d


def declare_parameters(node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare ``params`` on ``node`` and return their start-up values by name.

    Raises :class:`ParameterRangeError` (naming parameter, value and allowed
    range) when a value given on the command line or in a params file violates
    its constraints. Registers a callback so later changes are checked too.
    """
    by_name = {p.name: p for p in params}
    values: dict[str, Any] = {}
    for p in params:
        _coerce_integer_override(node, p)
        try:
            node.declare_parameter(p.name, p.default, p.descriptor())
        except Exception as exc:  # rclpy: InvalidParameterValueException et al.
            given = _override_value(node, p.name)
            raise ParameterRangeError(node.get_name(), p.name, given, p.allowed()) from exc
        value = node.get_parameter(p.name).value
        problem = p.check(value)
        if problem is not None:
            raise ParameterRangeError(node.get_name(), p.name, value, problem)
        values[p.name] = value

    def _on_set(changes):
        for change in changes:
            p = by_name.get(change.name)
            if p is None:
                continue
            problem = p.check(change.value)
            if problem is not None:
                return SetParametersResult(
                    successful=False,
                    reason=f'parameter {p.name!r} = {change.value!r} out of range; allowed: {problem}')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_on_set)
    return values


def coerce(p: Param, value: Any) -> Any:
    """A person typing ``servo_rate_hz:=1000`` means 1000.0: an integer (or integer list) given for a
    floating-point parameter becomes a float (list); anything else is returned as it is."""
    if isinstance(p.default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (isinstance(p.default, (list, tuple)) and p.default and isinstance(p.default[0], float)
            and isinstance(value, (list, tuple)) and value
            and all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        return [float(v) for v in value]
    return value


def _coerce_integer_override(node, p: Param) -> None:
    """:func:`coerce` a command-line or params-file override before rclpy types it."""
    overrides = getattr(node, '_parameter_overrides', None)
    if not overrides or p.name not in overrides:
        return
    from rclpy.parameter import Parameter

    given = overrides[p.name].value
    value = coerce(p, given)
    if value is given:
        return
    kind = Parameter.Type.DOUBLE_ARRAY if isinstance(value, list) else Parameter.Type.DOUBLE
    overrides[p.name] = Parameter(p.name, kind, value)


def params_file_section(path: str, node_name: str) -> dict[str, Any]:
    """The ``ros__parameters`` a ROS 2 params file gives node ``node_name`` (``/**`` first, then the
    node's own section, as rcl applies them). OSError or yaml.YAMLError for an unreadable file."""
    import yaml

    with open(path, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh) or {}
    values: dict[str, Any] = {}
    if isinstance(doc, dict):
        for key in ('/**', node_name, '/' + node_name):
            section = doc.get(key)
            if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
                values.update(section['ros__parameters'])
    return values


def resolve_parameters(node_name: str, params: Sequence[Param], params_file: str | None = None,
                       overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The values :func:`declare_parameters` would give node ``node_name`` without a ROS graph:
    defaults <- the params file's section <- ``overrides``; each :func:`coerce`d, type- and
    range-checked (:class:`ParameterRangeError` naming the parameter, the value and the range).
    Names the table does not know are ignored in the file and refused in ``overrides``."""
    table = {p.name: p for p in params}
    values = {name: p.default for name, p in table.items()}
    if params_file:
        for name, value in params_file_section(params_file, node_name).items():
            if name in table:
                values[name] = value
    for name, value in (overrides or {}).items():
        if name not in table:
            raise ParameterRangeError(node_name, name, value, 'a parameter name, one of ' + ', '.join(table))
        values[name] = value
    for name, value in values.items():
        p = table[name]
        value = values[name] = coerce(p, value)
        default = p.default
        if type(value) is not type(default) and not (isinstance(default, (list, tuple))
                                                     and isinstance(value, (list, tuple))):
            raise ParameterRangeError(node_name, name, value, f'a {type(default).__name__}')
        problem = p.check(value)
        if problem is not None:
            raise ParameterRangeError(node_name, name, value, problem)
    return values


def _override_value(node, name: str) -> Any:
    """The value the user supplied for ``name`` (params file or command line)."""
    overrides = getattr(node, '_parameter_overrides', {})
    if name in overrides:
        return overrides[name].value
    return '<unknown>'
