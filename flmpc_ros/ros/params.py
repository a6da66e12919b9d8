"""
Declare the parameters of a ``flmpc_ros.core.config`` schema on a node.

Every node of the package declares its parameters from a tuple of
``ParamSpec`` (``CONTROLLER_SCHEMA``, ``QUADROTOR_SCHEMA`` or a node's own),
so ``ros2 param describe`` shows the same units and ranges the core checks.
Typical use::

    values = declare_schema(node, SCHEMA, defaults, live=LIVE_PARAMETERS)
    guard = RuntimeParameters(node, SCHEMA, Settings(SCHEMA, values), LIVE_PARAMETERS,
                              apply=node.apply_parameters)

``RuntimeParameters`` is the one run-time parameter rule of every node: a change is
checked through the schema before it is taken, a parameter the node does not take live
is refused as read at start-up, and ``ros2 param get`` reads what the node runs with.

The descriptors carry a ROS range only where ROS can check one (scalar numbers;
ROS ranges are closed, so an open bound such as ``ts > 0`` is left to the
schema's own check, which every node must still run through ``Settings``).
"""

import array
import math
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Sequence, Tuple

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
STARTUP_REASON = 'read at start-up: restart the node'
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


def describe(spec: ParamSpec, read_only: bool = False,
             startup_only: bool = False) -> ParameterDescriptor:
    """
    Build the ParameterDescriptor of ``spec``.

    The description holds the meaning, the units and the valid range; scalar
    numbers also get a FloatingPointRange or IntegerRange. ``startup_only``: the
    description says the node reads it at start-up only.
    """
    descriptor = ParameterDescriptor(
        name=spec.name,
        type=ROS_TYPES[spec.kind],
        description=(f'{spec.description} [{TYPE_NAMES[spec.kind]}, units: {spec.units}, '
                     f'valid: {constraint_text(spec)}]'
                     + (f' ({STARTUP_REASON})' if startup_only else '')),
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


def declare_schema(node, schema: Sequence[ParamSpec], defaults: Mapping[str, Any],
                   live: Optional[Iterable[str]] = None) -> Dict[str, Any]:
    """
    Declare every parameter of ``schema`` on ``node`` and return the values it got.

    ``defaults`` gives the value of each parameter when no parameter file or
    ``-p`` override sets it; ``live``: the names the node takes at run time (the others'
    descriptions say they are read at start-up; None: say nothing). The returned values
    (plain Python) are not yet validated against the schema: pass them through
    ``Settings``. Raises what
    ``Node.declare_parameters`` raises (a rclpy ``ParameterException`` for an
    override of the wrong type or outside a descriptor range).
    """
    node.declare_parameters('', [
        (spec.name, to_ros_value(spec, defaults[spec.name]),
         describe(spec, startup_only=live is not None and spec.name not in set(live)))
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


class RuntimeParameters:
    """
    Every ``set_parameters`` of a node, checked against its schema before it is taken.

    One instance per node holds the node's current ``Settings`` (``.settings``) and
    answers rclpy's parameter callbacks:

    - a name outside the schema passes untouched (rclpy's own, such as use_sim_time);
    - a parameter not in ``live`` is read at start-up only: a different value is refused
      with ``'<name> is read at start-up: restart the node'`` (the same value passes), so
      that no set reports success without an effect; a parameter is start-up only unless
      its node says otherwise;
    - the new values are validated together through the schema (``Settings.updated``,
      with its cross-parameter check) and then by ``prepare(new_settings, changed)``, the
      node's own check that builds what the change needs (a scenario loaded, a
      controller built), which raises ValueError with the reason to refuse it;
    - only once rclpy has accepted the whole set (its post-set callback) are the new
      settings kept and ``apply(old, new, changed, prepared)`` called, on the executor's
      thread, so a refused set leaves the node exactly as it was and ``ros2 param get``
      reads what the node runs with.

    ``settings`` is a ``Settings`` (or anything with its ``raw`` and ``updated``);
    ``triggers``: live names whose every set counts as a change, also to the value they
    hold (a reset flag).
    """

    def __init__(self, node, schema: Sequence[ParamSpec], settings, live: Iterable[str] = (),
                 apply: Optional[Callable] = None, prepare: Optional[Callable] = None,
                 triggers: Iterable[str] = ()):
        self.schema = tuple(schema)
        self.settings = settings
        names = {spec.name for spec in self.schema}
        self.live = frozenset(live)
        self.triggers = frozenset(triggers)
        unknown = sorted((self.live | self.triggers) - names)
        if unknown:
            raise ValueError(f'live parameter(s) {unknown} are not in the schema')
        self._apply, self._prepare = apply, prepare
        self._pending = None
        self._node = node
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._after_set)

    def startup_only(self) -> Tuple[str, ...]:
        """Return the names of the schema's start-up-only parameters."""
        return tuple(spec.name for spec in self.schema if spec.name not in self.live)

    def check(self, parameters) -> Tuple[Optional[str], Any]:
        """Return (reason to refuse or None, (new settings, changed names, prepared))."""
        changes = schema_changes(parameters, self.schema)
        current = self.settings.raw()
        changed = {name for name, value in changes.items()
                   if name in self.triggers or not _same_value(value, current[name])}
        startup = sorted(changed - self.live)
        if startup:
            return f'{startup[0]} is {STARTUP_REASON}', None
        if not changed:
            return None, None
        try:
            settings = self.settings.updated(changes)
            prepared = self._prepare(settings, changed) if self._prepare else None
        except ValueError as error:
            return str(error), None
        return None, (settings, changed, prepared)

    def _on_set(self, parameters):
        from rcl_interfaces.msg import SetParametersResult
        self._pending = None
        reason, pending = self.check(parameters)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        self._pending = pending
        return SetParametersResult(successful=True)

    def _after_set(self, parameters):
        if self._pending is None:
            return
        (settings, changed, prepared), self._pending = self._pending, None
        old, self.settings = self.settings, settings
        if self._apply is not None:
            self._apply(old, settings, changed, prepared)
        self._node.get_logger().info('parameters updated: ' + ', '.join(sorted(changed)))


def _same_value(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return list(a) == list(b)
    return a == b


class SettingsGroup:
    """Several ``Settings`` (each its own schema and check) as one, for RuntimeParameters."""

    def __init__(self, *parts):
        self.parts = tuple(parts)

    def __getitem__(self, name):
        for part in self.parts:
            if name in part:
                return part[name]
        raise KeyError(name)

    def raw(self) -> dict:
        """Every part's plain values, as one dict."""
        merged = {}
        for part in self.parts:
            merged.update(part.raw())
        return merged

    def updated(self, changes: Mapping[str, Any]) -> 'SettingsGroup':
        """Return the group with ``changes`` applied, each part validated by its own rules."""
        return SettingsGroup(*(part.updated({name: value for name, value in changes.items()
                                             if name in part})
                               for part in self.parts))
