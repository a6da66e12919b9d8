"""wiring.px4_dds: the controller + px4_dds_bridge set-up, as launch and the CLIs render it."""

from pathlib import Path

from flmpc_ros.ros import topics, wiring
import pytest


def test_px4_dds_set_up():
    controller, bridge = wiring.px4_dds(px4_namespace='px4_1', namespace='uav1')
    assert controller.overrides['state_input'] == 'imu'
    assert controller.overrides['delay_compensation'] is True   # torque drives the plant
    assert controller.overrides['actuation_delay_s'] == wiring.PX4_TORQUE_ACTUATION_DELAY_S
    assert controller.overrides['rate_margin'] == [wiring.PX4_TORQUE_RATE_MARGIN] * 3
    assert (topics.STATE_IMU, topics.AUTOPILOT_IMU) in controller.remappings
    assert bridge.executable == 'px4_dds_bridge'
    assert bridge.parameter_files == ('px4_dds_bridge.yaml',)
    assert dict(bridge.overrides) == {'mode': 'thrust_and_torque', 'px4_namespace': 'px4_1',
                                      'px4_version': 'auto'}
    assert controller.namespace == bridge.namespace == '/uav1'
    assert not controller.managed and not bridge.managed


def test_px4_dds_release_and_lifecycle_from_launch_arguments():
    values = {argument.name: argument.default for argument in wiring.PX4_DDS_ARGUMENTS}
    assert values['px4_version'] == 'auto' and values['managed'] == 'false'
    assert values['autostart'] == 'true'
    controller, bridge = wiring.px4_dds_from_arguments(
        {**values, 'px4_version': '1.16', 'managed': 'true'})
    assert bridge.overrides['px4_version'] == '1.16'
    assert controller.managed and bridge.managed
    assert controller.overrides['managed'] is True and bridge.overrides['managed'] is True
    with pytest.raises(ValueError, match='px4_version'):
        wiring.px4_dds(px4_version='1.14')


def test_px4_dds_rate_and_attitude_modes_leave_delay_compensation_off():
    for mode in ('body_rate', 'attitude'):
        controller, bridge = wiring.px4_dds(mode=mode)
        assert controller.overrides['delay_compensation'] is False
        assert 'actuation_delay_s' not in controller.overrides  # PX4's loops fly these
        assert 'rate_margin' not in controller.overrides
        assert bridge.overrides['mode'] == mode
    with pytest.raises(ValueError):
        wiring.px4_dds(mode='position')


def test_px4_dds_from_launch_arguments_and_command_lines(tmp_path):
    values = {argument.name: argument.default for argument in wiring.PX4_DDS_ARGUMENTS}
    specs = wiring.px4_dds_from_arguments(values)
    assert [spec.name for spec in specs] == ['controller', 'px4_dds_bridge']
    assert specs[0].overrides['actuation_delay_s'] == wiring.PX4_TORQUE_ACTUATION_DELAY_S
    tuned = wiring.px4_dds_from_arguments({**values, 'actuation_delay_s': '0.004',
                                           'rate_margin': '0.1'})
    assert tuned[0].overrides['actuation_delay_s'] == 0.004
    assert tuned[0].overrides['rate_margin'] == [0.1, 0.1, 0.1]
    lines = wiring.command_lines(specs, Path('/lib'), tmp_path, config=Path('/config'))
    bridge = lines['px4_dds_bridge']
    assert bridge[:4] == ['/lib/px4_dds_bridge', '--ros-args', '-r', '__node:=px4_dds_bridge']
    assert '/config/px4_dds_bridge.yaml' in bridge
    kwargs = wiring.launch_node_kwargs(specs[1], Path('/config'))
    assert kwargs['parameters'][0] == '/config/px4_dds_bridge.yaml'


def test_px4_dds_with_a_reference():
    specs = wiring.px4_dds(scenario='case2')
    assert [spec.name for spec in specs] == ['controller', 'px4_dds_bridge', 'reference']
    assert specs[2].overrides['scenario'].endswith('case2.yaml')


def test_launch_file_compiles():
    import py_compile
    py_compile.compile(str(Path(__file__).parents[3] / 'launch' / 'px4_dds.launch.py'),
                       doraise=True)


def test_config_file_holds_exactly_the_schema():
    bridge = pytest.importorskip('msg_bridge.px4_dds_bridge')
    from flmpc_ros.core.config import config_dir, read_parameter_file
    values = read_parameter_file(config_dir() / 'px4_dds_bridge.yaml', bridge.NODE_NAME)
    assert set(values) == {spec.name for spec in bridge.PX4_DDS_SCHEMA}
    for spec in bridge.PX4_DDS_SCHEMA:
        spec.validate(values[spec.name])   # raises ValueError with the reason
    lines = (config_dir() / 'px4_dds_bridge.yaml').read_text().splitlines()
    parameters = lines[lines.index('  ros__parameters:') + 1:]
    assert len(parameters) == len(bridge.PX4_DDS_SCHEMA)
    assert all(line.count(' # ') == 1 for line in parameters)   # one comment per line
