"""
Every parameter of every executable, set at run time through the real parameter services.

For each node of the package (controller, sim_node, reference, mavlink_bridge,
px4_dds_bridge, recorder) started as a process on its own domain, each parameter of its
schema is set through ``<node>/set_parameters`` and read back through
``<node>/get_parameters``:

- a parameter its node takes live (the module's ``LIVE_PARAMETERS``): a valid new value
  is taken and read back; an invalid one is refused with a reason and the old value
  stays;
- any other parameter is read at start-up: a new value is refused with "read at
  start-up: restart the node" and the old value stays, so no set reports success
  without an effect.

The values come from each parameter's ``ParamSpec`` (another choice, a number inside
the range, a flipped bool; out of range, an unknown choice, a wrong length). The
behaviour behind the live values the issue named is checked on the wire for the
reference's rate and scenario.
"""

import importlib
import importlib.util
import math
import socket

from flmpc_ros.core.config import ParamSpec
from flmpc_ros.ros import topics
from geometry_msgs.msg import Vector3Stamped
import pytest
from support.ros_helpers import publish_rate, ros_processes_fixture  # noqa: F401 - fixture
from support.ros_helpers import RosClient

pytestmark = [pytest.mark.integration, pytest.mark.slow]

START_TIMEOUT_S = 60.0
STARTUP_REASON = 'read at start-up: restart the node'
BELOW_ITS_PEER = ('control_horizon',)
# a valid new value that keeps the node running: the recorder stops after max_duration_s,
# sim_node at max_sim_time_s
VALID_VALUES = {'max_duration_s': 3600.0, 'max_sim_time_s': 1e6}
# a live value that needs an optional package: refused, with the package named, without it
NEEDS = {('mavros_output', 'attitude'): 'mavros_msgs', ('mavros_output', 'rates'): 'mavros_msgs',
         ('mavros_output', 'attitude_rates'): 'mavros_msgs'}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _schema(module_name: str):
    module = importlib.import_module(module_name)
    return module, module.PARAMETER_SCHEMA


# executable, module, node name, extra -p values it needs to start alone
EXECUTABLES = [
    ('controller', 'flmpc_ros.ros.controller_node', 'controller', {}),
    ('sim_node', 'sim_node.sim_node', 'sim_node', {}),
    ('reference', 'sim_node.reference', 'reference', {}),
    ('mavlink_bridge', 'msg_bridge.bridge', 'mavlink_bridge',
     {'connection': 'udpin:127.0.0.1:{port}'}),
    ('px4_dds_bridge', 'msg_bridge.px4_dds_bridge', 'px4_dds_bridge', {}),
    ('recorder', 'flmpc_ros.ros.recorder', 'recorder', {'output': '{tmp}/bag'}),
]


def _nudged(spec: ParamSpec, number: float, kind_int: bool = False):
    """Return a number near ``number`` inside the spec's range, different from it."""
    low = -math.inf if spec.low is None else spec.low
    high = math.inf if spec.high is None else spec.high
    if kind_int:
        return int(number + 1) if number + 1 <= high else int(number - 1)
    for candidate in (number * 0.9 if number else 0.5, number * 1.1, number + 0.1,
                      number - 0.1, (low + high) / 2 if math.isfinite(low + high) else 1.0):
        inside = (candidate > low if spec.low_open else candidate >= low) and candidate <= high
        if inside and candidate != number:
            return float(candidate)
    raise AssertionError(f'{spec.name}: no other value inside its range')


def valid_other(spec: ParamSpec, current):
    """Return a valid value of ``spec`` different from ``current``."""
    if spec.name in VALID_VALUES:
        return VALID_VALUES[spec.name]
    if spec.kind == 'bool':
        return not current
    if spec.kind == 'str':
        if spec.choices:
            return next(choice for choice in spec.choices if choice != current)
        return 'case1' if 'scenario' in spec.name else f'{current}_other'
    if spec.kind == 'int':
        if spec.name in BELOW_ITS_PEER:  # Nc <= Np: one less stays valid
            return current - 1
        return _nudged(spec, current, kind_int=True)
    if spec.kind == 'float':
        return _nudged(spec, current)
    return [_nudged(spec, value) for value in current]


def invalid(spec: ParamSpec, current):
    """Return a value the schema refuses (same ROS type), or None if there is none."""
    if spec.kind == 'str':
        return 'bogus_choice' if spec.choices else None
    if spec.kind in ('int', 'float'):
        cast = int if spec.kind == 'int' else float
        if spec.high is not None:
            return cast(spec.high + 1)
        if spec.low is not None:
            return cast(spec.low - 1)
        return None
    if spec.kind == 'float_array':
        if spec.length is not None:
            return [float(v) for v in current] + [0.0]
        if spec.high is not None:
            return [float(spec.high + 1)] * max(1, len(current))
    return None


def _same(read, wanted) -> bool:
    if isinstance(wanted, (list, tuple)):
        return len(read) == len(wanted) and all(_same(a, b) for a, b in zip(read, wanted))
    if isinstance(wanted, float) or isinstance(read, float):
        return abs(float(read) - float(wanted)) <= 1e-9 * max(1.0, abs(float(wanted)))
    return read == wanted


def _start(ros_processes, exe, extra, domain_id, tmp_path):
    values = {name: value.format(port=_free_udp_port(), tmp=tmp_path)
              for name, value in extra.items()}
    return ros_processes(exe, domain_id, params=values)


@pytest.mark.parametrize('index', range(len(EXECUTABLES)), ids=[e[0] for e in EXECUTABLES])
def test_every_parameter_is_taken_live_or_refused_as_read_at_start_up(
        ros_processes, tmp_path, index):
    exe, module_name, node_name, extra = EXECUTABLES[index]
    try:
        module, schema = _schema(module_name)
    except ImportError as error:  # px4_dds_bridge without px4_msgs
        pytest.skip(f'{exe}: {error}')
    live = set(module.LIVE_PARAMETERS)
    domain_id = 160 + index
    proc = _start(ros_processes, exe, extra, domain_id, tmp_path)
    failures = []
    with RosClient(domain_id, f'params_{exe}') as ros:
        names = [spec.name for spec in schema]
        current = ros.get_parameters(f'/{node_name}', names, timeout=START_TIMEOUT_S)
        for spec in schema:
            before = current[spec.name]
            new = valid_other(spec, before)
            [result] = ros.set_parameters(f'/{node_name}', {spec.name: new}, timeout=20.0)
            read = ros.get_parameters(f'/{node_name}', [spec.name], timeout=20.0)[spec.name]
            missing = NEEDS.get((spec.name, new)) if isinstance(new, str) else None
            if spec.name in live and missing and importlib.util.find_spec(missing) is None:
                if result.successful or missing not in result.reason or \
                        not _same(read, before):
                    failures.append(f'{spec.name}: {new!r} without {missing} -> '
                                    f'{result.successful} {result.reason!r}, read {read!r}')
            elif spec.name in live:
                if not result.successful or not _same(read, new):
                    failures.append(f'{spec.name}: live, set {new!r} -> '
                                    f'{result.successful} {result.reason!r}, read {read!r}')
                    continue
                current[spec.name] = before = read
                bad = invalid(spec, before)
                if bad is None:
                    continue
                [result] = ros.set_parameters(f'/{node_name}', {spec.name: bad}, timeout=20.0)
                read = ros.get_parameters(f'/{node_name}', [spec.name],
                                          timeout=20.0)[spec.name]
                if result.successful or not result.reason or not _same(read, before):
                    failures.append(f'{spec.name}: invalid {bad!r} -> {result.successful} '
                                    f'{result.reason!r}, read {read!r}')
            elif result.successful or STARTUP_REASON not in result.reason or \
                    not _same(read, before):
                failures.append(f'{spec.name}: start-up only, set {new!r} -> '
                                f'{result.successful} {result.reason!r}, read {read!r}')
    assert proc.poll() is None, f'{exe} exited'
    assert not failures, '\n'.join(failures)


def _setpoints(ros):
    return ros.collect_publish_times(topics.SETPOINT_EULER, Vector3Stamped,
                                     topics.qos(topics.SETPOINT_EULER))


def test_the_reference_takes_a_new_rate_and_scenario_at_once(ros_processes):
    from sim_node.reference import setpoint_message
    from flmpc_ros.sim.scenario import load_scenario, resolve_scenario
    domain_id = 170
    ros_processes('reference', domain_id, params={'rate_hz': 100.0, 'scenario': 'case2'})
    with RosClient(domain_id, 'reference_live') as ros:
        published = _setpoints(ros)
        assert ros.spin_until(lambda: len(published) > 50, START_TIMEOUT_S)
        result = ros.set_parameters_atomically('/reference',
                                               {'rate_hz': 20.0, 'scenario': 'case1'})
        assert result.successful, result.reason
        changed = published[-1][0]
        ros.spin_for(3.0)
        assert publish_rate(published, changed - 2.0, changed) == pytest.approx(100.0, rel=0.1)
        assert publish_rate(published, changed + 0.5, changed + 3.0) == \
            pytest.approx(20.0, rel=0.1)
        # case1's pitch and yaw references are constants: every new setpoint carries them
        stamp = published[0][1].header.stamp
        case1 = setpoint_message(load_scenario(resolve_scenario('case1')), 0.0, stamp).vector
        case2 = load_scenario(resolve_scenario('case2'))
        after = [msg.vector for t, msg in published if t > changed + 0.2]
        assert after and all(v.y == pytest.approx(case1.y, abs=1e-9)
                             and v.z == pytest.approx(case1.z, abs=1e-9) for v in after)
        before = [msg.vector for t, msg in published if t < changed]
        assert any(abs(v.y - case1.y) > 1e-3 or abs(v.z - case1.z) > 1e-3 for v in before), \
            'case2 gives the same pitch and yaw: this check would prove nothing'
        assert case2.name == 'case2'
        # an unknown scenario is refused, and the node keeps case1
        [result] = ros.set_parameters('/reference', {'scenario': 'nonexistent'})
        assert not result.successful and 'nonexistent' in result.reason
        assert ros.get_parameters('/reference', ['scenario'])['scenario'] == 'case1'
