"""
The controller's status on ``controller/status``, which both bridges gate their stream on.

A bridge cannot tell from a torque alone whether it was computed on a fresh state or is
the watchdog's zero (which is not a safe output: in offboard it is a free fall at hover
thrust). So the controller says it, latched (a bridge that starts late gets it at once)
and every ``topics.CONTROLLER_STATUS_PERIOD_S`` (a dead controller goes quiet), as a
diagnostic_msgs/DiagnosticStatus whose values are the fields of ``ControllerStatus``.

- ``controlling``: its outputs are computed on a state no older than its state_timeout_s
  (false: none yet, the watchdog's zero torque, or not active);
- ``stale``: the watchdog holds (its state is older than state_timeout_s);
- ``state_age_s``: the age of the state it last controlled on (inf: none);
- ``engaged``: what ``autopilot/engaged`` last said ('unknown' before any);
- ``recovery``: its attitude-recovery law is in charge.

The bridges take its age from the DDS source timestamp (``messages.produced_monotonic``),
so an old latched sample does not pass as fresh.
"""

from dataclasses import dataclass
import math
from typing import Optional

NAME = 'controller'
FIELDS = ('controlling', 'stale', 'state_age_s', 'engaged', 'recovery')


@dataclass(frozen=True)
class ControllerStatus:
    """What the controller says about its outputs (see the module docstring)."""

    controlling: bool
    stale: bool
    state_age_s: float
    engaged: Optional[bool]
    recovery: bool

    def reason(self) -> str:
        """Why its outputs must not be streamed ('' if they may)."""
        if self.controlling and not self.stale:
            return ''
        if self.stale:
            age = 'none' if math.isinf(self.state_age_s) else f'{self.state_age_s:.3f} s'
            return f'controller stale (its state: {age})'
        return 'controller not controlling'


def _text(value) -> str:
    if value is None:
        return 'unknown'
    if isinstance(value, float):
        return 'inf' if math.isinf(value) else repr(value)
    return str(value)


def to_values(status: ControllerStatus) -> list:
    """Return ``status`` as (key, text) pairs, the values of the DiagnosticStatus."""
    return [(name, _text(getattr(status, name))) for name in FIELDS]


def to_message(status: ControllerStatus, message_type, key_value_type):
    """Build the DiagnosticStatus (``message_type``, with ``key_value_type`` values)."""
    msg = message_type(level=message_type.WARN if status.reason() else message_type.OK, name=NAME,
                       message=status.reason() or 'controlling')
    msg.values = [key_value_type(key=key, value=value) for key, value in to_values(status)]
    return msg


def _flag(text: str, what: str) -> bool:
    if text in ('True', 'False'):
        return text == 'True'
    raise ValueError(f'{what} must be True or False, got {text!r}')


def from_values(values) -> ControllerStatus:
    """Read a status from (key, text) pairs; ValueError when a field is missing or bad."""
    found = dict(values)
    missing = [name for name in FIELDS if name not in found]
    if missing:
        raise ValueError(f'controller status without {", ".join(missing)}')
    age = float(found['state_age_s'])
    if math.isnan(age) or age < 0.0:
        raise ValueError(f'state_age_s must be >= 0 or inf, got {found["state_age_s"]!r}')
    engaged = None if found['engaged'] == 'unknown' else _flag(found['engaged'], 'engaged')
    return ControllerStatus(_flag(found['controlling'], 'controlling'),
                            _flag(found['stale'], 'stale'), age, engaged,
                            _flag(found['recovery'], 'recovery'))


def from_message(msg) -> ControllerStatus:
    """Read a ``controller/status`` DiagnosticStatus; ValueError if it is not one."""
    if msg.name != NAME:
        raise ValueError(f'not a controller status (name {msg.name!r})')
    return from_values((kv.key, kv.value) for kv in msg.values)
