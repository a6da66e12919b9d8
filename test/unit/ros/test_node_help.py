"""Every node answers ``--help`` the same way: its parameters from its schema, exit 0."""

import importlib

from flmpc_ros.ros.params import constraint_text
import pytest

# executable -> (module, its NODE_HELP's schemas' names)
NODES = {
    'controller': 'flmpc_ros.ros.controller_node',
    'sim_node': 'sim_node.sim_node',
    'reference': 'sim_node.reference',
    'mavlink_bridge': 'msg_bridge.bridge',
    'px4_dds_bridge': 'msg_bridge.px4_dds_bridge',
    'recorder': 'flmpc_ros.ros.recorder',
}


def _module(name):
    if name == 'msg_bridge.px4_dds_bridge':
        pytest.importorskip('px4_msgs.msg')
    return importlib.import_module(name)


@pytest.mark.parametrize('executable', sorted(NODES))
def test_help_lists_every_schema_row_and_exits_zero(executable, capsys):
    module = _module(NODES[executable])
    # the ROS arguments would fail rclpy.init (no such file): exit 0 proves it never ran
    code = module.main([executable, '--help', '--ros-args', '--params-file', '/nonexistent'])
    out = capsys.readouterr().out
    assert code == 0
    assert out.startswith(f'usage: {executable}')
    rows = module.NODE_HELP.parameters()
    assert rows
    for spec, _default in rows:
        line = next((line for line in out.splitlines()
                     if line.startswith(f'  {spec.name} = ')), None)
        assert line is not None, spec.name
        assert constraint_text(spec) in line, line
        if spec.units != '-':
            assert f'units: {spec.units}' in line, line


@pytest.mark.parametrize('executable', sorted(NODES))
def test_an_unknown_option_is_refused_before_ros_starts(executable, capsys):
    module = _module(NODES[executable])
    assert module.main([executable, '--no-such-option']) == 2
    assert 'unrecognized arguments' in capsys.readouterr().err


def test_the_help_rows_are_the_declared_schemas():
    controller = _module('flmpc_ros.ros.controller_node')
    from flmpc_ros.core.config import CONTROLLER_SCHEMA, QUADROTOR_SCHEMA
    names = [spec.name for spec, _ in controller.NODE_HELP.parameters()]
    expected = controller.NODE_SCHEMA + CONTROLLER_SCHEMA + QUADROTOR_SCHEMA
    assert names == [spec.name for spec in expected]
    bridge = _module('msg_bridge.bridge')
    assert [spec.name for spec, _ in bridge.NODE_HELP.parameters()] == \
        [spec.name for spec in bridge.BRIDGE_SCHEMA]
