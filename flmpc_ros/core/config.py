"""
One way to load and validate configuration, for the library, the CLI and the nodes.

Configuration files are ROS 2 parameter files (``<node or /**>: ros__parameters:``)
so that ``--ros-args --params-file`` reads the very same files. Nested keys are
flattened to dotted names (``flmpc: {q: [...]}`` -> ``flmpc.q``), as ROS does.

The schema below is the single description of every parameter: its type, units,
valid range and meaning. The shipped YAML files hold the values; the schema holds
no values of its own, so a value means the same thing everywhere.
"""

from dataclasses import dataclass
import math
import os
from pathlib import Path
import re
import sys
from typing import Any, Mapping, Optional, Sequence

import numpy as np
import yaml

# the controllers whose torque drives the plant (the paper's cases, sim_node), and
# flmpc_rate, whose body-rate targets drive an autopilot's rate loop (SET_ATTITUDE_TARGET)
TORQUE_CONTROLLER_NAMES = ('flmpc', 'lmpc', 'ampc', 'cascaded')
CONTROLLER_NAMES = TORQUE_CONTROLLER_NAMES + ('flmpc_rate',)


@dataclass(frozen=True)
class ParamSpec:
    """Type, units and valid range of one parameter."""

    name: str
    kind: str  # 'float', 'int', 'bool', 'str', 'float_array'
    units: str
    description: str
    low: Optional[float] = None
    high: Optional[float] = None
    low_open: bool = False  # True: value must be > low, not >= low
    length: Optional[int] = None
    choices: Sequence[str] = ()

    def range_text(self) -> str:
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.low is None and self.high is None:
            return 'any'
        lo = '-inf' if self.low is None else repr(self.low)
        hi = 'inf' if self.high is None else repr(self.high)
        return f"{'(' if self.low_open else '['}{lo}, {hi}]"

    def validate(self, value: Any) -> Any:
        """Return the value normalised to its kind, or raise ValueError saying why."""
        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise ValueError(f'{self.name}: expected true/false, got {value!r}')
            return value
        if self.kind == 'str':
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise ValueError(f'{self.name}: expected {self.range_text()}, got {value!r}')
            return value
        if self.kind == 'int':
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f'{self.name}: expected an integer, got {value!r}')
            self._check_range(int(value))
            return int(value)
        if self.kind == 'float':
            number = self._as_number(value)
            self._check_range(number)
            return number
        if self.kind == 'float_array':
            if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
                raise ValueError(
                    f'{self.name}: expected a list of {self.length} numbers, got {value!r}')
            numbers = [self._as_number(item) for item in value]
            if self.length is not None and len(numbers) != self.length:
                raise ValueError(
                    f'{self.name}: expected {self.length} numbers, got {len(numbers)}')
            for number in numbers:
                self._check_range(number)
            return tuple(numbers)
        raise ValueError(f'{self.name}: unknown parameter kind {self.kind!r}')

    def _as_number(self, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f'{self.name}: expected a number, got {value!r}')
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f'{self.name}: must be finite, got {value!r}')
        return number

    def _check_range(self, number: float):
        too_low = self.low is not None and (
            number <= self.low if self.low_open else number < self.low)
        too_high = self.high is not None and number > self.high
        if too_low or too_high:
            raise ValueError(
                f'{self.name}: {number!r} is outside {self.range_text()} {self.units}')


def _weights(prefix: str, what: str):
    return (
        ParamSpec(f'{prefix}.s', 'float_array', '-', f'{what} terminal state weight S (diagonal)',
                  0.0, 1e9, length=6),
        ParamSpec(f'{prefix}.q', 'float_array', '-', f'{what} stage state weight Q (diagonal)',
                  0.0, 1e9, length=6),
        ParamSpec(f'{prefix}.r', 'float_array', '-', f'{what} input-increment weight R (diagonal)',
                  0.0, 1e9, low_open=True, length=3),
    )


CONTROLLER_SCHEMA = (
    ParamSpec('controller_type', 'str', '-', 'which controller runs', choices=CONTROLLER_NAMES),
    ParamSpec('ts', 'float', 's', 'control period Ts', 0.0, 1.0, low_open=True),
    ParamSpec('prediction_horizon', 'int', 'steps', 'prediction horizon Np', 1, 200),
    ParamSpec('control_horizon', 'int', 'steps', 'control horizon Nc (<= Np)', 1, 200),
    ParamSpec('fl_gains', 'float_array', '1/s',
              'target-system gains k (damping ratio k/2) for roll, pitch, yaw', 0.0, 20.0,
              low_open=True, length=3),
    ParamSpec('torque_min', 'float_array', 'N*m', 'lower torque bound U_min (body FRD)',
              -100.0, 0.0, length=3),
    ParamSpec('torque_max', 'float_array', 'N*m', 'upper torque bound U_max (body FRD)',
              0.0, 100.0, length=3),
    ParamSpec('rate_min', 'float_array', 'rad/s', 'lower body-rate bound omega_min',
              -50.0, 0.0, length=3),
    ParamSpec('rate_max', 'float_array', 'rad/s', 'upper body-rate bound omega_max',
              0.0, 50.0, length=3),
    ParamSpec('constraint_mode', 'str', '-',
              'exact: polytopes through M^-1; paper: the boxes of eq. 30-31',
              choices=('exact', 'paper')),
    ParamSpec('mn_along_horizon', 'bool', '-',
              'evaluate M and N along the predicted trajectory instead of at the current state'),
    ParamSpec('rate_constraint', 'str', '-',
              'soft: body-rate bounds with an exact-penalty slack; hard: no slack',
              choices=('soft', 'hard')),
    ParamSpec('rate_slack_weight', 'float', '1/(rad/s)^2',
              'quadratic and linear weight of the rate slack', 0.0, 1e12, low_open=True),
    ParamSpec('theta_guard_deg', 'float', 'deg', '|theta| above which the FL law is guarded',
              0.0, 89.99, low_open=True),
    ParamSpec('theta_guard_mode', 'str', '-',
              'saturate: evaluate M, N at the guard angle; fail: raise ValueError',
              choices=('saturate', 'fail')),
    ParamSpec('yaw_wrap', 'bool', '-', 'track the yaw reference along the shortest way round'),
    *_weights('flmpc', 'FLMPC'),
    *_weights('lmpc', 'LMPC'),
    *_weights('ampc', 'AMPC'),
    # flmpc_rate: FLMPC on the plant an autopilot presents (docs/autopilot_controller.md)
    *_weights('flmpc_rate', 'FLMPC on the autopilot plant'),
    ParamSpec('rate_loop_tau_s', 'float_array', 's',
              "autopilot rate loop per axis: the first lag's time constant (0: none)",
              0.0, 2.0, length=3),
    ParamSpec('rate_loop_tau2_s', 'float_array', 's',
              'autopilot rate loop per axis: the second lag in series (0: first order)',
              0.0, 2.0, length=3),
    ParamSpec('rate_loop_delay_s', 'float_array', 's',
              'autopilot rate loop per axis: its dead time (rounded to Ts)', 0.0, 0.2,
              length=3),
    ParamSpec('rate_loop_uncertainty', 'float', '-',
              "relative uncertainty of the configured rate loop's time (slows the outer loop)",
              0.0, 10.0),
    ParamSpec('rate_loop_identify', 'bool', '-',
              'identify the rate loop online and use it once confident'),
    ParamSpec('flmpc_rate.prediction_horizon', 'int', 'steps',
              'flmpc_rate prediction horizon (0: prediction_horizon)', 0, 400),
    ParamSpec('flmpc_rate.control_horizon', 'int', 'steps',
              'flmpc_rate control horizon: moves planned, then held (0: control_horizon)', 0, 400),
    ParamSpec('flmpc_rate.reference_factor', 'float', '-',
              'attitude reference trajectory time = this x the rate loop 63 % time x (1 + '
              'uncertainty) (0: a step)', 0.0, 50.0),
    ParamSpec('flmpc_rate.reference_min_s', 'float', 's',
              'the reference trajectory time at least this', 0.0, 10.0),
    ParamSpec('flmpc_rate.short_lags', 'bool', '-',
              'plan on the short end of the uncertain lags, lag / (1 + uncertainty): robust '
              'to a loop up to that much faster than assumed, and slow'),
    ParamSpec('link_delay_s', 'float', 's',
              'one-way link delay to the autopilot, used until the bridge measures one',
              0.0, 1.0),
    ParamSpec('target_lookahead_s', 'float', 's',
              'how far along the predicted trajectory the attitude target lies (capped at '
              'the horizon Np Ts)', 0.0, 10.0),
    ParamSpec('cascaded.attitude_p', 'float_array', '1/s', 'attitude P gain (roll, pitch, yaw)',
              0.0, 100.0, length=3),
    ParamSpec('cascaded.rate_p', 'float_array', 'N*m/(rad/s)', 'rate P gain',
              0.0, 100.0, length=3),
    ParamSpec('cascaded.rate_i', 'float_array', 'N*m/rad', 'rate I gain', 0.0, 100.0, length=3),
    ParamSpec('cascaded.rate_d', 'float_array', 'N*m/(rad/s^2)', 'rate D gain (on measurement)',
              0.0, 100.0, length=3),
    ParamSpec('cascaded.integrator_limit', 'float_array', 'N*m', 'rate integrator clamp',
              0.0, 100.0, length=3),
    # ----- model-error estimate and rate back-off (docs/estimator.md) -----
    ParamSpec('estimator', 'str', '-',
              'none: the nominal model (the paper); rls: learn 1/I per axis online (FLMPC, AMPC)',
              choices=('none', 'rls')),
    ParamSpec('rate_margin', 'float_array', 'rad/s',
              "back-off of the rate bounds set by hand (added to the estimator's)",
              0.0, 50.0, length=3),
    ParamSpec('rls.forgetting', 'float', '-', 'RLS forgetting factor lambda',
              0.5, 1.0, low_open=True),
    ParamSpec('rls.inertia_scale_range', 'float_array', '-',
              'the estimated inertia is clipped to [low, high] times the nominal one',
              0.0, 100.0, low_open=True, length=2),
    ParamSpec('rls.prior_std', 'float', '-',
              'relative std of 1/I at start and after a detected change', 0.0, 10.0,
              low_open=True),
    ParamSpec('rls.accel_noise_std', 'float', 'rad/s^2',
              'std of the measured angular acceleration (about sqrt(2) rate noise / Ts)',
              0.0, 1e6, low_open=True),
    ParamSpec('rls.disturbance_max', 'float', 'N*m',
              'torque disturbance bound: prior std and clip of its estimate', 0.0, 100.0,
              low_open=True),
    ParamSpec('rls.excitation', 'float', '-',
              '|U| / U_max from which a sample informs 1/I (and 1/I is forgotten)', 0.0, 1.0),
    ParamSpec('rls.change_threshold', 'float', '-',
              'innovation (in std) that signals a plant change and resets the covariance',
              0.0, 1e6, low_open=True),
    ParamSpec('rls.margin_sigmas', 'float', '-',
              'rate back-off in std of the 1/I estimate (Ts U_max sigma per std); 0 = none',
              0.0, 100.0),
    # ----- recovery from any attitude and spin (docs/controller.md#recovery) -----
    ParamSpec('recovery.enabled', 'bool', '-',
              'supervise the controller: outside its region the recovery law flies'),
    ParamSpec('recovery.pitch_entry_deg', 'float', 'deg',
              '|pitch| above which the recovery law takes over (the FL law is singular at 90)',
              0.0, 89.99, low_open=True),
    ParamSpec('recovery.pitch_handback_deg', 'float', 'deg',
              '|pitch| below which control may be handed back (< pitch_entry_deg)',
              0.0, 89.99, low_open=True),
    ParamSpec('recovery.rate_entry_factor', 'float', '-',
              'a body rate beyond this times its bound (rate_min/rate_max) enters recovery',
              1.0, 1000.0),
    ParamSpec('recovery.rate_handback_factor', 'float', '-',
              'every body rate within this times its bound for a hand-back '
              '(< rate_entry_factor)', 0.0, 1000.0, low_open=True),
    ParamSpec('recovery.failure_streak', 'int', 'steps',
              'this many steps in a row with no QP solution (not even with soft '
              'rate bounds) enter recovery', 1, 1000000),
    ParamSpec('recovery.handback_attitude_error_rad', 'float', 'rad',
              'rotation to the reference below which control may be handed back',
              0.0, math.pi, low_open=True),
    ParamSpec('recovery.attitude_entry_rad', 'float', 'rad',
              'a rotation to the reference above this enters recovery (> the hand-back one)',
              0.0, math.pi, low_open=True),
    ParamSpec('recovery.handback_dwell_s', 'float', 's',
              'time the state must stay inside the hand-back region before the hand-back',
              0.0, 10.0),
    ParamSpec('recovery.handback_max_state_age_s', 'float', 's',
              'a state older than this (as the node reports it) restarts the hand-back dwell',
              0.0, 10.0, low_open=True),
    ParamSpec('recovery.handback_blend_s', 'float', 's',
              'after a hand-back, time over which the torque steps are slew-limited',
              0.0, 10.0),
    ParamSpec('recovery.handback_torque_slew_nm_s', 'float', 'N*m/s',
              'largest torque rate of change per axis while blending after a hand-back',
              0.0, 1e6, low_open=True),
    ParamSpec('recovery.attitude_p', 'float_array', '1/s',
              'recovery law: quaternion attitude P gain (roll, pitch, yaw)', 0.0, 100.0,
              low_open=True, length=3),
    ParamSpec('recovery.rate_gain', 'float_array', '1/s',
              'recovery law: rate loop gain, torque = I gain (rate_sp - rate), saturated',
              0.0, 1000.0, low_open=True, length=3),
    ParamSpec('solver', 'str', '-',
              'QP solver: osqp (persistent, sparse ADMM) or daqp (dense active set)',
              choices=('osqp', 'daqp')),
    ParamSpec('daqp.iter_limit', 'int', '-', 'DAQP iteration limit', 1, 1000000),
    ParamSpec('osqp.eps_abs', 'float', '-', 'OSQP absolute tolerance', 0.0, 1.0, low_open=True),
    ParamSpec('osqp.eps_rel', 'float', '-', 'OSQP relative tolerance', 0.0, 1.0),
    ParamSpec('osqp.max_iter', 'int', '-', 'OSQP iteration limit', 1, 1000000),
    ParamSpec('osqp.warm_start', 'bool', '-', 'warm-start OSQP from the previous solution'),
    ParamSpec('osqp.polish', 'bool', '-', 'polish the OSQP solution'),
)

QUADROTOR_SCHEMA = (
    ParamSpec('mass', 'float', 'kg', 'vehicle mass m', 0.0, 1000.0, low_open=True),
    ParamSpec('ixx', 'float', 'kg*m^2', 'roll moment of inertia Ix', 0.0, 100.0, low_open=True),
    ParamSpec('iyy', 'float', 'kg*m^2', 'pitch moment of inertia Iy', 0.0, 100.0, low_open=True),
    ParamSpec('izz', 'float', 'kg*m^2', 'yaw moment of inertia Iz', 0.0, 100.0, low_open=True),
    ParamSpec('arm_length', 'float', 'm', 'rotor arm length l', 0.0, 10.0, low_open=True),
    ParamSpec('gravity', 'float', 'm/s^2', 'gravity g', 0.0, 100.0, low_open=True),
)

_SPECS = {spec.name: spec for spec in CONTROLLER_SCHEMA + QUADROTOR_SCHEMA}


def spec_for(name: str) -> ParamSpec:
    try:
        return _SPECS[name]
    except KeyError:
        raise ValueError(f'unknown parameter {name!r}') from None


def config_dir() -> Path:
    """Where the shipped config files are: source tree, install prefix, or ament index."""
    override = os.environ.get('FLMPC_CONFIG_DIR')
    candidates = [Path(override)] if override else []
    candidates.append(Path(__file__).resolve().parents[2] / 'config')
    candidates.append(Path(sys.prefix) / 'share' / 'flmpc_ros' / 'config')
    for candidate in candidates:
        if (candidate / 'flmpc.yaml').is_file():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('flmpc_ros')) / 'config'
    except Exception as error:  # noqa: BLE001 - any failure means "not found"
        raise FileNotFoundError(f'cannot find the flmpc_ros config directory ({error})') from error


def flatten(tree: Mapping, prefix: str = '') -> dict:
    """Flatten nested mappings to dotted keys, as ROS 2 does for parameter files."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


class _Yaml12Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e6 as a float, as YAML 1.2 and ROS 2's parser do."""


_Yaml12Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"""),
    list('-+0123456789.'))


def read_parameter_file(path, node_name: Optional[str] = None) -> dict:
    """
    Read a ROS 2 parameter file and return its flat parameters.

    Takes ``/**`` and, if given, ``node_name``'s section (the latter wins).
    """
    path = Path(path)
    try:
        document = yaml.load(path.read_text(), Loader=_Yaml12Loader)
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f'{path}: cannot read parameter file: {error}') from error
    if not isinstance(document, Mapping):
        raise ValueError(f'{path}: expected a mapping of node names to ros__parameters')
    flat = {}
    for section in ('/**', node_name):
        if section is None or section not in document:
            continue
        body = document[section]
        if not isinstance(body, Mapping) or not isinstance(body.get('ros__parameters'), Mapping):
            raise ValueError(f'{path}: section {section!r} has no ros__parameters mapping')
        flat.update(flatten(body['ros__parameters']))
    if not flat:
        raise ValueError(f'{path}: no /** or {node_name!r} section with ros__parameters')
    return flat


class Settings(Mapping):
    """
    A validated, immutable set of parameters with dotted names.

    ``settings['flmpc.q']`` gives a numpy array for array parameters.
    """

    def __init__(self, schema: Sequence[ParamSpec], values: Mapping[str, Any], check=None):
        names = {spec.name for spec in schema}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f'unknown parameter(s): {unknown}')
        missing = sorted(names - set(values))
        if missing:
            raise ValueError(f'missing parameter(s): {missing}')
        self._schema = tuple(schema)
        self._values = {spec.name: spec.validate(values[spec.name]) for spec in schema}
        self._check = check
        if check is not None:
            check(self)

    def __getitem__(self, name):
        value = self._values[name]
        return np.array(value) if isinstance(value, tuple) else value

    def __iter__(self):
        return iter(self._values)

    def __len__(self):
        return len(self._values)

    def raw(self) -> dict:
        """Plain values (tuples for arrays), as a ROS parameter would hold them."""
        return dict(self._values)

    def replace(self, **changes) -> 'Settings':
        """Return a new validated Settings with some values changed; dots may be given as '__'."""
        values = dict(self._values)
        values.update({name.replace('__', '.'): value for name, value in changes.items()})
        return Settings(self._schema, values, self._check)

    def updated(self, changes: Mapping[str, Any]) -> 'Settings':
        values = dict(self._values)
        values.update(changes)
        return Settings(self._schema, values, self._check)


def check_controller_settings(settings: Settings):
    """Cross-parameter rules that a single range cannot express."""
    if settings['control_horizon'] > settings['prediction_horizon']:
        raise ValueError(
            f"control_horizon (Nc={settings['control_horizon']}) must not exceed "
            f"prediction_horizon (Np={settings['prediction_horizon']})")
    for inner, outer in (('recovery.pitch_handback_deg', 'recovery.pitch_entry_deg'),
                         ('recovery.handback_attitude_error_rad', 'recovery.attitude_entry_rad'),
                         ('recovery.rate_handback_factor', 'recovery.rate_entry_factor')):
        if settings[inner] >= settings[outer]:
            raise ValueError(f'{inner}={settings[inner]} must be below {outer}={settings[outer]}'
                             ' (the hand-back region lies inside the entry region)')
    for low, high in (('torque_min', 'torque_max'), ('rate_min', 'rate_max')):
        lo, hi = settings[low], settings[high]
        if np.any(lo >= hi):
            axis = int(np.argmax(lo >= hi))
            raise ValueError(f'{low}[{axis}]={lo[axis]} must be below {high}[{axis}]={hi[axis]}')
    room = np.minimum(-settings['rate_min'], settings['rate_max'])
    no_room = (settings['rate_margin'] > 0.0) & (settings['rate_margin'] >= room)
    if np.any(no_room):
        axis = int(np.argmax(no_room))
        raise ValueError(f"rate_margin[{axis}]={settings['rate_margin'][axis]} must be below "
                         f'the smaller rate bound of that axis, {room[axis]} rad/s (it would '
                         'leave the rates no room)')


def load_node_defaults(file_name: str, node_name: str, schema: Sequence[ParamSpec]) -> dict:
    """
    Return a node's own parameter defaults from config/<file_name>, each validated.

    The file may hold a subset of ``schema`` (sim_node takes the rest from its scenario);
    a name the schema does not know is an error.
    """
    values = read_parameter_file(config_dir() / file_name, node_name)
    specs = {spec.name: spec for spec in schema}
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ValueError(f'{file_name}: unknown parameter(s) {unknown}')
    return {name: specs[name].validate(value) for name, value in values.items()}


def load_controller_settings(path=None, overrides: Optional[Mapping[str, Any]] = None,
                             node_name: Optional[str] = None) -> Settings:
    """Shipped config/flmpc.yaml, then a user file, then overrides, all validated."""
    values = read_parameter_file(config_dir() / 'flmpc.yaml')
    if path is not None:
        values.update(read_parameter_file(path, node_name))
    if overrides:
        values.update(overrides)
    return Settings(CONTROLLER_SCHEMA, values, check_controller_settings)


def load_quadrotor_settings(path=None,
                            overrides: Optional[Mapping[str, Any]] = None) -> Settings:
    """Shipped config/quadrotor.yaml (paper Table 1), then a user file, then overrides."""
    values = read_parameter_file(config_dir() / 'quadrotor.yaml')
    if path is not None:
        values.update(read_parameter_file(path))
    if overrides:
        values.update(overrides)
    return Settings(QUADROTOR_SCHEMA, values)


def quadrotor_params(settings: Settings):
    """Return validated quadrotor settings as the model's ``QuadrotorParams``."""
    from flmpc_ros.core.model import QuadrotorParams
    return QuadrotorParams(**settings.raw())


def load_quadrotor_params(path=None, overrides: Optional[Mapping[str, Any]] = None):
    """``load_quadrotor_settings`` as the model's ``QuadrotorParams``."""
    return quadrotor_params(load_quadrotor_settings(path, overrides))
