"""
Tests of flmpc_ros.core.config: the shipped files, their comments and the validation.

The shipped YAML files are read both through the loader and as plain text, so
that the per-line unit and range comments can be checked against the schema.
"""

from pathlib import Path
import re

from flmpc_ros.core.config import (
    CONTROLLER_SCHEMA, load_controller_settings, load_quadrotor_params, ParamSpec,
    read_parameter_file, Settings)
from flmpc_ros.core.model import QuadrotorParams
import numpy as np
import pytest
import yaml

CONFIG_DIR = Path(__file__).resolve().parents[3] / 'config'
CONTROLLER_FILE = CONFIG_DIR / 'flmpc.yaml'
QUADROTOR_FILE = CONFIG_DIR / 'quadrotor.yaml'
QUADROTOR_NAMES = {'mass', 'ixx', 'iyy', 'izz', 'arm_length', 'gravity'}
SCHEMA = {spec.name: spec for spec in CONTROLLER_SCHEMA}

_LINE = re.compile(r'^(?P<indent> *)(?P<key>[^\s:#][^:#]*?):(?:\s+(?P<value>[^#\s][^#]*?))?'
                   r'\s*(?:#\s*(?P<comment>.*))?$')
_INTERVAL = re.compile(r'^(?P<open>[\[(])\s*(?P<low>[^,\])]+?)\s*,\s*(?P<high>[^\])]+?)\s*'
                       r'(?P<close>[\])])')


@pytest.fixture(autouse=True)
def _shipped_config_dir(monkeypatch):
    """Make the loader use the source tree's config directory."""
    monkeypatch.delenv('FLMPC_CONFIG_DIR', raising=False)


def _leaf_lines(path):
    """Return (dotted name, value, comment or None) of each line setting a leaf value."""
    stack = []
    leaves = []
    for raw in path.read_text().splitlines():
        if not raw.strip() or raw.lstrip().startswith('#'):
            continue
        match = _LINE.match(raw)
        assert match, f'{path.name}: cannot parse line {raw!r}'
        indent = len(match['indent'])
        while stack and stack[-1][0] >= indent:
            stack.pop()
        key = match['key']
        if match['value'] is None:
            stack.append((indent, key))
            continue
        parents = [name for _, name in stack if name not in ('/**', 'ros__parameters')]
        leaves.append(('.'.join(parents + [key]), match['value'], match['comment']))
    return leaves


def _shipped_flat(path):
    """Return the flat parameters of a shipped file, read with plain yaml."""
    document = yaml.safe_load(path.read_text())

    def flatten(tree, prefix=''):
        flat = {}
        for key, value in tree.items():
            if isinstance(value, dict):
                flat.update(flatten(value, f'{prefix}{key}.'))
            else:
                flat[f'{prefix}{key}'] = value
        return flat

    return flatten(document['/**']['ros__parameters'])


def _write(tmp_path, text, name='user.yaml'):
    """Write a user parameter file and return its path."""
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_controller_file_loads_and_matches_schema():
    """Every key of flmpc.yaml is in CONTROLLER_SCHEMA and every schema entry is in the file."""
    flat = _shipped_flat(CONTROLLER_FILE)
    assert set(flat) == set(SCHEMA)
    assert read_parameter_file(CONTROLLER_FILE) == flat
    settings = load_controller_settings()
    assert set(settings) == set(SCHEMA)
    for name, value in flat.items():
        got = settings[name]
        if isinstance(value, list):
            np.testing.assert_array_equal(got, np.array(value, dtype=float), err_msg=name)
        else:
            assert got == value, name


def test_shipped_controller_values_are_the_papers():
    """The shipped file holds the paper's Table 1 / Section 4 settings."""
    settings = load_controller_settings()
    assert settings['controller_type'] == 'flmpc'
    assert settings['ts'] == 0.01
    assert settings['prediction_horizon'] == 10
    assert settings['control_horizon'] == 10
    np.testing.assert_array_equal(settings['fl_gains'], [1.414] * 3)
    np.testing.assert_array_equal(settings['rate_max'], [1.5] * 3)
    np.testing.assert_array_equal(settings['flmpc.q'], [100, 1, 100, 1, 25, 1])
    np.testing.assert_array_equal(settings['flmpc.r'], [1e-3] * 3)
    np.testing.assert_array_equal(settings['lmpc.q'], [100, 100, 25, 1, 1, 1])
    np.testing.assert_array_equal(settings['lmpc.r'], [10.0] * 3)


def test_shipped_quadrotor_file_loads_and_matches_schema():
    """quadrotor.yaml has exactly the QuadrotorParams fields and the paper's Table 1 values."""
    flat = _shipped_flat(QUADROTOR_FILE)
    assert set(flat) == QUADROTOR_NAMES
    assert set(QuadrotorParams.__dataclass_fields__) == QUADROTOR_NAMES
    params = load_quadrotor_params()
    assert isinstance(params, QuadrotorParams)
    assert params == QuadrotorParams(mass=0.8, ixx=9.7e-3, iyy=9.7e-3, izz=1.7e-2,
                                     arm_length=0.06, gravity=9.81)


def test_text_parser_sees_every_shipped_leaf():
    """The line parser used below finds exactly the leaves yaml finds."""
    for path in (CONTROLLER_FILE, QUADROTOR_FILE):
        names = [name for name, _, _ in _leaf_lines(path)]
        assert len(names) == len(set(names))
        assert set(names) == set(_shipped_flat(path))


def _number(text):
    """Return a range bound as a float, or None if it is symbolic (e.g. Np)."""
    try:
        return float(text)
    except ValueError:
        return None


def _check_comment(spec, comment):
    """Assert that a YAML comment starts with the units and states the spec's range."""
    where = f'{spec.name}: comment {comment!r}'
    assert comment, f'{spec.name}: no trailing comment'
    units, _, rest = comment.partition(',')
    assert units.strip() == spec.units, where
    rest = rest.strip()
    if spec.kind == 'bool':
        return  # true/false is its own range
    if spec.kind == 'str':
        for choice in spec.choices:
            assert re.search(rf'\b{re.escape(choice)}\b', rest), f'{where} lacks {choice!r}'
        return
    interval = _INTERVAL.match(rest)
    assert interval, f'{where} has no [low, high] range'
    assert (interval['open'] == '(') == spec.low_open, where
    assert interval['close'] == ']', where
    low, high = _number(interval['low']), _number(interval['high'])
    assert low == spec.low, where
    if high is None:
        assert spec.name == 'control_horizon' and interval['high'] == 'Np', where
    else:
        assert high == spec.high, where


def test_every_controller_leaf_line_has_units_and_range_comment():
    """Each leaf line of flmpc.yaml ends in '# units, range' matching CONTROLLER_SCHEMA."""
    for name, _, comment in _leaf_lines(CONTROLLER_FILE):
        _check_comment(SCHEMA[name], comment)


def test_every_quadrotor_leaf_line_has_units_and_range_comment():
    """Each leaf line of quadrotor.yaml ends in '# units, (0, high]: ...'."""
    expected_units = {'mass': 'kg', 'ixx': 'kg*m^2', 'iyy': 'kg*m^2', 'izz': 'kg*m^2',
                      'arm_length': 'm', 'gravity': 'm/s^2'}
    for name, _, comment in _leaf_lines(QUADROTOR_FILE):
        assert comment, f'{name}: no trailing comment'
        units, _, rest = comment.partition(',')
        assert units.strip() == expected_units[name], comment
        interval = _INTERVAL.match(rest.strip())
        assert interval, f'{name}: no range in {comment!r}'
        assert interval['open'] == '(' and float(interval['low']) == 0.0, comment
        with pytest.raises(ValueError, match=name):
            load_quadrotor_params(overrides={name: 0.0})
        load_quadrotor_params(overrides={name: float(interval['high'])})
        with pytest.raises(ValueError, match=name):
            load_quadrotor_params(overrides={name: float(interval['high']) * 1.01})


def test_user_file_overrides_one_value(tmp_path):
    """A user file changes only the values it sets; a node section wins over /**."""
    path = _write(tmp_path, '/**:\n  ros__parameters:\n    ts: 0.02\n    flmpc:\n'
                            '      r: [0.01, 0.02, 0.03]\n'
                            'flmpc_controller:\n  ros__parameters:\n    ts: 0.005\n')
    shipped = load_controller_settings()
    settings = load_controller_settings(path)
    assert settings['ts'] == 0.02
    np.testing.assert_array_equal(settings['flmpc.r'], [0.01, 0.02, 0.03])
    for name in shipped:
        if name not in ('ts', 'flmpc.r'):
            np.testing.assert_array_equal(settings[name], shipped[name], err_msg=name)
    assert load_controller_settings(path, node_name='flmpc_controller')['ts'] == 0.005
    assert load_controller_settings(path, overrides={'ts': 0.03})['ts'] == 0.03


def test_user_file_overrides_quadrotor_value(tmp_path):
    """A user quadrotor file changes one inertia."""
    path = _write(tmp_path, '/**:\n  ros__parameters:\n    izz: 0.02\n')
    params = load_quadrotor_params(path)
    assert params.izz == 0.02
    assert params.ixx == 9.7e-3
    assert load_quadrotor_params(overrides={'mass': 1.2}).mass == 1.2


def test_settings_replace_and_raw():
    """Check that replace() re-validates, raw() holds tuples, arrays are numpy arrays."""
    settings = load_controller_settings()
    changed = settings.replace(osqp__max_iter=100, ts=0.02)
    assert changed['osqp.max_iter'] == 100
    assert changed['ts'] == 0.02
    assert settings['ts'] == 0.01
    assert isinstance(settings.raw()['flmpc.q'], tuple)
    assert isinstance(settings['flmpc.q'], np.ndarray)
    with pytest.raises(ValueError, match='ts'):
        settings.replace(ts=-1.0)
    with pytest.raises(ValueError, match='control_horizon'):
        settings.updated({'control_horizon': 11})


BAD_VALUES = [
    ('negative weight', {'flmpc.q': [100.0, 1.0, -1.0, 1.0, 25.0, 1.0]}, 'flmpc.q'),
    ('negative terminal weight', {'lmpc.s': [-1.0] * 6}, 'lmpc.s'),
    ('R = 0', {'flmpc.r': [0.0, 0.001, 0.001]}, 'flmpc.r'),
    ('R = 0 ampc', {'ampc.r': [0.0, 0.0, 0.0]}, 'ampc.r'),
    ('Nc > Np', {'control_horizon': 11}, 'control_horizon'),
    ('Nc > Np both set', {'prediction_horizon': 5, 'control_horizon': 6}, 'control_horizon'),
    ('Ts = 0', {'ts': 0.0}, 'ts'),
    ('Ts < 0', {'ts': -0.01}, 'ts'),
    ('torque_min above torque_max', {'torque_min': [-1.0, 0.5, -1.0],
                                     'torque_max': [1.0, 0.2, 1.0]}, 'torque_min'),
    ('torque_min equal torque_max', {'torque_min': [-1.0, 0.0, -1.0],
                                     'torque_max': [1.0, 0.0, 1.0]}, 'torque_min'),
    ('rate_min equal rate_max', {'rate_min': [0.0, -1.5, -1.5],
                                 'rate_max': [0.0, 1.5, 1.5]}, 'rate_min'),
    ('wrong array length', {'fl_gains': [1.414, 1.414]}, 'fl_gains'),
    ('wrong weight length', {'flmpc.q': [1.0] * 5}, 'flmpc.q'),
    ('scalar for array', {'torque_max': 1.0}, 'torque_max'),
    ('NaN', {'ts': float('nan')}, 'ts'),
    ('NaN in array', {'flmpc.s': [1.0, float('nan'), 1.0, 1.0, 1.0, 1.0]}, 'flmpc.s'),
    ('inf', {'rate_slack_weight': float('inf')}, 'rate_slack_weight'),
    ('string for number', {'ts': '0.01'}, 'ts'),
    ('string in array', {'fl_gains': [1.0, 'a', 1.0]}, 'fl_gains'),
    ('bool for int', {'prediction_horizon': True}, 'prediction_horizon'),
    ('bool for float', {'ts': True}, 'ts'),
    ('float for int', {'osqp.max_iter': 10.5}, 'osqp.max_iter'),
    ('int for bool', {'yaw_wrap': 1}, 'yaw_wrap'),
    ('unknown name', {'flmpc.qq': [1.0] * 6}, 'flmpc.qq'),
    ('unknown controller_type', {'controller_type': 'pid'}, 'controller_type'),
    ('unknown constraint_mode', {'constraint_mode': 'box'}, 'constraint_mode'),
    ('guard too large', {'theta_guard_deg': 90.0}, 'theta_guard_deg'),
]


@pytest.mark.parametrize('overrides, name', [case[1:] for case in BAD_VALUES],
                         ids=[case[0] for case in BAD_VALUES])
def test_bad_override_refused_naming_parameter(overrides, name):
    """Each bad value is refused with a ValueError that names the parameter."""
    with pytest.raises(ValueError, match=re.escape(name)):
        load_controller_settings(overrides=overrides)


@pytest.mark.parametrize('overrides, name', [case[1:] for case in BAD_VALUES],
                         ids=[case[0] for case in BAD_VALUES])
def test_bad_value_in_user_file_refused(tmp_path, overrides, name):
    """The same bad values are refused when they come from a user YAML file."""
    lines = ['/**:', '  ros__parameters:']
    for key, value in overrides.items():
        if isinstance(value, float) and not np.isfinite(value):
            text = '.nan' if np.isnan(value) else '.inf'
        elif isinstance(value, list):
            text = '[' + ', '.join('.nan' if isinstance(item, float) and np.isnan(item)
                                   else repr(item) for item in value) + ']'
        else:
            text = yaml.safe_dump(value, default_flow_style=True).strip()
            text = text.removesuffix('...').strip()
        lines.append(f'    {key!r}: {text}'.replace("'", '"'))
    path = _write(tmp_path, '\n'.join(lines) + '\n')
    assert set(read_parameter_file(path)) == set(overrides)
    with pytest.raises(ValueError, match=re.escape(name)):
        load_controller_settings(path)


def test_yaml_string_value_is_not_taken_as_number(tmp_path):
    """A quoted number in a user file is a string and is refused for a float parameter."""
    path = _write(tmp_path, '/**:\n  ros__parameters:\n    ts: "0.01"\n')
    with pytest.raises(ValueError, match=r'ts: expected a number'):
        load_controller_settings(path)


def test_bad_quadrotor_values_refused():
    """Negative inertia, NaN, strings and unknown names are refused for the plant file."""
    for overrides, name in (({'ixx': -1e-3}, 'ixx'), ({'mass': float('nan')}, 'mass'),
                            ({'izz': '0.017'}, 'izz'), ({'ixy': 1e-3}, 'ixy')):
        with pytest.raises(ValueError, match=name):
            load_quadrotor_params(overrides=overrides)


def test_missing_parameter_refused():
    """A Settings built without one schema entry names the missing parameter."""
    values = dict(load_controller_settings().raw())
    del values['ts']
    with pytest.raises(ValueError, match=r"missing parameter\(s\): \['ts'\]"):
        Settings(CONTROLLER_SCHEMA, values)


@pytest.mark.parametrize('text', [
    '/**:\n  ros__parameters:\n    ts: [0.01\n',
    '/**:\n  ros__parameters:\n   ts: 0.01\n  bad indent: : :\n',
    '/**: {ros__parameters: {ts: 0.01}\n',
    '\t/**:\n',
])
def test_malformed_yaml_refused(tmp_path, text):
    """A file that is not valid YAML gives a ValueError naming the file."""
    path = _write(tmp_path, text, 'broken.yaml')
    with pytest.raises(ValueError, match='broken.yaml: cannot read parameter file'):
        read_parameter_file(path)
    with pytest.raises(ValueError, match='broken.yaml: cannot read parameter file'):
        load_controller_settings(path)


@pytest.mark.parametrize('text', [
    '/**:\n  ts: 0.01\n',
    '/**:\n  ros__parameters: 3\n',
    'flmpc_controller:\n  ros__parameters:\n    ts: 0.01\n',
    'other_node:\n  ts: 0.01\n',
    '- ts\n- 0.01\n',
    '',
])
def test_file_without_ros_parameters_refused(tmp_path, text):
    """A file without a /** (or the node's) ros__parameters mapping is refused."""
    path = _write(tmp_path, text, 'noparams.yaml')
    with pytest.raises(ValueError, match='noparams.yaml'):
        read_parameter_file(path)
    with pytest.raises(ValueError, match='noparams.yaml'):
        load_controller_settings(path)


def test_missing_file_refused(tmp_path):
    """A path that does not exist gives a ValueError naming it."""
    with pytest.raises(ValueError, match='absent.yaml'):
        read_parameter_file(tmp_path / 'absent.yaml')


def test_param_spec_range_text_and_validation():
    """Check that ParamSpec states open and closed bounds and validates kinds."""
    spec = ParamSpec('x', 'float', 's', 'test', 0.0, 1.0, low_open=True)
    assert spec.range_text() == '(0.0, 1.0]'
    assert spec.validate(1) == 1.0
    assert isinstance(spec.validate(1), float)
    with pytest.raises(ValueError, match=r'x: 0.0 is outside \(0.0, 1.0\] s'):
        spec.validate(0.0)
    closed = ParamSpec('y', 'int', 'steps', 'test', 1, 5)
    assert closed.range_text() == '[1, 5]'
    assert closed.validate(np.int64(5)) == 5
    with pytest.raises(ValueError, match='y'):
        closed.validate(6)
    with pytest.raises(ValueError, match='unknown parameter kind'):
        ParamSpec('z', 'complex', '-', 'test').validate(1)
