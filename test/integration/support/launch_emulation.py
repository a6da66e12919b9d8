"""
What ``ros2 launch`` and rcl do with a launch file, for a machine without launch_ros.

launch, launch_ros and ros2cli are not on PyPI, so the launch files cannot run here.
This module stands in for the parts of them the package's launch files use, written
from launch_ros 0.26 (Jazzy) and rcl's documented behaviour, independently of
``flmpc_ros.ros.wiring``:

- ``install_fake_launch(monkeypatch, share)`` puts minimal ``launch``, ``launch.actions``,
  ``launch.substitutions``, ``launch_ros.actions`` and ``ament_index_python.packages``
  modules in ``sys.modules``; ``run_launch_file(path, arguments)`` then evaluates a
  launch file as ``ros2 launch file.py name:=value`` would (defaults, choices,
  OpaqueFunction) and returns each ``Node``'s command line, built as launch_ros builds
  it: ``prefix`` split with shlex, the executable, ``--ros-args``, ``-r __node:=``,
  ``-r __ns:=``, one ``--params-file`` per parameters entry in order (a dict written to
  a temporary file as ``{'/**': {'ros__parameters': dict}}``, its string values read
  back as YAML as launch_ros's substitution evaluation does), then ``-r from:=to``;
- a managed node: ``launch_ros.actions.LifecycleNode`` (a ``Node`` that must be given
  ``name`` and ``namespace``), ``launch.actions.EmitEvent`` of a
  ``launch_ros.events.lifecycle.ChangeState`` (matched with ``launch.events.matches_action``)
  and ``RegisterEventHandler`` of a ``launch_ros.event_handlers.OnStateTransition``.
  ``run_launch_actions`` returns what the launch file's OpaqueFunction gave, and
  ``LifecycleFlow`` plays launch's part in the transitions: the requests emitted at start,
  then those a handler emits when a node's transition event matches its start and goal
  states (the caller performs each request on the real node and reports the outcome);
- ``effective_parameters(command)`` applies rcl's rule to a command line's parameter
  files: the files are merged per node-name key, keys apply in the order each first
  appeared, later keys override earlier ones; ``-p`` always wins.
"""

import importlib.util
from pathlib import Path
import re
import shlex
import sys
import tempfile
import types

import yaml


class _Entity:
    def __init__(self, **kwargs):
        self.kwargs = kwargs


class LaunchDescription:
    """launch.LaunchDescription: the entities, in order."""

    def __init__(self, entities=()):
        self.entities = list(entities)


class DeclareLaunchArgument(_Entity):
    """launch.actions.DeclareLaunchArgument: a default, a description and choices."""

    def __init__(self, name, default_value=None, description='', choices=None):
        if choices is not None and default_value is not None and default_value not in choices:
            raise ValueError(f'default {default_value!r} of {name} is not one of {choices}')
        super().__init__(name=name, default_value=default_value, description=description,
                         choices=choices)
        self.name = name


class OpaqueFunction(_Entity):
    """launch.actions.OpaqueFunction: called with the launch context when executed."""

    def __init__(self, function):
        super().__init__(function=function)
        self.function = function


class LaunchConfiguration:
    """launch.substitutions.LaunchConfiguration: the argument's text in the context."""

    def __init__(self, name):
        self.name = name

    def perform(self, context):
        """Return the argument's text."""
        return context.launch_configurations[self.name]


class Node(_Entity):
    """launch_ros.actions.Node: keeps its arguments; ``command`` renders them."""

    def command(self, lib_dir: Path, files_dir: Path):
        """Return the command line launch_ros builds for this Node."""
        k = self.kwargs
        prefix = shlex.split(k['prefix']) if k.get('prefix') else []
        command = prefix + [str(Path(lib_dir) / k['executable'])] + list(k.get('arguments', []))
        command.append('--ros-args')
        if k.get('name') is not None:
            command += ['-r', f"__node:={k['name']}"]
        if k.get('namespace') is not None:
            namespace = k['namespace'] if k['namespace'].startswith('/') else '/' + k['namespace']
            command += ['-r', f'__ns:={namespace}']
        for entry in k.get('parameters') or []:
            if isinstance(entry, dict):
                handle = tempfile.NamedTemporaryFile(
                    'w', prefix='launch_params_', suffix='.yaml', dir=files_dir, delete=False)
                with handle:
                    yaml.dump({'/**': {'ros__parameters': {
                        name: _evaluated(value) for name, value in entry.items()}}},
                        handle, default_flow_style=False)
                command += ['--params-file', handle.name]
            else:
                command += ['--params-file', str(entry)]
        for source, target in k.get('remappings') or []:
            command += ['-r', f'{source}:={target}']
        return command


class LifecycleNode(Node):
    """launch_ros.actions.LifecycleNode: a Node whose name and namespace are required."""

    def __init__(self, *, name, namespace, **kwargs):
        super().__init__(name=name, namespace=namespace, **kwargs)


class EmitEvent(_Entity):
    """launch.actions.EmitEvent: emits ``event`` when executed."""

    def __init__(self, *, event):
        super().__init__(event=event)
        self.event = event


class RegisterEventHandler(_Entity):
    """launch.actions.RegisterEventHandler."""

    def __init__(self, event_handler):
        super().__init__(event_handler=event_handler)
        self.event_handler = event_handler


def matches_action(action):
    """launch.events.matches_action: a matcher true for that very action."""
    return lambda candidate: candidate is action


class ChangeState(_Entity):
    """launch_ros.events.lifecycle.ChangeState: a transition for the matched lifecycle node."""

    def __init__(self, *, lifecycle_node_matcher, transition_id):
        super().__init__(lifecycle_node_matcher=lifecycle_node_matcher,
                         transition_id=transition_id)
        self.matcher, self.transition_id = lifecycle_node_matcher, transition_id


class OnStateTransition(_Entity):
    """launch_ros.event_handlers.OnStateTransition: entities for a matching transition event."""

    def __init__(self, *, target_lifecycle_node=None, transition=None, start_state=None,
                 goal_state=None, entities=None):
        super().__init__(target_lifecycle_node=target_lifecycle_node, transition=transition,
                         start_state=start_state, goal_state=goal_state, entities=entities)
        self.target, self.transition = target_lifecycle_node, transition
        self.start_state, self.goal_state = start_state, goal_state
        self.entities = list(entities or [])

    def matches(self, node, start_label: str, goal_label: str) -> bool:
        # every given criterion must hold (launch_ros compares the TransitionEvent's labels)
        return ((self.target is None or self.target is node)
                and (self.start_state is None or self.start_state == start_label)
                and (self.goal_state is None or self.goal_state == goal_label))


class LifecycleFlow:
    """The transition requests a launch description makes, as launch would make them."""

    def __init__(self, actions):
        self.nodes = [a for a in actions if isinstance(a, LifecycleNode)]
        self.handlers = [a.event_handler for a in actions if isinstance(a, RegisterEventHandler)
                         and isinstance(a.event_handler, OnStateTransition)]
        self._emitted = [a.event for a in actions if isinstance(a, EmitEvent)]

    def _requests(self, events):
        return [(node.kwargs['name'], event.transition_id)
                for event in events if isinstance(event, ChangeState)
                for node in self.nodes if event.matcher(node)]

    def initial_requests(self):
        """Return the (node name, transition id) requests emitted at launch."""
        return self._requests(self._emitted)

    def after_transition(self, node_name: str, start_label: str, goal_label: str):
        """Return the requests the handlers emit for ``node_name``'s transition event."""
        node = next(n for n in self.nodes if n.kwargs['name'] == node_name)
        events = [entity.event for handler in self.handlers
                  if handler.matches(node, start_label, goal_label)
                  for entity in handler.entities if isinstance(entity, EmitEvent)]
        return self._requests(events)


def _evaluated(value):
    # launch_ros turns a str into substitutions and, once performed, reads the text as
    # YAML, keeping the result if it is a scalar (evaluate_parameters)
    if isinstance(value, str):
        loaded = yaml.safe_load(value) if value else value
        return loaded if type(loaded) in (bool, int, float, str) else value
    if isinstance(value, (list, tuple)):
        return [_evaluated(item) for item in value]
    return value


class LaunchContext:
    """The launch arguments' text, as ros2 launch resolves them."""

    def __init__(self, launch_configurations):
        self.launch_configurations = dict(launch_configurations)


def install_fake_launch(monkeypatch, share_dir: Path):
    """Put the stand-in launch, launch_ros and ament index modules into sys.modules."""
    modules = {
        'launch': {'LaunchDescription': LaunchDescription},
        'launch.actions': {'DeclareLaunchArgument': DeclareLaunchArgument,
                           'OpaqueFunction': OpaqueFunction, 'EmitEvent': EmitEvent,
                           'RegisterEventHandler': RegisterEventHandler},
        'launch.events': {'matches_action': matches_action},
        'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
        'launch_ros': {},
        'launch_ros.actions': {'Node': Node, 'LifecycleNode': LifecycleNode},
        'launch_ros.event_handlers': {'OnStateTransition': OnStateTransition},
        'launch_ros.events': {},
        'launch_ros.events.lifecycle': {'ChangeState': ChangeState},
        'ament_index_python': {},
        'ament_index_python.packages': {
            'get_package_share_directory': lambda package: str(share_dir)},
    }
    for name, attributes in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)
    # launch_support binds these modules' names at import: import it afresh
    monkeypatch.delitem(sys.modules, 'flmpc_ros.ros.launch_support', raising=False)


def run_launch_file(path: Path, arguments, lib_dir: Path, files_dir: Path):
    """Evaluate a launch file as ``ros2 launch path name:=value ...``; return the commands."""
    return [action.command(lib_dir, files_dir) for action in run_launch_actions(path, arguments)
            if isinstance(action, Node)]


def run_launch_actions(path: Path, arguments):
    """Evaluate a launch file as ``ros2 launch path name:=value ...``; return its actions."""
    spec = importlib.util.spec_from_file_location(f'launch_file_{Path(path).stem}', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {e.name: e for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    unknown = set(arguments) - set(declared)
    if unknown:
        raise ValueError(f'not a launch argument: {sorted(unknown)}')
    values = {}
    for name, argument in declared.items():
        value = arguments.get(name, argument.kwargs['default_value'])
        choices = argument.kwargs['choices']
        if choices is not None and value not in choices:
            raise ValueError(f'{name}:={value} is not one of {choices}')
        values[name] = value
    context = LaunchContext(values)
    actions = []
    for entity in description.entities:
        if isinstance(entity, OpaqueFunction):
            actions += entity.function(context)
    return actions


def _flatten(tree, prefix=''):
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def _node_key_matches(key: str, fully_qualified: str) -> bool:
    # rcl's wildcards: '/**' stands for any number (zero too) of /tokens, '/*' for one
    pattern = ''
    for token in key.strip('/').split('/'):
        pattern += {'**': r'(/[^/]+)*', '*': r'/[^/]+'}.get(token, '/' + re.escape(token))
    return re.fullmatch(pattern, fully_qualified) is not None


def effective_parameters(command) -> dict:
    """Return {name: value} a node gets from its command line's files and -p (rcl's rule)."""
    args = command[command.index('--ros-args') + 1:]
    node, namespace, files, direct = None, '/', [], {}
    i = 0
    while i < len(args):
        flag, value = args[i], args[i + 1] if i + 1 < len(args) else None
        if flag == '-r' and value.startswith('__node:='):
            node = value.split(':=', 1)[1]
        elif flag == '-r' and value.startswith('__ns:='):
            namespace = value.split(':=', 1)[1]
        elif flag == '--params-file':
            files.append(value)
        elif flag == '-p':
            name, text = value.split(':=', 1)
            direct[name] = yaml.safe_load(text)
        i += 2
    fully_qualified = namespace.rstrip('/') + '/' + node
    merged = {}  # node key -> flat parameters; dict order = order of first appearance
    for path in files:
        document = yaml.safe_load(Path(path).read_text()) or {}
        for key, body in document.items():
            if _node_key_matches(key, fully_qualified):
                merged.setdefault(key, {}).update(_flatten(body.get('ros__parameters', {})))
    values = {}
    for body in merged.values():
        values.update(body)
    values.update(direct)
    return values
