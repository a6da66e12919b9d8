"""
Every launch configuration, started as ros2 launch would start it, reads back as intended.

Each configuration is evaluated from the launch file itself with the launch_ros
stand-in (``support.launch_emulation``: launch_ros is not on PyPI) and its command
lines are started as real processes over real DDS. Every parameter the wiring
overrides is then read back through the nodes' own parameter services and compared
with the intended value; the files' other values are compared with what rcl's rule,
as the stand-in applies it, predicts. This is the test that would have caught the
lockstep launch whose controller ran ``loop_mode: timer``.
"""

import os
from pathlib import Path
import socket

from flmpc_ros.ros import processes, topics, wiring
from flmpc_ros.ros.messages import stamp_s
from geometry_msgs.msg import WrenchStamped
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from support import launch_emulation
from support.launch_emulation import effective_parameters
from support.ros_helpers import RosClient
import yaml

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0

CASES = [
    ('closed_loop.launch.py', {}),
    ('closed_loop.launch.py', {'lockstep': 'true'}),
    ('closed_loop.launch.py', {'namespace': '/uav1'}),
    ('closed_loop.launch.py', {'lockstep': 'true', 'namespace': '/uav2'}),
    ('closed_loop.launch.py', {'controller': 'lmpc'}),
    ('closed_loop.launch.py', {'controller': 'ampc'}),
    ('closed_loop.launch.py', {'controller': 'cascaded', 'lockstep': 'true'}),
    ('sitl.launch.py', {'autopilot': 'px4', 'mask_mode': 'attitude'}),
    ('sitl.launch.py', {'autopilot': 'px4', 'mask_mode': 'rates'}),
    ('sitl.launch.py', {'autopilot': 'px4', 'mask_mode': 'attitude_rates'}),
    ('sitl.launch.py', {'autopilot': 'ardupilot', 'mask_mode': 'attitude'}),
    ('sitl.launch.py', {'autopilot': 'ardupilot', 'mask_mode': 'rates'}),
    ('sitl.launch.py', {'autopilot': 'ardupilot', 'mask_mode': 'attitude_rates'}),
]


def _share() -> Path:
    return Path(os.environ.get('VIRTUAL_ENV', '')) / 'share' / 'flmpc_ros'


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.fixture(name='launched')
def launched_fixture(monkeypatch, tmp_path):
    """Yield ``start(file, arguments, domain) -> {fully qualified node: command}``."""
    launch_emulation.install_fake_launch(monkeypatch, _share())
    lib = processes.installed_executable('controller').parent
    started = []

    def start(file_name, arguments, domain_id):
        commands = launch_emulation.run_launch_file(
            ROOT / 'launch' / file_name, arguments, lib, tmp_path)
        by_node = {}
        for command in commands:
            name = next(w.split(':=', 1)[1] for w in command if w.startswith('__node:='))
            namespace = next((w.split(':=', 1)[1] for w in command if w.startswith('__ns:=')),
                             '')
            by_node[f'{namespace}/{name}'] = command
            started.append(processes.start_process(command, domain_id,
                                                   tmp_path / f'{name}.log'))
        return by_node

    yield start
    processes.stop_processes(started)


def _with_free_connection(file_name, arguments):
    if file_name != 'sitl.launch.py':
        return dict(arguments)
    if arguments.get('autopilot') == 'ardupilot':
        return {**arguments, 'connection': f'tcp:127.0.0.1:{_free_port(socket.SOCK_STREAM)}'}
    return {**arguments, 'connection': f'udpin:127.0.0.1:{_free_port()}'}


def _intended(file_name, arguments):
    """Return {fully qualified node: the wiring's overrides} for this configuration."""
    if file_name == 'closed_loop.launch.py':
        values = {a.name: a.default for a in wiring.CLOSED_LOOP_ARGUMENTS}
        specs = wiring.closed_loop_from_arguments({**values, **arguments})
    else:
        values = {a.name: a.default for a in wiring.SITL_ARGUMENTS}
        specs = wiring.sitl_from_arguments({**values, **arguments})
    return {f'{spec.namespace}/{spec.name}': dict(spec.overrides) for spec in specs}


def _same(read, wanted) -> bool:
    if isinstance(wanted, (list, tuple)):
        return len(read) == len(wanted) and all(_same(a, b) for a, b in zip(read, wanted))
    if isinstance(wanted, float) or isinstance(read, float):
        return abs(float(read) - float(wanted)) <= 1e-12 * max(1.0, abs(float(wanted)))
    return read == wanted


@pytest.mark.parametrize('index', range(len(CASES)),
                         ids=[f'{f.split(".")[0]}-{a}' for f, a in CASES])
def test_overrides_read_back_through_the_parameter_services(launched, index):
    file_name, arguments = CASES[index]
    arguments = _with_free_connection(file_name, arguments)
    domain_id = 210 + index
    commands = launched(file_name, arguments, domain_id)
    intended = _intended(file_name, arguments)
    assert set(commands) == set(intended)
    with RosClient(domain_id, 'readback') as ros:
        for node, command in commands.items():
            predicted = effective_parameters(command)
            names = sorted(predicted)
            read = ros.get_parameters(node, names, timeout=START_TIMEOUT_S)
            for name, value in intended[node].items():
                assert _same(read[name], value), \
                    f'{node} {name}: read {read[name]!r}, intended {value!r}'
            # every value of the node's files: what rcl's rule (the stand-in) predicts
            for name in names:
                assert _same(read[name], predicted[name]), f'{node} {name}'


def test_a_node_section_after_a_wildcard_file_beats_the_launch_dict_in_real_rcl(tmp_path):
    """
    Check the stand-in's precedence rule against real rcl, on the old file layout.

    The old controller_node.yaml (a /**/controller section) given after flmpc.yaml
    (/**) and before the launch's dict (/**): rcl applies /** first, so the file's
    loop_mode beats the override. The stand-in predicts the same.
    """
    document = yaml.safe_load((_share() / 'config' / 'controller_node.yaml').read_text())
    old = tmp_path / 'old_controller_node.yaml'
    old.write_text(yaml.safe_dump({'/**/controller': document['/**']}))
    overrides = tmp_path / 'launch_dict.yaml'
    overrides.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'loop_mode': 'per_state', 'reliable_state': True}}}))
    lib = processes.installed_executable('controller').parent
    command = [str(lib / 'controller'), '--ros-args', '-r', '__node:=controller',
               '--params-file', str(_share() / 'config' / 'flmpc.yaml'),
               '--params-file', str(old), '--params-file', str(overrides)]
    domain_id = 224
    proc = processes.start_process(command, domain_id, tmp_path / 'controller.log')
    try:
        with RosClient(domain_id, 'readback_old') as ros:
            read = ros.get_parameters('/controller', ['loop_mode', 'reliable_state'],
                                      timeout=START_TIMEOUT_S)
    finally:
        processes.stop_processes([proc])
    assert read == {'loop_mode': 'timer', 'reliable_state': False}
    predicted = effective_parameters(command)
    assert (predicted['loop_mode'], predicted['reliable_state']) == ('timer', False)


def test_lockstep_launch_runs_case_2_to_its_end(launched):
    """The configuration that hung: its /clock passes the scenario's duration."""
    domain_id = 225
    launched('closed_loop.launch.py', {'lockstep': 'true'}, domain_id)
    duration = 5.0   # config/scenarios/case2.yaml duration_s
    with RosClient(domain_id, 'clock_watch') as ros:
        clock = ros.collect(topics.CLOCK, Clock,
                            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        torques = ros.collect(topics.TORQUE_COMMAND, WrenchStamped,
                              topics.qos(topics.TORQUE_COMMAND))

        def sim_time():
            return stamp_s(clock[-1].clock) if clock else 0.0

        assert ros.spin_until(lambda: sim_time() >= duration, 180.0), \
            f'lockstep stalled at t = {sim_time():.3f} s'
    assert len(torques) >= 0.9 * duration / 0.01
