"""
One wiring of every set-up of the package's nodes, for every way they start.

Each set-up (the simulated closed loop, the SITL controller + MAVLink bridge) is a
tuple of ``NodeSpec``: pure data, no launch_ros import. Two renderings turn a spec
into something that runs:

- ``launch_node_kwargs``: the keyword arguments of a ``launch_ros.actions.Node``
  (launch/*.launch.py do only this, through ``launch_support``);
- ``command_line``: the command line launch_ros would build for that ``Node``,
  for ``flmpc-closed-loop``, ``flmpc-bench ros`` and ``flmpc-bench soak``, which start
  the nodes without ros2 launch.

The two agree by construction, and ``test/unit/ros/test_wiring.py`` renders both and
compares them. A managed spec (``managed``, the launch argument ``managed:=true``) is a
lifecycle node: the launch files make it a ``launch_ros.actions.LifecycleNode``,
configure it at start and activate it once configured (``autostart:=false`` leaves
that to a lifecycle manager); its command line starts it unconfigured, for
``ros2 lifecycle set`` or any other lifecycle client to bring up.

Parameter precedence (docs/configuration.md). rcl merges a node's parameter files
per node-name key and applies the keys in the order each *first appeared*, a later
key overriding an earlier one; launch_ros writes a ``parameters=[{...}]`` dict as one
more file under ``/**``. The rule that holds for any order: every section of every
shipped file is ``/**`` (``test_node_config.py`` enforces it), and the overrides are
written last, under ``/**`` as well, exactly as launch_ros writes a dict. So a node's
overrides always beat its files, and the files' order never matters.
"""

from dataclasses import dataclass, field, replace
import math
import os
from pathlib import Path
import shlex
from types import MappingProxyType
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from flmpc_ros.core.config import (
    config_dir, CONTROLLER_NAMES, read_parameter_file, TORQUE_CONTROLLER_NAMES)
from flmpc_ros.ros import topics
from flmpc_ros.ros.choices import AUTOPILOTS, LOOP_MODES, MASK_MODES, PX4_DDS_MODES
from flmpc_ros.ros.choices import PX4_VERSIONS
import yaml

PACKAGE = 'flmpc_ros'
OVERRIDES_KEY = '/**'  # launch_ros's key for a parameters dict
MAX_FIFO_PRIORITY = 99
CONTROLLER_FILES = ('quadrotor.yaml', 'controller_node.yaml')  # after its controller file
# a controller flying an autopilot closes its loop on the autopilot's attitude
ON_AUTOPILOT_STATE = ((topics.STATE_IMU, topics.AUTOPILOT_IMU),)
# the controller whose model is the plant SET_ATTITUDE_TARGET drives: kinematics, the
# autopilot's rate loop and the link's delay
AUTOPILOT_CONTROLLER = 'flmpc_rate'
# its rate bounds backed off by a tenth: an autopilot's real rate loop (a PID on the
# airframe) overshoots the first-order lag it is modelled by (docs/autopilot_controller.md)
AUTOPILOT_RATE_MARGIN = (0.15, 0.15, 0.15)


@dataclass(frozen=True)
class NodeSpec:
    """How one node starts: what a launch_ros ``Node`` takes, as plain data."""

    name: str                       # node name (-r __node:=name)
    executable: str                 # in lib/flmpc_ros
    parameter_files: Tuple[str, ...] = ()  # shipped config/ names or paths, in order
    overrides: Mapping[str, Any] = field(default_factory=dict)  # written last, under /**
    remappings: Tuple[Tuple[str, str], ...] = ()
    prefix: Tuple[str, ...] = ()    # argv before the executable (a debugger, a wrapper)
    namespace: str = ''             # '' or '/a/b'
    managed: bool = False           # a lifecycle node (its `managed` parameter is true)

    def with_overrides(self, extra: Mapping[str, Any]) -> 'NodeSpec':
        """Return this spec with ``extra`` overrides added (they win over the existing)."""
        return replace(self, overrides=MappingProxyType({**self.overrides, **extra}))


@dataclass(frozen=True)
class LaunchArgument:
    """A launch argument: its name, default (text, as ros2 launch passes it) and help."""

    name: str
    default: str
    description: str
    choices: Optional[Tuple[str, ...]] = None


NAMESPACE_ARGUMENT = LaunchArgument(
    'namespace', '', 'namespace of both nodes, e.g. /uav1 (default: none)')
FIFO_ARGUMENT = LaunchArgument(
    'controller_fifo_priority', '0',
    "SCHED_FIFO priority of the controller's loop thread only (its fifo_priority parameter; "
    'the middleware threads stay normal; refused while the host has no core to spare beside '
    'the FIFO loops already running; needs CAP_SYS_NICE or an rtprio limit); 0: the normal '
    'scheduler')
CONTROLLER_PARAMS_ARGUMENT = LaunchArgument(
    'controller_params', 'flmpc.yaml',
    "the controller's parameter file: a config/ name or a path (with a /)")


def managed_arguments(nodes: str) -> Tuple[LaunchArgument, ...]:
    """Return the ``managed`` and ``autostart`` arguments of a launch whose ``nodes`` are."""
    return (
        LaunchArgument('managed', 'false',
                       f'true: {nodes} that start unconfigured and publish only while active'),
        LaunchArgument('autostart', 'true',
                       'with managed: configure each managed node at start and activate it '
                       'once configured; false: leave them to a lifecycle manager'),
    )


MANAGED_ARGUMENTS = managed_arguments('the controller and the bridge are lifecycle nodes')

CLOSED_LOOP_ARGUMENTS = (
    LaunchArgument('scenario', 'case2',
                   'shipped scenario name (case1, case2, case3, ...) or a scenario file'),
    LaunchArgument('controller', 'flmpc', 'controller_type (a torque-level one: sim_node '
                   'integrates the torque)', TORQUE_CONTROLLER_NAMES),
    LaunchArgument('lockstep', 'false',
                   'true: sim_node owns /clock and steps on each torque command'),
    replace(NAMESPACE_ARGUMENT, description='namespace of the loop, e.g. /uav1 (default: '
            'none)'),
    CONTROLLER_PARAMS_ARGUMENT,
    FIFO_ARGUMENT,
    *managed_arguments('the controller is a lifecycle node'),
)
SITL_ARGUMENTS = (
    LaunchArgument('autopilot', 'px4', 'which autopilot runs', AUTOPILOTS),
    LaunchArgument('controller', AUTOPILOT_CONTROLLER,
                   "controller_type; flmpc_rate predicts the autopilot's rate loop and the "
                   'link delay (docs/autopilot_controller.md)', CONTROLLER_NAMES),
    LaunchArgument('connection', '',
                   'pymavlink connection string; empty: the default of '
                   'config/bridge_<autopilot>.yaml'),
    LaunchArgument('mask_mode', '',
                   'SET_ATTITUDE_TARGET fields the bridge sends; empty: the default of '
                   'config/bridge_<autopilot>.yaml (px4: rates, ardupilot: attitude_rates)',
                   ('',) + MASK_MODES),
    CONTROLLER_PARAMS_ARGUMENT,
    LaunchArgument('loop_mode', 'per_state',
                   "the controller's loop: one step per autopilot state, or one every ts",
                   LOOP_MODES),
    NAMESPACE_ARGUMENT,
    FIFO_ARGUMENT,
    *MANAGED_ARGUMENTS,
)


# ----- the set-ups ------------------------------------------------------------------------


def normalize_namespace(namespace: str) -> str:
    """Return '' or '/a/b' (leading slash, no trailing slash)."""
    namespace = (namespace or '').strip().strip('/')
    return f'/{namespace}' if namespace else ''


def fifo_override(priority) -> Dict[str, int]:
    """
    Return the controller's override for a SCHED_FIFO priority ({} for 0).

    The controller raises its own loop thread (its ``fifo_priority`` parameter), never
    the whole process: ``chrt -f`` would put every middleware thread under FIFO too.
    """
    level = int(priority)
    if not 0 <= level <= MAX_FIFO_PRIORITY:
        raise ValueError(f'controller_fifo_priority must be in [0, {MAX_FIFO_PRIORITY}], '
                         f'got {priority!r}')
    return {'fifo_priority': level} if level else {}


def closed_loop(scenario='case2', controller='flmpc', lockstep=False, namespace='',
                controller_fifo_priority=0, recorder=False,
                stop_at_end=False, managed=False,
                controller_params='flmpc.yaml') -> Tuple[NodeSpec, ...]:
    """
    Return sim_node, controller and reference of the simulated closed loop.

    ``recorder``: one more process (flmpc-closed-loop's) subscribes to the state and
    the setpoint, so the start gates wait for one more reader. ``stop_at_end``: sim_node
    exits at the scenario's end. These two are the only ways the main job's loop
    differs from the launch file's. ``managed``: the controller is a lifecycle node.
    ``controller_params``: the controller's parameter file (a config/ name or a path).
    """
    from flmpc_ros.sim.scenario import load_scenario, resolve_scenario
    if controller not in TORQUE_CONTROLLER_NAMES:
        raise ValueError(f'controller {controller!r} does not drive a torque plant; expected '
                         f'one of {", ".join(TORQUE_CONTROLLER_NAMES)}')
    path = resolve_scenario(scenario).resolve()
    loaded = load_scenario(path)
    ts = float(read_parameter_file(config_dir() / 'flmpc.yaml')['ts'])
    namespace = normalize_namespace(namespace)
    lockstep, extra = bool(lockstep), int(bool(recorder))
    # one clock per lockstep loop: /clock is absolute, so loops would share it otherwise
    remappings = ((topics.CLOCK, f'{namespace}{topics.CLOCK}'),) if lockstep and namespace \
        else ()
    common = {'remappings': remappings, 'namespace': namespace}
    return (
        NodeSpec('sim_node', 'sim_node', ('sim_node.yaml',), MappingProxyType({
            'scenario': str(path), 'lockstep': lockstep,
            'rate_hz': float(loaded.plant_rate_hz), 'control_period_s': ts,
            'max_sim_time_s': float(loaded.duration_s) if stop_at_end else 0.0,
            # lockstep: the state of t goes out once the setpoint of t has arrived
            'lockstep_wait_setpoint': lockstep,
            'lockstep_wait_subscribers': extra,           # readers of sim/true_imu
            # real time: hold the run until the controller (and recorder) read the state
            'realtime_wait_subscribers': 0 if lockstep else 1 + extra}), **common),
        controller_spec(
            controller_params, {'controller_type': controller, 'use_sim_time': lockstep,
                                'loop_mode': 'per_state' if lockstep else 'timer',
                                'reliable_state': lockstep},
            controller_fifo_priority, managed=managed, **common),
        NodeSpec('reference', 'reference', ('reference.yaml',), MappingProxyType({
            'scenario': str(path), 'use_sim_time': lockstep,
            # hold the first setpoint until its readers hear it: the controller, sim_node
            # in lockstep, and the recorder
            'wait_subscribers': (2 if lockstep else 1) + extra}), **common),
    )


def controller_spec(controller_params: str, overrides: Mapping[str, Any],
                    controller_fifo_priority=0, namespace: str = '', managed=False,
                    remappings: Tuple[Tuple[str, str], ...] = ()) -> NodeSpec:
    """
    Return the controller of a set-up: its parameter files, overrides and start.

    ``controller_params`` (a config/ name or a path; '' flmpc.yaml) comes first, then
    ``CONTROLLER_FILES``; ``overrides`` win over all of them.
    """
    return NodeSpec(
        'controller', 'controller', (controller_params or 'flmpc.yaml', *CONTROLLER_FILES),
        MappingProxyType({**overrides, **fifo_override(controller_fifo_priority),
                          **_managed_override(managed)}), remappings,
        namespace=namespace, managed=bool(managed))


def _managed_override(managed) -> Dict[str, bool]:
    """Return a managed node's override (none for an unmanaged one: the files say false)."""
    return {'managed': True} if managed else {}


def mavlink_bridge(autopilot='px4', connection='', mask_mode='',
                   namespace='', managed=False) -> NodeSpec:
    """Return the MAVLink bridge for ``autopilot`` (its config/bridge_<autopilot>.yaml)."""
    if autopilot not in AUTOPILOTS:
        raise ValueError(f'autopilot must be one of {", ".join(AUTOPILOTS)}, got {autopilot!r}')
    if mask_mode and mask_mode not in MASK_MODES:
        raise ValueError(f'mask_mode must be one of {", ".join(MASK_MODES)}, got {mask_mode!r}')
    overrides = {'autopilot': autopilot, **_managed_override(managed)}
    # Empty: the autopilot's file decides, so the file stays the one place of each default.
    if mask_mode:
        overrides['mask_mode'] = mask_mode
    if connection:
        overrides['connection'] = connection
    return NodeSpec('mavlink_bridge', 'mavlink_bridge', (f'bridge_{autopilot}.yaml',),
                    MappingProxyType(overrides), namespace=normalize_namespace(namespace),
                    managed=bool(managed))


def sitl(autopilot='px4', connection='', mask_mode='',
         controller_params='flmpc.yaml', loop_mode='per_state', namespace='',
         controller_fifo_priority=0, controller=AUTOPILOT_CONTROLLER,
         managed=False) -> Tuple[NodeSpec, ...]:
    """
    Return the controller and the MAVLink bridge that fly a PX4 or ArduPilot.

    ``controller``: flmpc_rate (default) plans the body-rate targets for the plant the
    autopilot presents and compensates the state's age and the link's delay itself; a
    torque-level controller (flmpc, ...) sends its next-step targets, with the node's
    torque-model delay compensation off, since the autopilot, not a torque, drives the
    vehicle. ``managed``: both are lifecycle nodes.
    """
    if loop_mode not in LOOP_MODES:
        raise ValueError(f'loop_mode must be one of {", ".join(LOOP_MODES)}, got {loop_mode!r}')
    if controller not in CONTROLLER_NAMES:
        raise ValueError(f'unknown controller {controller!r}; expected one of '
                         f'{", ".join(CONTROLLER_NAMES)}')
    namespace = normalize_namespace(namespace)
    controller = controller_spec(
        controller_params,
        {'controller_type': controller, 'state_input': 'imu', 'loop_mode': loop_mode,
         'delay_compensation': controller == AUTOPILOT_CONTROLLER,
         # the shipped back-off, unless the user's file has its own (flmpc-identify's)
         **({'rate_margin': AUTOPILOT_RATE_MARGIN} if controller == AUTOPILOT_CONTROLLER
            and not _user_file_sets(controller_params, 'rate_margin') else {})},
        controller_fifo_priority, namespace, managed, ON_AUTOPILOT_STATE)
    return controller, mavlink_bridge(autopilot, connection, mask_mode, namespace, managed)


def _user_file_sets(controller_params: str, name: str) -> bool:
    """Whether a controller file other than the shipped flmpc.yaml sets ``name``."""
    if controller_params in ('', 'flmpc.yaml'):
        return False
    try:
        return name in read_parameter_file(parameter_file_path(controller_params),
                                           'controller')
    except ValueError:  # unreadable: the node says so when it reads it
        return False


def updated(specs: Sequence[NodeSpec], overrides: Mapping[str, Mapping[str, Any]]):
    """Return ``specs`` with per-node extra overrides (``{node name: {param: value}}``)."""
    unknown = sorted(set(overrides) - {spec.name for spec in specs})
    if unknown:
        raise ValueError(f'no node named {unknown} in this set-up')
    return tuple(spec.with_overrides(overrides.get(spec.name, {})) for spec in specs)


# ----- launch arguments -------------------------------------------------------------------


def flag(text, name: str = '') -> bool:
    """Read launch argument ``name`` as a boolean (true/1/yes/on, false/0/no/off)."""
    if isinstance(text, bool):
        return text
    value = str(text).strip().lower()
    if value in ('true', '1', 'yes', 'on'):
        return True
    if value in ('false', '0', 'no', 'off', ''):
        return False
    raise ValueError(f'{_argument(name)}expected true or false, got {text!r}')


def integer(text, name: str = '') -> int:
    """Read launch argument ``name`` as an integer; the error names the argument."""
    try:
        return int(str(text).strip())
    except ValueError:
        raise ValueError(f'{_argument(name)}expected an integer, got {text!r}') from None


def number(text, name: str = '') -> float:
    """Read launch argument ``name`` as a number; the error names the argument."""
    try:
        value = float(str(text).strip())
    except ValueError:
        raise ValueError(f'{_argument(name)}expected a number, got {text!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'{_argument(name)}expected a finite number, got {text!r}')
    return value


def _argument(name: str) -> str:
    return f'launch argument {name}: ' if name else ''


def closed_loop_from_arguments(values: Mapping[str, str]) -> Tuple[NodeSpec, ...]:
    """Return the closed loop from the text of ``CLOSED_LOOP_ARGUMENTS``, as launch gives it."""
    return closed_loop(scenario=values['scenario'], controller=values['controller'],
                       lockstep=flag(values['lockstep'], 'lockstep'),
                       namespace=values['namespace'],
                       controller_fifo_priority=integer(values['controller_fifo_priority'],
                                                        'controller_fifo_priority'),
                       managed=flag(values['managed'], 'managed'),
                       controller_params=values['controller_params'])


def sitl_from_arguments(values: Mapping[str, str]) -> Tuple[NodeSpec, ...]:
    """Return the SITL set-up from the text of ``SITL_ARGUMENTS``."""
    return sitl(autopilot=values['autopilot'], connection=values['connection'],
                mask_mode=values['mask_mode'], controller_params=values['controller_params'],
                loop_mode=values['loop_mode'], namespace=values['namespace'],
                controller_fifo_priority=integer(values['controller_fifo_priority'],
                                                 'controller_fifo_priority'),
                controller=values['controller'], managed=flag(values['managed'], 'managed'))


# ----- renderings -------------------------------------------------------------------------


def parameter_file_path(name: str, config: Optional[Path] = None) -> Path:
    """
    Return where a spec's parameter file is.

    A bare file name is a shipped one, in ``config`` (default: the package's config/);
    a name with a ``/`` is a path of the user's.
    """
    if os.sep in name:
        return Path(name).expanduser()
    return Path(config or config_dir()) / name


def launch_node_kwargs(spec: NodeSpec, config: Optional[Path] = None) -> Dict[str, Any]:
    """Return the keyword arguments of the ``launch_ros.actions.Node`` of ``spec``."""
    return {
        'package': PACKAGE, 'executable': spec.executable, 'name': spec.name,
        'namespace': spec.namespace or None,
        'parameters': [str(parameter_file_path(name, config)) for name in spec.parameter_files]
        + ([dict(spec.overrides)] if spec.overrides else []),
        'remappings': [tuple(pair) for pair in spec.remappings],
        'prefix': shlex.join(spec.prefix) if spec.prefix else None,
        'output': 'screen',
    }


def launch_parameter_value(value):
    """
    Return a parameter value as launch_ros passes it on from a ``parameters`` dict.

    launch_ros turns a string into substitutions and reads their text back as YAML, so
    'true' arrives as a bool and '2' as an int; other values pass unchanged (tuples as
    lists). The command-line rendering applies the same rule, so both forms give a node
    the same types.
    """
    if isinstance(value, str):
        parsed = yaml.safe_load(value) if value else value
        return parsed if type(parsed) in (bool, int, float, str) else value
    if isinstance(value, tuple):
        return [launch_parameter_value(v) for v in value]
    return value


def overrides_document(spec: NodeSpec) -> dict:
    """Return the parameter file launch_ros writes for ``spec``'s overrides, as YAML data."""
    return {OVERRIDES_KEY: {'ros__parameters': {
        name: launch_parameter_value(value) for name, value in spec.overrides.items()}}}


def write_overrides_file(spec: NodeSpec, directory: Path) -> Optional[Path]:
    """Write ``spec``'s overrides file into ``directory``; return its path (None if none)."""
    if not spec.overrides:
        return None
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f'{spec.name}.overrides.yaml'
    path.write_text(yaml.safe_dump(overrides_document(spec), default_flow_style=False))
    return path


def command_line(spec: NodeSpec, lib_dir: Path, overrides_file: Optional[Path] = None,
                 config: Optional[Path] = None, arguments: Sequence[str] = ()) -> List[str]:
    """
    Return the command line launch_ros builds for ``spec``'s ``Node``.

    ``[prefix] <lib>/<exe> [arguments] --ros-args -r __node:=N [-r __ns:=NS]
    --params-file F ... [--params-file OVERRIDES] [-r from:=to ...]``, as launch_ros 0.26
    (Jazzy) orders them. ``overrides_file``: ``write_overrides_file``'s path.
    """
    if spec.overrides and overrides_file is None:
        raise ValueError(f'{spec.name}: its overrides need an overrides file')
    command = [*spec.prefix, str(Path(lib_dir) / spec.executable), *arguments,
               '--ros-args', '-r', f'__node:={spec.name}']
    if spec.namespace:
        command += ['-r', f'__ns:={spec.namespace}']
    for name in spec.parameter_files:
        command += ['--params-file', str(parameter_file_path(name, config))]
    if overrides_file is not None:
        command += ['--params-file', str(overrides_file)]
    for source, target in spec.remappings:
        command += ['-r', f'{source}:={target}']
    return command


def command_lines(specs: Sequence[NodeSpec], lib_dir: Path, params_dir: Path,
                  config: Optional[Path] = None) -> Dict[str, List[str]]:
    """Write each spec's overrides file into ``params_dir``; return {name: command line}."""
    return {spec.name: command_line(spec, lib_dir, write_overrides_file(spec, params_dir),
                                    config)
            for spec in specs}


# ----- PX4 over uXRCE-DDS (px4_dds_bridge; docs/px4_dds.md) -------------------------------

# Flying the torque law on PX4 (thrust_and_torque), the controller's plant is the vehicle
# behind two more processes: the state's trip through the bridge and the torque's back to
# PX4's mixer hold each torque a little longer than the delay compensation sees, so the
# controller gets an actuation delay and a back-off of its rate bounds; the values and the
# runs that chose them: docs/px4_dds.md#the-closed-loop-through-the-px4-like-peer.
PX4_TORQUE_ACTUATION_DELAY_S = 0.002
PX4_TORQUE_RATE_MARGIN = 0.05   # rad/s, each axis

PX4_DDS_ARGUMENTS = (
    LaunchArgument('mode', 'thrust_and_torque',
                   'what PX4 gets: the torque law itself, or its next-step rates or attitude',
                   PX4_DDS_MODES),
    LaunchArgument('px4_namespace', '',
                   "PX4's PX4_UXRCE_DDS_NS (e.g. px4_1 for /px4_1/fmu/...); empty: /fmu/..."),
    LaunchArgument('px4_version', 'auto',
                   'the PX4 release whose topic names the bridge uses (v1.16+: '
                   'vehicle_status_v1, ...); auto: read them from the graph', PX4_VERSIONS),
    CONTROLLER_PARAMS_ARGUMENT,
    NAMESPACE_ARGUMENT,
    FIFO_ARGUMENT,
    LaunchArgument('actuation_delay_s', str(PX4_TORQUE_ACTUATION_DELAY_S),
                   "thrust_and_torque: the controller's actuation_delay_s (s), the torque's "
                   "trip to PX4's mixer; it wins over the parameter files"),
    LaunchArgument('rate_margin', str(PX4_TORQUE_RATE_MARGIN),
                   "thrust_and_torque: the controller's rate_margin (rad/s, every axis), a "
                   "back-off of the rate bounds for the chain's timing; it wins over the files"),
    *MANAGED_ARGUMENTS,
)


def px4_dds(mode='thrust_and_torque', px4_namespace='', controller_params='flmpc.yaml',
            namespace='', controller_fifo_priority=0, scenario='',
            actuation_delay_s=PX4_TORQUE_ACTUATION_DELAY_S,
            rate_margin=PX4_TORQUE_RATE_MARGIN, px4_version='auto',
            managed=False) -> Tuple[NodeSpec, ...]:
    """
    Return the controller and px4_dds_bridge that fly PX4 over uXRCE-DDS.

    The controller closes its loop on PX4's attitude (``state/imu`` remapped to the
    bridge's ``autopilot/imu``) and steps every ts. In mode thrust_and_torque its torque
    drives the vehicle directly, so delay compensation stays on; in the other modes PX4's
    own loops follow its targets, as in ``sitl``. ``scenario`` (a shipped name or a
    file; '' none): a reference node too, publishing that scenario's setpoint.
    ``actuation_delay_s`` and ``rate_margin`` (one value for every axis) go to the
    controller in thrust_and_torque only (``PX4_TORQUE_ACTUATION_DELAY_S``).
    ``px4_version``: the bridge's (auto, 1.15, 1.16, 1.17); ``managed``: both are
    lifecycle nodes.
    """
    if px4_version not in PX4_VERSIONS:
        raise ValueError(f'px4_version must be one of {", ".join(PX4_VERSIONS)}, '
                         f'got {px4_version!r}')
    if mode not in PX4_DDS_MODES:
        raise ValueError(f'mode must be one of {", ".join(PX4_DDS_MODES)}, got {mode!r}')
    namespace = normalize_namespace(namespace)
    controller = controller_spec(
        controller_params,
        {'state_input': 'imu', 'loop_mode': 'timer',
         'delay_compensation': mode == 'thrust_and_torque',
         **({'actuation_delay_s': float(actuation_delay_s),
             'rate_margin': [float(rate_margin)] * 3} if mode == 'thrust_and_torque' else {})},
        controller_fifo_priority, namespace, managed=managed, remappings=ON_AUTOPILOT_STATE)
    bridge = NodeSpec('px4_dds_bridge', 'px4_dds_bridge', ('px4_dds_bridge.yaml',),
                      MappingProxyType({'mode': mode, 'px4_namespace': px4_namespace or '',
                                        'px4_version': px4_version,
                                        **_managed_override(managed)}),
                      namespace=namespace, managed=bool(managed))
    if not scenario:
        return controller, bridge
    from flmpc_ros.sim.scenario import resolve_scenario
    reference = NodeSpec('reference', 'reference', ('reference.yaml',), MappingProxyType({
        'scenario': str(resolve_scenario(scenario).resolve()), 'use_sim_time': False,
        'wait_subscribers': 1}), namespace=namespace)
    return controller, bridge, reference


def px4_dds_from_arguments(values: Mapping[str, str]) -> Tuple[NodeSpec, ...]:
    """Return the PX4 uXRCE-DDS set-up from the text of ``PX4_DDS_ARGUMENTS``."""
    return px4_dds(mode=values['mode'], px4_namespace=values['px4_namespace'],
                   controller_params=values['controller_params'],
                   namespace=values['namespace'],
                   controller_fifo_priority=integer(values['controller_fifo_priority'],
                                                    'controller_fifo_priority'),
                   actuation_delay_s=number(values['actuation_delay_s'], 'actuation_delay_s'),
                   rate_margin=number(values['rate_margin'], 'rate_margin'),
                   px4_version=values['px4_version'], managed=flag(values['managed']))
