"""
The one wiring (flmpc_ros.ros.wiring) against what ros2 launch and rcl would do with it.

The reference is ``support.launch_emulation``: launch_ros's command-line rules and
rcl's parameter precedence, written from their documented behaviour (launch_ros is
not on PyPI). Each launch configuration is evaluated from the launch file itself and
rendered as launch_ros would, then compared with the command line flmpc-closed-loop
and the benchmarks start (``wiring.command_lines``): equal, but for the stated
differences of the main job (its recorder is one more reader; its plant stops at the
scenario's end) and of a managed node (a LifecycleNode always names its namespace).
"""

from pathlib import Path

from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import topics, wiring
from lifecycle_msgs.msg import Transition
import pytest
from support import launch_emulation
from support.launch_emulation import effective_parameters
import yaml

ROOT = Path(__file__).resolve().parents[3]
LIB = Path('install/lib/flmpc_ros')   # a made-up prefix: nothing is executed here

CLOSED_LOOP_CASES = [
    {}, {'lockstep': 'true'}, {'namespace': '/uav1'}, {'lockstep': 'true', 'namespace': 'uav2'},
    {'controller': 'lmpc'}, {'controller': 'ampc', 'lockstep': 'true'},
    {'controller': 'cascaded'}, {'scenario': 'case3', 'controller_fifo_priority': '50'},
    {'managed': 'true'}, {'managed': 'true', 'lockstep': 'true', 'namespace': '/uav4'},
    {'controller_params': str(ROOT / 'config' / 'flmpc.yaml'), 'lockstep': 'true'},
]
SITL_CASES = [
    {'autopilot': autopilot, 'mask_mode': mask}
    for autopilot in wiring.AUTOPILOTS for mask in wiring.MASK_MODES
] + [{'connection': 'udpin:127.0.0.1:14999', 'loop_mode': 'timer', 'namespace': '/uav3'},
     {'controller_params': str(ROOT / 'config' / 'flmpc.yaml')},
     {'managed': 'true'}, {'managed': 'true', 'autostart': 'false', 'autopilot': 'ardupilot'}]


@pytest.fixture(name='launch')
def launch_fixture(monkeypatch, tmp_path):
    """Evaluate a launch file with given arguments; return {node name: command line}."""
    launch_emulation.install_fake_launch(monkeypatch, ROOT)

    def run(file_name, arguments):
        commands = launch_emulation.run_launch_file(
            ROOT / 'launch' / file_name, arguments, LIB, tmp_path)
        return {_node_name(command): command for command in commands}
    return run


def _node_name(command):
    return next(word.split(':=', 1)[1] for word in command if word.startswith('__node:='))


def _without_files(command):
    """Return the command line with each --params-file path replaced by its content."""
    out = []
    for i, word in enumerate(command):
        if i and command[i - 1] == '--params-file':
            out.append(yaml.safe_load(Path(word).read_text()))
        elif word == '__ns:=/' and command[i - 1] == '-r':
            # the one stated difference of a managed node: a LifecycleNode must be given a
            # namespace, and '' renders as the root, where an unnamespaced node is anyway
            out.pop()
        else:
            out.append(word)
    return out


def _defaults(arguments):
    return {argument.name: argument.default for argument in arguments}


def _cli(specs, tmp_path):
    return wiring.command_lines(specs, LIB, tmp_path / 'cli', config_dir())


@pytest.mark.parametrize('arguments', CLOSED_LOOP_CASES, ids=str)
def test_closed_loop_launch_equals_the_cli_but_for_the_recorder(launch, tmp_path, arguments):
    from_launch = launch('closed_loop.launch.py', arguments)
    values = {**_defaults(wiring.CLOSED_LOOP_ARGUMENTS), **arguments}
    plain = _cli(wiring.closed_loop_from_arguments(values), tmp_path)
    assert {name: _without_files(c) for name, c in plain.items()} == \
        {name: _without_files(c) for name, c in from_launch.items()}

    # flmpc-closed-loop's own loop: the same nodes, files and remappings; only these
    # overrides differ, each for the stated reason
    lockstep = wiring.flag(values['lockstep'])
    main_job = {spec.name: spec for spec in wiring.closed_loop(
        values['scenario'], values['controller'], lockstep, values['namespace'],
        int(values['controller_fifo_priority']), recorder=True, stop_at_end=True,
        managed=wiring.flag(values['managed']), controller_params=values['controller_params'])}
    for name, command in from_launch.items():
        spec = main_job[name]
        launched = effective_parameters(command)
        differing = {key for key in set(spec.overrides) | set(launched)
                     if spec.overrides.get(key, launched.get(key)) != launched.get(key)}
        expected = {'sim_node': {'max_sim_time_s', 'lockstep_wait_subscribers'}
                    | ({'realtime_wait_subscribers'} if not lockstep else set()),
                    'reference': {'wait_subscribers'}, 'controller': set()}[name]
        assert differing == expected, name
    assert main_job['sim_node'].overrides['max_sim_time_s'] > 0.0
    assert main_job['reference'].overrides['wait_subscribers'] == \
        effective_parameters(from_launch['reference'])['wait_subscribers'] + 1


@pytest.mark.parametrize('arguments', SITL_CASES, ids=str)
def test_sitl_launch_equals_the_wiring(launch, tmp_path, arguments):
    from_launch = launch('sitl.launch.py', arguments)
    values = {**_defaults(wiring.SITL_ARGUMENTS), **arguments}
    plain = _cli(wiring.sitl_from_arguments(values), tmp_path)
    assert {name: _without_files(c) for name, c in plain.items()} == \
        {name: _without_files(c) for name, c in from_launch.items()}
    bridge = effective_parameters(from_launch['mavlink_bridge'])
    assert bridge['autopilot'] == values['autopilot']
    # an empty mask_mode leaves the autopilot's file to decide: PX4 rates, ArduPilot both
    expected_mask = values['mask_mode'] or \
        {'px4': 'rates', 'ardupilot': 'attitude_rates'}[values['autopilot']]
    assert bridge['mask_mode'] == expected_mask
    if values['connection']:
        assert bridge['connection'] == values['connection']
    controller = from_launch['controller']
    assert f'{topics.STATE_IMU}:={topics.AUTOPILOT_IMU}' in controller


@pytest.mark.parametrize('arguments', CLOSED_LOOP_CASES, ids=str)
def test_every_override_takes_effect_under_rcl_precedence(launch, arguments):
    """Effective values (rcl's rule on the launch's files) equal the intended overrides."""
    values = {**_defaults(wiring.CLOSED_LOOP_ARGUMENTS), **arguments}
    specs = {spec.name: spec for spec in wiring.closed_loop_from_arguments(values)}
    commands = launch('closed_loop.launch.py', arguments)
    for name, command in commands.items():
        effective = effective_parameters(command)
        for key, value in specs[name].overrides.items():
            assert effective[key] == value, (name, key)
    lockstep = wiring.flag(values['lockstep'])
    controller = effective_parameters(commands['controller'])
    assert controller['loop_mode'] == ('per_state' if lockstep else 'timer')
    assert controller['reliable_state'] is lockstep


@pytest.mark.parametrize('file_name, arguments, managed', [
    ('closed_loop.launch.py', {}, set()),
    ('closed_loop.launch.py', {'managed': 'true'}, {'controller'}),
    ('sitl.launch.py', {}, set()),
    ('sitl.launch.py', {'managed': 'true'}, {'controller', 'mavlink_bridge'}),
    ('sitl.launch.py', {'managed': 'true', 'autostart': 'false'},
     {'controller', 'mavlink_bridge'}),
], ids=lambda value: str(sorted(value)) if isinstance(value, set) else str(value))
def test_managed_nodes_are_lifecycle_nodes_configured_then_activated(
        monkeypatch, file_name, arguments, managed):
    """managed:=true: LifecycleNodes with managed true, configured at start, activated once."""
    launch_emulation.install_fake_launch(monkeypatch, ROOT)
    actions = launch_emulation.run_launch_actions(ROOT / 'launch' / file_name, arguments)
    lifecycle_nodes = {a.kwargs['name'] for a in actions
                       if isinstance(a, launch_emulation.LifecycleNode)}
    assert lifecycle_nodes == managed
    for node in (a for a in actions if isinstance(a, launch_emulation.Node)):
        values = effective_parameters_of(node)
        assert values.get('managed', False) is (node.kwargs['name'] in managed)
    flow = launch_emulation.LifecycleFlow(actions)
    if wiring.flag(arguments.get('autostart', 'true')):
        assert sorted(flow.initial_requests()) == sorted(
            (name, Transition.TRANSITION_CONFIGURE) for name in managed)
    else:
        assert flow.initial_requests() == []
    for name in managed:
        activates = flow.after_transition(name, 'configuring', 'inactive')
        assert activates == ([(name, Transition.TRANSITION_ACTIVATE)]
                             if wiring.flag(arguments.get('autostart', 'true')) else [])
        # a deactivate (active -> inactive) is not undone by the launch
        assert flow.after_transition(name, 'deactivating', 'inactive') == []


def effective_parameters_of(node) -> dict:
    """Return the values a launch Node's parameter files and dicts give (later ones win)."""
    values = {}
    for entry in node.kwargs['parameters']:
        document = entry if isinstance(entry, dict) else \
            yaml.safe_load(Path(entry).read_text())['/**']['ros__parameters']
        values.update({k: wiring.launch_parameter_value(v) for k, v in document.items()})
    return values


def test_the_old_ordering_loses_the_launch_override(tmp_path):
    """
    Show the defect the rule removes, on the emulated rcl.

    A /**/controller section given after a /** file beats the launch's dict, so a
    lockstep launch ran its controller in timer mode.
    """
    old_node_file = tmp_path / 'controller_node.yaml'
    document = yaml.safe_load((config_dir() / 'controller_node.yaml').read_text())
    old_node_file.write_text(yaml.safe_dump({'/**/controller': document['/**']}))
    overrides = tmp_path / 'launch_params.yaml'
    overrides.write_text(yaml.safe_dump(
        {'/**': {'ros__parameters': {'loop_mode': 'per_state', 'reliable_state': True}}}))
    command = ['controller', '--ros-args', '-r', '__node:=controller',
               '--params-file', str(config_dir() / 'flmpc.yaml'),
               '--params-file', str(old_node_file), '--params-file', str(overrides)]
    assert effective_parameters(command)['loop_mode'] == 'timer'
    # the same files with the node file's section as /**: the override wins
    fixed = tmp_path / 'fixed_node.yaml'
    fixed.write_text(yaml.safe_dump(document))
    command[command.index(str(old_node_file))] = str(fixed)
    assert effective_parameters(command)['loop_mode'] == 'per_state'


@pytest.mark.parametrize('specs', [
    wiring.closed_loop(), wiring.closed_loop(lockstep=True), *[
        wiring.sitl(autopilot) for autopilot in wiring.AUTOPILOTS]], ids=str)
def test_the_files_of_one_node_share_no_parameter(specs):
    """So their order never matters: only the overrides, given last, win over a file."""
    for spec in specs:
        seen = {}
        for name in spec.parameter_files:
            for key in read_parameter_file(wiring.parameter_file_path(name)):
                assert key not in seen, f'{spec.name}: {key} in {name} and {seen.get(key)}'
                seen[key] = name


def test_every_node_gets_the_files_it_reads_its_defaults_from():
    """The controller takes the model file it is given; sim_node its own, not the model's."""
    loop = {spec.name: spec for spec in wiring.closed_loop()}
    assert loop['controller'].parameter_files == \
        ('flmpc.yaml', 'quadrotor.yaml', 'controller_node.yaml')
    assert loop['sim_node'].parameter_files == ('sim_node.yaml',)
    assert loop['reference'].parameter_files == ('reference.yaml',)
    user_file = 'my_configs/my_flmpc.yaml'
    controller, bridge = wiring.sitl(controller_params=user_file)
    assert controller.parameter_files[0] == user_file
    assert wiring.parameter_file_path(user_file) == Path(user_file)
    assert bridge.parameter_files == ('bridge_px4.yaml',)


def test_sitl_keeps_the_rate_margin_of_the_users_controller_file(tmp_path):
    """flmpc-identify's file sets rate_margin: the wiring's default back-off gives way to it."""
    identified = tmp_path / 'rate_loop.yaml'
    identified.write_text('/**:\n  ros__parameters:\n    rate_margin: [0.3, 0.28, 0.5]\n')
    controller, _ = wiring.sitl(controller_params=str(identified))
    assert 'rate_margin' not in controller.overrides
    other = tmp_path / 'other.yaml'
    other.write_text('/**:\n  ros__parameters:\n    ts: 0.01\n')
    for params in ('flmpc.yaml', str(other), str(tmp_path / 'missing.yaml')):
        controller, _ = wiring.sitl(controller_params=params)
        assert controller.overrides['rate_margin'] == wiring.AUTOPILOT_RATE_MARGIN
    torque_level, _ = wiring.sitl(controller='flmpc', controller_params=str(identified))
    assert 'rate_margin' not in torque_level.overrides


def test_closed_loop_takes_the_scenario_plant_rate_and_the_start_gate(tmp_path):
    scenario = tmp_path / 'fast_plant.yaml'
    text = (config_dir() / 'scenarios' / 'case2.yaml').read_text()
    assert 'plant_rate_hz: 1000\n' in text
    scenario.write_text(text.replace('plant_rate_hz: 1000\n', 'plant_rate_hz: 2000\n'))
    sim = {spec.name: spec for spec in wiring.closed_loop(str(scenario))}['sim_node']
    assert sim.overrides['rate_hz'] == 2000.0
    assert sim.overrides['realtime_wait_subscribers'] == 1   # the controller
    lockstep = {spec.name: spec for spec in wiring.closed_loop(lockstep=True)}['sim_node']
    assert lockstep.overrides['realtime_wait_subscribers'] == 0


def test_namespaced_lockstep_has_its_own_clock():
    for spec in wiring.closed_loop(lockstep=True, namespace='uav1/'):
        assert spec.namespace == '/uav1'
        assert spec.remappings == ((topics.CLOCK, '/uav1' + topics.CLOCK),)
    for spec in wiring.closed_loop(lockstep=False, namespace='uav1'):
        assert spec.remappings == ()


def test_fifo_priority_is_the_controller_parameter_and_no_process_runs_under_chrt():
    for specs in (wiring.closed_loop(controller_fifo_priority=50),
                  wiring.sitl(controller_fifo_priority=50),
                  wiring.px4_dds(controller_fifo_priority=50)):
        named = {spec.name: spec for spec in specs}
        assert named['controller'].overrides['fifo_priority'] == 50
        assert all(spec.prefix == () for spec in specs)  # the loop thread only, not chrt
        assert all('fifo_priority' not in spec.overrides for spec in specs
                   if spec.name != 'controller')
    plain = {spec.name: spec for spec in wiring.closed_loop()}
    assert 'fifo_priority' not in plain['controller'].overrides  # 0: the files say 0
    with pytest.raises(ValueError, match='controller_fifo_priority'):
        wiring.fifo_override(100)


@pytest.mark.parametrize('arguments, bad, message', [
    (wiring.CLOSED_LOOP_ARGUMENTS, {'lockstep': 'maybe'},
     "launch argument lockstep: expected true or false, got 'maybe'"),
    (wiring.CLOSED_LOOP_ARGUMENTS, {'managed': 'perhaps'},
     "launch argument managed: expected true or false, got 'perhaps'"),
    (wiring.CLOSED_LOOP_ARGUMENTS, {'controller_fifo_priority': 'high'},
     "launch argument controller_fifo_priority: expected an integer, got 'high'"),
    (wiring.SITL_ARGUMENTS, {'controller_fifo_priority': '5.5'},
     "launch argument controller_fifo_priority: expected an integer, got '5.5'"),
    (wiring.PX4_DDS_ARGUMENTS, {'actuation_delay_s': 'soon'},
     "launch argument actuation_delay_s: expected a number, got 'soon'"),
    (wiring.PX4_DDS_ARGUMENTS, {'rate_margin': 'nan'},
     "launch argument rate_margin: expected a finite number, got 'nan'"),
])
def test_a_bad_launch_argument_is_named_in_its_error(arguments, bad, message):
    build = {wiring.CLOSED_LOOP_ARGUMENTS: wiring.closed_loop_from_arguments,
             wiring.SITL_ARGUMENTS: wiring.sitl_from_arguments,
             wiring.PX4_DDS_ARGUMENTS: wiring.px4_dds_from_arguments}[arguments]
    with pytest.raises(ValueError) as error:
        build({**_defaults(arguments), **bad})
    assert str(error.value) == message


def test_closed_loop_takes_the_controller_parameter_file():
    mine = str(ROOT / 'config' / 'flmpc.yaml')
    values = {**_defaults(wiring.CLOSED_LOOP_ARGUMENTS), 'controller_params': mine}
    named = {spec.name: spec for spec in wiring.closed_loop_from_arguments(values)}
    assert named['controller'].parameter_files[0] == mine
    assert _defaults(wiring.CLOSED_LOOP_ARGUMENTS)['controller_params'] == 'flmpc.yaml'


def test_the_managed_help_names_the_nodes_each_launch_has():
    def managed_help(arguments):
        return next(a.description for a in arguments if a.name == 'managed')
    assert 'bridge' not in managed_help(wiring.CLOSED_LOOP_ARGUMENTS)
    assert 'the controller is a lifecycle node' in managed_help(wiring.CLOSED_LOOP_ARGUMENTS)
    assert 'the controller and the bridge' in managed_help(wiring.SITL_ARGUMENTS)


@pytest.mark.parametrize('bad', [
    {'controller': 'pid'}, {'autopilot': 'betaflight'}, {'mask_mode': 'thrust'},
    {'loop_mode': 'sometimes'}, {'lockstep': 'maybe'}])
def test_bad_arguments_are_refused_with_a_reason(bad):
    with pytest.raises(ValueError, match=list(bad.values())[0]):
        if {'controller', 'lockstep'} & set(bad):
            wiring.closed_loop_from_arguments({**_defaults(wiring.CLOSED_LOOP_ARGUMENTS), **bad})
        else:
            wiring.sitl_from_arguments({**_defaults(wiring.SITL_ARGUMENTS), **bad})


def test_override_values_keep_their_types_as_launch_ros_passes_them(tmp_path):
    spec = wiring.NodeSpec('n', 'n', overrides={
        'flag': True, 'text': 'per_state', 'number': 2.0, 'count': 3, 'numbers': (1.0, -1.0),
        'looks_like_bool': 'true'})
    path = wiring.write_overrides_file(spec, tmp_path)
    document = yaml.safe_load(path.read_text())
    assert list(document) == [wiring.OVERRIDES_KEY]
    assert document['/**']['ros__parameters'] == {
        'flag': True, 'text': 'per_state', 'number': 2.0, 'count': 3, 'numbers': [1.0, -1.0],
        'looks_like_bool': True}
