"""params.RuntimeParameters on a real rclpy node: live, start-up only, refused, applied."""

from flmpc_ros.core.config import ParamSpec, Settings
from flmpc_ros.ros import params
import pytest
import rclpy
from rclpy.parameter import Parameter

SCHEMA = (
    ParamSpec('rate_hz', 'float', 'Hz', 'a rate', 0.0, 1000.0, low_open=True),
    ParamSpec('mode', 'str', '-', 'a mode', choices=('a', 'b')),
    ParamSpec('low', 'float', '-', 'lower bound', -10.0, 10.0),
    ParamSpec('high', 'float', '-', 'upper bound', -10.0, 10.0),
    ParamSpec('port', 'str', '-', 'read once'),
)
DEFAULTS = {'rate_hz': 100.0, 'mode': 'a', 'low': -1.0, 'high': 1.0, 'port': 'udp:1'}
LIVE = ('rate_hz', 'mode', 'low', 'high')


def _check(settings):
    if settings['low'] >= settings['high']:
        raise ValueError(f"low={settings['low']} must be below high={settings['high']}")


@pytest.fixture(name='node')
def node_fixture():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('runtime_parameters_test', context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def _guard(node, applied, prepare=None):
    values = params.declare_schema(node, SCHEMA, DEFAULTS, live=LIVE)
    return params.RuntimeParameters(
        node, SCHEMA, Settings(SCHEMA, values, _check), LIVE,
        apply=lambda old, new, changed, prepared: applied.append((dict(old), dict(new),
                                                                  changed, prepared)),
        prepare=prepare)


def test_a_live_value_is_taken_and_applied_once_accepted(node):
    applied = []
    guard = _guard(node, applied)
    [result] = node.set_parameters([Parameter('rate_hz', value=50.0)])
    assert result.successful
    assert node.get_parameter('rate_hz').value == 50.0 == guard.settings['rate_hz']
    [(old, new, changed, _)] = applied
    assert old['rate_hz'] == 100.0 and new['rate_hz'] == 50.0 and changed == {'rate_hz'}


def test_a_start_up_parameter_is_refused_and_nothing_changes(node):
    applied = []
    guard = _guard(node, applied)
    [result] = node.set_parameters([Parameter('port', value='udp:2')])
    assert not result.successful
    assert result.reason == 'port is read at start-up: restart the node'
    assert node.get_parameter('port').value == 'udp:1' == guard.settings['port']
    # the same value again is no change, and passes
    [result] = node.set_parameters([Parameter('port', value='udp:1')])
    assert result.successful and not applied
    assert 'read at start-up' in node.describe_parameter('port').description
    assert 'read at start-up' not in node.describe_parameter('mode').description


@pytest.mark.parametrize('name, value, reason', [
    ('mode', 'c', 'expected one of a, b'),
    ('rate_hz', 0.0, 'outside (0.0, 1000.0]'),       # an open bound only the schema knows
    ('low', 2.0, 'must be below high'),              # the cross-parameter check
])
def test_a_bad_value_is_refused_with_the_schema_reason_and_the_old_value_stays(
        node, name, value, reason):
    applied = []
    guard = _guard(node, applied)
    [result] = node.set_parameters([Parameter(name, value=value)])
    assert not result.successful and reason in result.reason
    assert node.get_parameter(name).value == DEFAULTS[name] == guard.settings[name]
    assert not applied


def test_an_atomic_set_is_checked_as_a_whole(node):
    applied = []
    guard = _guard(node, applied)
    result = node.set_parameters_atomically([Parameter('low', value=2.0),
                                             Parameter('high', value=3.0)])
    assert result.successful and (guard.settings['low'], guard.settings['high']) == (2.0, 3.0)
    result = node.set_parameters_atomically([Parameter('mode', value='b'),
                                             Parameter('port', value='udp:3')])
    assert not result.successful and 'port' in result.reason
    assert node.get_parameter('mode').value == 'a'  # nothing of a refused set is taken


def test_what_prepare_refuses_is_refused_and_what_it_builds_reaches_apply(node):
    applied = []

    def prepare(settings, changed):
        if settings['mode'] == 'b' and settings['rate_hz'] > 500.0:
            raise ValueError('mode b runs at most 500 Hz')
        return f"built for {settings['mode']}"
    _guard(node, applied, prepare)
    node.set_parameters([Parameter('rate_hz', value=600.0)])
    [result] = node.set_parameters([Parameter('mode', value='b')])
    assert not result.successful and result.reason == 'mode b runs at most 500 Hz'
    assert node.get_parameter('mode').value == 'a'
    assert applied[-1][3] == 'built for a'


def test_rclpy_own_parameters_pass_untouched(node):
    _guard(node, [])
    [result] = node.set_parameters([Parameter('use_sim_time', value=True)])
    assert result.successful


def test_a_live_name_outside_the_schema_is_a_programming_error(node):
    values = params.declare_schema(node, SCHEMA, DEFAULTS)
    with pytest.raises(ValueError, match='not in the schema'):
        params.RuntimeParameters(node, SCHEMA, Settings(SCHEMA, values), ('rate', 'mode'))
