"""
Simulation scenarios: what a closed-loop run does, read from a YAML file.

A scenario file holds one mapping::

    name: case2                      # letters, digits, '_' or '-'; names output files
    description: "..."               # optional free text
    duration_s: 5.0                  # s, > 0
    plant_rate_hz: 1000              # Hz, > 0 (optional, default 1000); the runner
                                     # also needs >= 1 kHz and a whole number of
                                     # plant steps per control period Ts
    initial_state: [0, 0, 0, 0, 0, 0]    # phi, theta, psi in rad; p, q, r in rad/s
    reference:                       # per axis; a missing axis is constant 0
      roll:  {type: step, value: 0.2, time_s: 0.0, initial: 0.0}
      pitch: {type: sine, amplitude: 0.5, frequency_hz: 0.2, phase_rad: 0.0, offset: 0.0}
      yaw:   {type: steps, times_s: [0.0, 2.5], values: [1.0, 0.0], initial: 0.0}
      # also {type: constant, value: x}
    noise: {angle_std_rad: [..3], rate_std_rad_s: [..3], seed: 1}       # optional
    disturbance: {torque_nm: [..3], torque_std_nm: [..3], seed: 2}      # optional
    plant_overrides: {ixx: 0.011}    # optional model mismatch: the plant uses these
    plant_changes:                   # optional: the plant's inertia changes during the run
      - {time_s: 2.0, inertia_scale: {ixx: 1.4, iyy: 1.4}}  # times its inertia at t = 0
    family:                          # optional: a sweep of the plant (flmpc-reproduce --family)
      scales: [0.7, 1.0, 1.3]        # each inertia in `axes` times each scale, > 0
      axes: [ixx, iyy, izz]
      variants:                      # name: noise and disturbance blocks replacing this file's
        clean: {}
        disturbed: {disturbance: {torque_nm: [0.02, 0.02, 0.02]}}
    controllers: [flmpc, lmpc, ampc, cascaded]

A step holds ``value`` from ``time_s`` on (``initial`` before, default 0); a
``steps`` reference holds ``values[i]`` from ``times_s[i]`` on. A sine is
``offset + amplitude * sin(2 pi frequency_hz t + phase_rad)``. Optional
fields of the noise and disturbance blocks default to 0 (``seed`` too, so runs
are reproducible unless a seed is chosen).

Every problem is reported as ValueError naming the file and the field. The
noise and disturbance layers (``MeasurementNoise``, ``TorqueDisturbance``) are
plain classes that the ROS sim node reuses.
"""

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import re
from types import MappingProxyType
from typing import Any, Mapping, Optional, Tuple

from flmpc_ros.core.config import config_dir, TORQUE_CONTROLLER_NAMES
from flmpc_ros.core.model import QuadrotorParams, STATE_SIZE
import numpy as np
import yaml

AXES = ('roll', 'pitch', 'yaw')
REFERENCE_TYPES = ('constant', 'step', 'steps', 'sine')
DEFAULT_PLANT_RATE_HZ = 1000.0

_TOP_LEVEL_REQUIRED = ('name', 'duration_s', 'initial_state', 'reference', 'controllers')
_TOP_LEVEL_OPTIONAL = ('description', 'plant_rate_hz', 'noise', 'disturbance',
                       'plant_overrides', 'plant_changes', 'family')
INERTIA_NAMES = ('ixx', 'iyy', 'izz')
_REFERENCE_FIELDS = {
    'constant': (('value',), ()),
    'step': (('value', 'time_s'), ('initial',)),
    'steps': (('times_s', 'values'), ('initial',)),
    'sine': (('amplitude', 'frequency_hz'), ('phase_rad', 'offset')),
}
_NAME_PATTERN = re.compile(r'^[A-Za-z0-9_-]+$')


# --------------------------------------------------------------------------- references

@dataclass(frozen=True)
class ConstantReference:
    """A reference that holds one value for the whole run."""

    value: float = 0.0

    def evaluate(self, t) -> np.ndarray:
        """Return the reference at time(s) t (s), in the shape of t."""
        return np.full(np.shape(t), self.value, dtype=float)

    def changes(self):
        """Return no changes: a constant never steps."""
        return []


@dataclass(frozen=True)
class StepsReference:
    """Piecewise constant: ``values[i]`` from ``times[i]`` on, ``initial`` before."""

    times: Tuple[float, ...]
    values: Tuple[float, ...]
    initial: float = 0.0

    def evaluate(self, t) -> np.ndarray:
        """Return the reference at time(s) t (s), in the shape of t."""
        t = np.asarray(t, dtype=float)
        # side='right': at exactly times[i] the new value already holds.
        index = np.searchsorted(np.asarray(self.times), t, side='right') - 1
        levels = np.concatenate(([self.initial], self.values))
        return levels[index + 1]

    def changes(self):
        """Return (time, from, to) of every step that changes the value, in time order."""
        result = []
        previous = self.initial
        for time, value in zip(self.times, self.values):
            if value != previous:
                result.append((time, previous, value))
            previous = value
        return result


@dataclass(frozen=True)
class SineReference:
    """``offset + amplitude * sin(2 pi frequency_hz t + phase_rad)``."""

    amplitude: float
    frequency_hz: float
    phase_rad: float = 0.0
    offset: float = 0.0

    def evaluate(self, t) -> np.ndarray:
        """Return the reference at time(s) t (s), in the shape of t."""
        t = np.asarray(t, dtype=float)
        return self.offset + self.amplitude * np.sin(
            2.0 * np.pi * self.frequency_hz * t + self.phase_rad)

    def changes(self):
        """Return no changes: a sine has no steps."""
        return []


# --------------------------------------------------------------------------- layers

class MeasurementNoise:
    """
    Additive white Gaussian noise on the measured state, seeded.

    ``apply(x)`` returns x plus a fresh sample of std ``angle_std`` on the angles
    and ``rate_std`` on the rates. Six normals are drawn per call even where a
    std is 0, so the random stream does not depend on which stds are zero.
    """

    def __init__(self, angle_std=(0.0, 0.0, 0.0), rate_std=(0.0, 0.0, 0.0), seed=0):
        self.std = np.concatenate((_non_negative_triple(angle_std, 'angle_std'),
                                   _non_negative_triple(rate_std, 'rate_std')))
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.active = bool(np.any(self.std > 0.0))

    def apply(self, x) -> np.ndarray:
        """Return the noisy measurement of state x (a new array; x is left alone)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (STATE_SIZE,):
            raise ValueError(f'state must have 6 entries, got shape {x.shape}')
        return x + self.std * self._rng.standard_normal(STATE_SIZE)

    def reset(self):
        """Restart the random stream from the seed."""
        self._rng = np.random.default_rng(self.seed)


class TorqueDisturbance:
    """A constant torque plus seeded white Gaussian torque noise, in N*m (body FRD)."""

    def __init__(self, constant=(0.0, 0.0, 0.0), std=(0.0, 0.0, 0.0), seed=0):
        constant = np.asarray(constant, dtype=float).reshape(-1)
        if constant.shape != (3,) or not np.all(np.isfinite(constant)):
            raise ValueError(f'constant disturbance must be 3 finite numbers, got {constant!r}')
        self.constant = constant
        self.std = _non_negative_triple(std, 'torque_std')
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.active = bool(np.any(self.std > 0.0) or np.any(self.constant != 0.0))

    def sample(self) -> np.ndarray:
        """Return one disturbance torque: the constant plus a fresh white sample."""
        return self.constant + self.std * self._rng.standard_normal(3)

    def reset(self):
        """Restart the random stream from the seed."""
        self._rng = np.random.default_rng(self.seed)


def _non_negative_triple(values, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)) or np.any(array < 0.0):
        raise ValueError(f'{what} must be 3 finite numbers >= 0, got {values!r}')
    return array


# --------------------------------------------------------------------------- scenario

@dataclass(frozen=True)
class NoiseSpec:
    """Measurement-noise settings of a scenario."""

    angle_std_rad: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_std_rad_s: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0


@dataclass(frozen=True)
class DisturbanceSpec:
    """Torque-disturbance settings of a scenario."""

    torque_nm: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_std_nm: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0


@dataclass(frozen=True)
class PlantChange:
    """From ``time_s`` on, the plant's inertia is ``inertia_scale`` times that at t = 0."""

    time_s: float
    inertia_scale: Mapping[str, float]


@dataclass(frozen=True)
class FamilySpec:
    """A sweep of the plant's inertia: each scale on ``axes``, in each variant."""

    scales: Tuple[float, ...]
    axes: Tuple[str, ...]
    variants: Tuple[Tuple[str, NoiseSpec, DisturbanceSpec], ...]


class PlantSchedule:
    """
    The plant's parameters along a run: those at t = 0, then each ``PlantChange``.

    ``due(t)`` returns the new parameters once, at the first call with t at or after a
    change's time, and None otherwise; ``reset()`` starts over. The runner and sim_node
    both ask it before each integration step.
    """

    def __init__(self, params: QuadrotorParams, changes=()):
        self.initial = params
        self.changes = tuple(sorted(changes, key=lambda change: change.time_s))
        self.reset()

    def reset(self):
        """Start over from the parameters at t = 0."""
        self.params, self._next = self.initial, 0

    def due(self, t: float) -> Optional[QuadrotorParams]:
        """Return the parameters that hold from time t if they changed since the last call."""
        changed = False
        while self._next < len(self.changes) and t >= self.changes[self._next].time_s - 1e-9:
            scale = self.changes[self._next].inertia_scale
            self.params = self.initial.replace(
                **{name: getattr(self.initial, name) * factor for name, factor in scale.items()})
            self._next, changed = self._next + 1, True
        return self.params if changed else None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; build it with ``load_scenario`` or ``parse_scenario``."""

    name: str
    duration_s: float
    initial_state: Tuple[float, ...]
    references: Tuple[Any, Any, Any]          # one reference object per axis
    controllers: Tuple[str, ...]
    description: str = ''
    plant_rate_hz: float = DEFAULT_PLANT_RATE_HZ
    noise: NoiseSpec = NoiseSpec()
    disturbance: DisturbanceSpec = DisturbanceSpec()
    plant_overrides: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType({}), hash=False)
    plant_changes: Tuple[PlantChange, ...] = ()
    family: Optional[FamilySpec] = None
    source: str = '<memory>'

    def plant_schedule(self, params: QuadrotorParams) -> PlantSchedule:
        """Return the plant's parameters along the run, from the nominal ``params``."""
        return PlantSchedule(params.replace(**self.plant_overrides), self.plant_changes)

    def reference_at(self, t) -> np.ndarray:
        """Return (phi_r, theta_r, psi_r) in rad: shape (3,) for scalar t, (..., 3) for arrays."""
        return np.stack([ref.evaluate(t) for ref in self.references], axis=-1)

    def reference_changes(self, axis):
        """Return (time, from, to) of each step on an axis ('roll'/'pitch'/'yaw' or 0-2)."""
        return self.references[axis_index(axis)].changes()

    def make_noise(self) -> MeasurementNoise:
        """Make a fresh measurement-noise layer, seeded as the scenario says."""
        return MeasurementNoise(self.noise.angle_std_rad, self.noise.rate_std_rad_s,
                                self.noise.seed)

    def make_disturbance(self) -> TorqueDisturbance:
        """Make a fresh torque-disturbance layer, seeded as the scenario says."""
        return TorqueDisturbance(self.disturbance.torque_nm, self.disturbance.torque_std_nm,
                                 self.disturbance.seed)


def axis_index(axis) -> int:
    """Return 0, 1, 2 for 'roll', 'pitch', 'yaw' (or the index itself)."""
    if isinstance(axis, str) and axis in AXES:
        return AXES.index(axis)
    if isinstance(axis, (int, np.integer)) and not isinstance(axis, bool) and 0 <= axis < 3:
        return int(axis)
    raise ValueError(f'axis must be one of {AXES} or 0-2, got {axis!r}')


def builtin_scenario_path(case) -> Path:
    """
    Return the path of a shipped scenario in ``config/scenarios/``.

    ``case`` is a case number (2 -> ``case2.yaml``) or a file stem (``'case2_mismatch'``).
    """
    stem = f'case{case}' if isinstance(case, int) or str(case).isdigit() else str(case)
    return config_dir() / 'scenarios' / f'{stem}.yaml'


def resolve_scenario(value) -> Path:
    """
    Resolve a scenario given by a user (a parameter, an option) to a file.

    An existing path wins; otherwise a shipped name (``case2``, or just ``2``). Raise
    ValueError naming the value if neither exists.
    """
    value = str(value).strip()
    if not value:
        raise ValueError('scenario: empty name')
    candidate = Path(value).expanduser()
    if candidate.is_file():
        return candidate
    shipped = builtin_scenario_path(value)
    if shipped.is_file():
        return shipped
    raise ValueError(f'scenario: {value!r} is neither a file nor a shipped scenario '
                     f'(those are in {shipped.parent})')


def load_scenario(path) -> Scenario:
    """Read and validate a scenario YAML file; ValueError names the file and field."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f'{path}: cannot read scenario file: {error}') from error
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from error
    return parse_scenario(document, str(path))


def parse_scenario(document, source: str = '<memory>') -> Scenario:
    """Validate a scenario given as a parsed mapping; ``source`` names it in errors."""
    fields = _Fields(source)
    fields.check_mapping(document, '', _TOP_LEVEL_REQUIRED, _TOP_LEVEL_OPTIONAL)
    name = fields.name(document['name'], 'name')
    description = document.get('description', '')
    if not isinstance(description, str):
        fields.fail('description', f'expected text, got {description!r}')
    plant_rate = fields.number(document.get('plant_rate_hz', DEFAULT_PLANT_RATE_HZ),
                               'plant_rate_hz', positive=True)
    return Scenario(
        name=name,
        description=description,
        duration_s=fields.number(document['duration_s'], 'duration_s', positive=True),
        plant_rate_hz=plant_rate,
        initial_state=fields.numbers(document['initial_state'], 'initial_state', STATE_SIZE),
        references=_parse_references(document['reference'], fields),
        noise=_parse_noise(document.get('noise'), fields),
        disturbance=_parse_disturbance(document.get('disturbance'), fields),
        plant_overrides=_parse_overrides(document.get('plant_overrides'), fields),
        plant_changes=_parse_plant_changes(document.get('plant_changes'), fields),
        family=_parse_family(document.get('family'), fields),
        controllers=_parse_controllers(document['controllers'], fields),
        source=source,
    )


def _parse_references(block, fields) -> tuple:
    fields.check_mapping(block, 'reference', (), AXES)
    return tuple(_parse_axis(block[axis], f'reference.{axis}', fields)
                 if axis in block else ConstantReference(0.0) for axis in AXES)


def _parse_axis(block, where: str, fields):
    if not isinstance(block, Mapping):
        fields.fail(where, f'expected a mapping with a type, got {block!r}')
    kind = block.get('type')
    if kind not in REFERENCE_TYPES:
        fields.fail(f'{where}.type', f'expected one of {REFERENCE_TYPES}, got {kind!r}')
    required, optional = _REFERENCE_FIELDS[kind]
    fields.check_mapping(block, where, ('type',) + required, optional)
    if kind == 'constant':
        return ConstantReference(fields.number(block['value'], f'{where}.value'))
    if kind == 'sine':
        return SineReference(
            amplitude=fields.number(block['amplitude'], f'{where}.amplitude'),
            frequency_hz=fields.number(block['frequency_hz'], f'{where}.frequency_hz',
                                       non_negative=True),
            phase_rad=fields.number(block.get('phase_rad', 0.0), f'{where}.phase_rad'),
            offset=fields.number(block.get('offset', 0.0), f'{where}.offset'))
    initial = fields.number(block.get('initial', 0.0), f'{where}.initial')
    if kind == 'step':
        time = fields.number(block['time_s'], f'{where}.time_s', non_negative=True)
        return StepsReference((time,), (fields.number(block['value'], f'{where}.value'),),
                              initial)
    return _parse_steps(block, where, initial, fields)


def _parse_steps(block, where: str, initial: float, fields) -> StepsReference:
    times = fields.numbers(block['times_s'], f'{where}.times_s', non_negative=True)
    values = fields.numbers(block['values'], f'{where}.values')
    if not times:
        fields.fail(f'{where}.times_s', 'needs at least one time')
    if len(times) != len(values):
        fields.fail(f'{where}.values',
                    f'has {len(values)} entries but times_s has {len(times)}')
    if any(later <= earlier for earlier, later in zip(times, times[1:])):
        fields.fail(f'{where}.times_s', f'must be strictly increasing, got {list(times)}')
    return StepsReference(times, values, initial)


def _parse_noise(block, fields) -> NoiseSpec:
    if block is None:
        return NoiseSpec()
    fields.check_mapping(block, 'noise', (), ('angle_std_rad', 'rate_std_rad_s', 'seed'))
    return NoiseSpec(
        angle_std_rad=fields.numbers(block.get('angle_std_rad', [0.0] * 3),
                                     'noise.angle_std_rad', 3, non_negative=True),
        rate_std_rad_s=fields.numbers(block.get('rate_std_rad_s', [0.0] * 3),
                                      'noise.rate_std_rad_s', 3, non_negative=True),
        seed=fields.seed(block.get('seed', 0), 'noise.seed'))


def _parse_disturbance(block, fields) -> DisturbanceSpec:
    if block is None:
        return DisturbanceSpec()
    fields.check_mapping(block, 'disturbance', (), ('torque_nm', 'torque_std_nm', 'seed'))
    return DisturbanceSpec(
        torque_nm=fields.numbers(block.get('torque_nm', [0.0] * 3), 'disturbance.torque_nm', 3),
        torque_std_nm=fields.numbers(block.get('torque_std_nm', [0.0] * 3),
                                     'disturbance.torque_std_nm', 3, non_negative=True),
        seed=fields.seed(block.get('seed', 0), 'disturbance.seed'))


def _parse_overrides(block, fields) -> Mapping[str, float]:
    if block is None:
        return MappingProxyType({})
    known = tuple(QuadrotorParams.__dataclass_fields__)
    fields.check_mapping(block, 'plant_overrides', (), known)
    overrides = {name: fields.number(value, f'plant_overrides.{name}', positive=True)
                 for name, value in block.items()}
    return MappingProxyType(overrides)


def _parse_inertia_scale(block, where: str, fields) -> Mapping[str, float]:
    fields.check_mapping(block, where, (), INERTIA_NAMES)
    return MappingProxyType({name: fields.number(value, f'{where}.{name}', positive=True)
                             for name, value in block.items()})


def _parse_plant_changes(block, fields) -> Tuple[PlantChange, ...]:
    if block is None:
        return ()
    if not isinstance(block, list):
        fields.fail('plant_changes', f'expected a list of changes, got {block!r}')
    changes = []
    for index, item in enumerate(block):
        where = f'plant_changes[{index}]'
        fields.check_mapping(item, where, ('time_s', 'inertia_scale'), ())
        changes.append(PlantChange(
            fields.number(item['time_s'], f'{where}.time_s', positive=True),
            _parse_inertia_scale(item['inertia_scale'], f'{where}.inertia_scale', fields)))
    times = [change.time_s for change in changes]
    if times != sorted(set(times)):
        fields.fail('plant_changes', f'times must be strictly increasing, got {times}')
    return tuple(changes)


def _parse_family(block, fields) -> Optional[FamilySpec]:
    if block is None:
        return None
    fields.check_mapping(block, 'family', ('scales', 'axes', 'variants'), ())
    scales = fields.numbers(block['scales'], 'family.scales', non_negative=True)
    if not scales or min(scales) <= 0.0:
        fields.fail('family.scales', f'needs at least one scale, each > 0, got {list(scales)}')
    axes = block['axes']
    if not isinstance(axes, list) or not axes or any(axis not in INERTIA_NAMES for axis in axes):
        fields.fail('family.axes', f'expected a list of {INERTIA_NAMES}, got {axes!r}')
    variants = block['variants']
    if not isinstance(variants, Mapping) or not variants:
        fields.fail('family.variants', f'expected a mapping of names to blocks, got {variants!r}')
    parsed = []
    for name, variant in variants.items():
        where = f'family.variants.{fields.name(name, "family.variants")}'
        variant = {} if variant is None else variant
        fields.check_mapping(variant, where, (), ('noise', 'disturbance'))
        parsed.append((name, _parse_noise(variant.get('noise'), fields),
                       _parse_disturbance(variant.get('disturbance'), fields)))
    return FamilySpec(tuple(scales), tuple(axes), tuple(parsed))


def expand_family(scenario: Scenario, params: QuadrotorParams):
    """
    Return the runs of a scenario's family as (variant, scale, scenario) triples.

    Each is the scenario with its plant's inertia on the family's axes scaled from the
    nominal ``params`` (with the scenario's own overrides), and the variant's noise and
    disturbance; it is named ``<name>_<variant>_<scale in %>``.
    """
    if scenario.family is None:
        raise ValueError(f'{scenario.source}: scenario {scenario.name!r} has no family block')
    plant = params.replace(**scenario.plant_overrides)
    runs = []
    for variant, noise, disturbance in scenario.family.variants:
        for scale in scenario.family.scales:
            overrides = dict(scenario.plant_overrides)
            overrides.update({axis: getattr(plant, axis) * scale
                              for axis in scenario.family.axes})
            runs.append((variant, scale, replace(
                scenario, name=f'{scenario.name}_{variant}_{round(100 * scale):03d}',
                noise=noise, disturbance=disturbance, family=None,
                plant_overrides=MappingProxyType(overrides))))
    return runs


def _parse_controllers(block, fields) -> Tuple[str, ...]:
    if not isinstance(block, list) or not block:
        fields.fail('controllers', f'expected a non-empty list of names, got {block!r}')
    for index, name in enumerate(block):
        if name not in TORQUE_CONTROLLER_NAMES:
            fields.fail(f'controllers[{index}]',
                        f'unknown controller {name!r}; expected one of {TORQUE_CONTROLLER_NAMES}')
    if len(set(block)) != len(block):
        fields.fail('controllers', f'lists a controller twice: {block}')
    return tuple(block)


class _Fields:
    """Type checks that raise ValueError naming the file and the field."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, message: str):
        raise ValueError(f'{self.source}: {where or "scenario"}: {message}')

    def check_mapping(self, block, where: str, required, optional):
        if not isinstance(block, Mapping):
            self.fail(where, f'expected a mapping, got {type(block).__name__} {block!r}')
        prefix = f'{where}.' if where else ''
        for key in block:
            if key not in required and key not in optional:
                allowed = ', '.join(tuple(required) + tuple(optional))
                self.fail(f'{prefix}{key}', f'unknown key (allowed: {allowed})')
        for key in required:
            if key not in block:
                self.fail(f'{prefix}{key}', 'missing')

    def number(self, value, where: str, positive=False, non_negative=False) -> float:
        # bool is an int in Python, but `true` for a time is surely a typo.
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            # PyYAML reads 1e-3 (no dot) as text; say so, it is a common trap.
            hint = ' (write exponents as 1.0e-3)' if isinstance(value, str) else ''
            self.fail(where, f'expected a number, got {value!r}{hint}')
        number = float(value)
        if not math.isfinite(number):
            self.fail(where, f'must be finite, got {value!r}')
        if positive and number <= 0.0:
            self.fail(where, f'must be > 0, got {value!r}')
        if non_negative and number < 0.0:
            self.fail(where, f'must be >= 0, got {value!r}')
        return number

    def numbers(self, value, where: str, length: Optional[int] = None,
                non_negative=False) -> Tuple[float, ...]:
        if not isinstance(value, list):
            self.fail(where, f'expected a list of numbers, got {value!r}')
        if length is not None and len(value) != length:
            self.fail(where, f'expected {length} numbers, got {len(value)}')
        return tuple(self.number(item, f'{where}[{index}]', non_negative=non_negative)
                     for index, item in enumerate(value))

    def seed(self, value, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            self.fail(where, f'expected an integer >= 0, got {value!r}')
        return value

    def name(self, value, where: str) -> str:
        if not isinstance(value, str) or not _NAME_PATTERN.match(value):
            self.fail(where, f'expected letters, digits, _ or - (it names files), got {value!r}')
        return value
