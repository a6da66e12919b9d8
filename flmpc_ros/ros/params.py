"""
Declare the parameters of a ``flmpc_ros.core.config`` schema on a node.

Every node of the package declares its parameters from a tuple of
``ParamSpec`` (``CONTROLLER_SCHEMA``, ``QUADROTOR_SCHEMA`` or a node's own),
so ``ros2 param describe`` shows the same units and ranges the core checks.
Typical use::

    values = declare_schema(node, CONTROLLER_SCHEMA, load_controller_settings().raw())
    settings = load_controller_settings(overrides=values)
    ...
    def on_set(parameters):
        changes = schema_changes(parameters, CONTROLLER_SCHEMA)
        settings.updated(changes)  # ValueError says why a change is refused

The descriptors carry a ROS range only where ROS can check one (scalar numbers;
ROS ranges are closed, so an open bound such as ``ts > 0`` is left to the
schema's own check, which every node must still run through ``Settings``).
"""

import array
import math
from typing import Any, Dict, Iterable, Mapping, Sequence

from flmpc_ros.core.config import ParamSpec
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType

ROS_TYPES = {
    'bool': ParameterType.PARAMETER_BOOL,
    'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE,
    'str': ParameterType.PARAMETER_STRING,
    'float_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}
TYPE_NAMES = {
    'bool': 'bool', 'int': 'integer', 'float': 'double', 'str': 'string',
    'float_array': 'double array',
}


def constraint_text(spec: ParamSpec) -> str:
    """Say in words which values ``spec`` accepts, with units."""
    units = '' if spec.units == '-' else f' {spec.units}'
    if spec.kind == 'bool':
        return 'true or false'
    if spec.kind == 'str':
        return spec.range_text() if spec.choices else 'any string'
    if spec.kind == 'float_array':
        count = 'numbers' if spec.length is None else f'{spec.length} numbers'
        return f'{count}, each in {spec.range_text()}{units}'
    return f'{spec.range_text()}{units}'


def describe(spec: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """
    Build the ParameterDescriptor of ``spec``.

    The description holds the meaning, the units and the valid range; scalar
    numbers also get a FloatingPointRange or IntegerRange.
    """
    descriptor = ParameterDescriptor(
        name=spec.name,
        type=ROS_TYPES[spec.kind],
        description=(f'{spec.description} [{TYPE_NAMES[spec.kind]}, units: {spec.units}, '
                     f'valid: {constraint_text(spec)}]'),
        additional_constraints=constraint_text(spec),
        read_only=read_only,
    )
    has_bound = spec.low is not None or spec.high is not None
    if spec.kind == 'float' and has_bound:
        low = -math.inf if spec.low is None else float(spec.low)
        high = math.inf if spec.high is None else float(spec.high)
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif spec.kind == 'int' and spec.low is not None and spec.high is not None:
        descriptor.integer_range = [
            IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return descriptor


def to_ros_value(spec: ParamSpec, value: Any) -> Any:
    """Convert a schema value to the Python type rclpy stores for ``spec``'s ROS type."""
    if spec.kind == 'float_array':
        return [float(item) for item in value]
    if spec.kind == 'float':
        return float(value)
    if spec.kind == 'int':
        return int(value)
    return value


def from_ros_value(value: Any) -> Any:
    """Convert a parameter value as rclpy hands it out to plain Python (lists, not arrays)."""
    if isinstance(value, (array.array, list, tuple)):
        return list(value)
    return value


def declare_schema(node, schema: Sequence[ParamSpec],
                   defaults: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Declare every parameter of ``schema`` on ``node`` and return the values it got.

    ``defaults`` gives the value of each parameter when no parameter file or
    ``-p`` override sets it. The returned values (plain Python) are not yet
    validated against the schema: pass them through ``Settings``. Raises what
    ``Node.declare_parameters`` raises (a rclpy ``ParameterException`` for an
    override of the wrong type or outside a descriptor range).
    """
    node.declare_parameters('', [
        (spec.name, to_ros_value(spec, defaults[spec.name]), describe(spec))
        for spec in schema])
    return read_schema(node, schema)


def read_schema(node, schema: Sequence[ParamSpec]) -> Dict[str, Any]:
    """Return the current values of ``schema``'s parameters on ``node``."""
    return {spec.name: from_ros_value(node.get_parameter(spec.name).value) for spec in schema}


def schema_changes(parameters: Iterable, schema: Sequence[ParamSpec]) -> Dict[str, Any]:
    """Pick the parameters (rclpy ``Parameter``) that belong to ``schema``, as a dict."""
    names = {spec.name for spec in schema}
    return {parameter.name: from_ros_value(parameter.value)
            for parameter in parameters if parameter.name in names}


def parameter_help(rows) -> str:
    """
    Say, for ``--help``, every parameter of ``rows`` ((ParamSpec, default) pairs).

    One row a parameter: name, default, type, units and valid values, then its meaning.
    """
    lines = ['parameters (set with --ros-args -p name:=value or --params-file FILE):']
    for spec, default in rows:
        shown = list(default) if isinstance(default, tuple) else default
        units = '' if spec.units == '-' else f', units: {spec.units}'
        lines.append(f'  {spec.name} = {shown!r}  [{TYPE_NAMES[spec.kind]}{units}; valid: '
                     f'{constraint_text(spec)}]')
        lines.append(f'      {spec.description}')
    return '\n'.join(lines)
