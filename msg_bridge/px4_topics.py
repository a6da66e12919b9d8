"""
PX4's uXRCE-DDS topics per release, and picking the release from the ROS graph.

No rclpy: plain names and tables, so the rules are unit tested without a middleware.

From v1.16 on PX4 numbers the layouts of some messages (``MESSAGE_VERSION``) and its
uXRCE-DDS client appends ``_v<N>`` to the topic of a message whose version is above 0
(docs.px4.io, "PX4 ROS 2 Message Translation Node"). For the topics this package uses:

=====================================  ======  ======  ======
topic                                  v1.15   v1.16   v1.17
=====================================  ======  ======  ======
``/fmu/out/vehicle_status``            -       ``_v1`` ``_v1``
``/fmu/in/vehicle_attitude_setpoint``  -       -       ``_v1``
=====================================  ======  ======  ======

The type names stay the same (``px4_msgs/msg/VehicleStatus``); only the layout behind
them follows the release, which is why the bridge reads and fills fields through
``status_offboard_active`` and ``present_fields`` instead of assuming one layout.

``release_candidates`` says which releases a graph (``Node.get_topic_names_and_types()``)
fits; ``choose_release`` picks one only when every candidate names the topics the bridge
needs the same way, so the bridge never streams on a guess.
"""

from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Set, Tuple

from flmpc_ros.ros import topics
from flmpc_ros.ros.choices import PX4_VERSIONS

VERSION_CHOICES = PX4_VERSIONS
AUTO, RELEASES = PX4_VERSIONS[0], PX4_VERSIONS[1:]

# message version (suffix _v<N>) of each PX4 topic whose version is above 0, per release
MESSAGE_VERSIONS: Dict[str, Dict[str, int]] = {
    '1.15': {},
    '1.16': {topics.PX4_VEHICLE_STATUS: 1},
    '1.17': {topics.PX4_VEHICLE_STATUS: 1, topics.PX4_ATTITUDE_SETPOINT: 1},
}

# the px4_msgs type of each topic (the same name in every release)
MESSAGE_TYPES: Dict[str, str] = {
    topics.PX4_OFFBOARD_CONTROL_MODE: 'OffboardControlMode',
    topics.PX4_TORQUE_SETPOINT: 'VehicleTorqueSetpoint',
    topics.PX4_THRUST_SETPOINT: 'VehicleThrustSetpoint',
    topics.PX4_RATES_SETPOINT: 'VehicleRatesSetpoint',
    topics.PX4_ATTITUDE_SETPOINT: 'VehicleAttitudeSetpoint',
    topics.PX4_VEHICLE_COMMAND: 'VehicleCommand',
    topics.PX4_VEHICLE_ATTITUDE: 'VehicleAttitude',
    topics.PX4_ANGULAR_VELOCITY: 'VehicleAngularVelocity',
    topics.PX4_VEHICLE_STATUS: 'VehicleStatus',
    topics.PX4_VEHICLE_ODOMETRY: 'VehicleOdometry',
    topics.PX4_SENSOR_COMBINED: 'SensorCombined',
}

# Where the vehicle state comes from. PX4's default dds_topics.yaml publishes
# vehicle_odometry, vehicle_attitude and sensor_combined; vehicle_angular_velocity only
# when a user enables it.
STATE_SOURCES: Dict[str, Tuple[str, ...]] = {
    'odometry': (topics.PX4_VEHICLE_ODOMETRY,),
    'attitude_sensor_combined': (topics.PX4_VEHICLE_ATTITUDE, topics.PX4_SENSOR_COMBINED),
    'attitude_angular_velocity': (topics.PX4_VEHICLE_ATTITUDE, topics.PX4_ANGULAR_VELOCITY),
}

# the topics the bridge writes in each mode, beside OffboardControlMode and VehicleCommand
MODE_TOPICS: Dict[str, Tuple[str, ...]] = {
    'thrust_and_torque': (topics.PX4_TORQUE_SETPOINT, topics.PX4_THRUST_SETPOINT),
    'body_rate': (topics.PX4_RATES_SETPOINT,),
    'attitude': (topics.PX4_ATTITUDE_SETPOINT,),
}

# topics whose name differs between releases: what auto detection looks at
VERSIONED_TOPICS = tuple(sorted({name for versions in MESSAGE_VERSIONS.values()
                                 for name in versions}))
NAVIGATION_STATE_OFFBOARD = 14   # VehicleStatus.NAVIGATION_STATE_OFFBOARD in every release


def check_release(release: str) -> str:
    """Return ``release`` if it is one of RELEASES, else raise ValueError."""
    if release not in RELEASES:
        raise ValueError(f'PX4 release must be one of {", ".join(RELEASES)}, got {release!r}')
    return release


def message_version(topic: str, release: str) -> int:
    """Return the message version PX4 ``release`` puts in the name of ``topic`` (0: none)."""
    return MESSAGE_VERSIONS[check_release(release)].get(topic, 0)


def topic_name(topic: str, release: str, px4_namespace: str = '') -> str:
    """Return the ROS name under which PX4 ``release`` has ``topic``."""
    return topics.px4_topic(topic, px4_namespace, message_version(topic, release))


def needed_topics(mode: str, state_source: str) -> Tuple[str, ...]:
    """Return the PX4 topics the bridge uses in ``mode`` with ``state_source``."""
    if mode not in MODE_TOPICS:
        raise ValueError(f'mode must be one of {", ".join(MODE_TOPICS)}, got {mode!r}')
    if state_source not in STATE_SOURCES:
        raise ValueError(f'state_source must be one of {", ".join(STATE_SOURCES)}, '
                         f'got {state_source!r}')
    return ((topics.PX4_OFFBOARD_CONTROL_MODE, topics.PX4_VEHICLE_COMMAND,
             topics.PX4_VEHICLE_STATUS) + MODE_TOPICS[mode] + STATE_SOURCES[state_source])


def _px4_names(graph: Iterable[Tuple[str, Sequence[str]]]) -> Dict[str, Set[str]]:
    """Map each topic name of the graph to its px4_msgs type names."""
    names: Dict[str, Set[str]] = {}
    for name, types in graph:
        px4_types = {t.rsplit('/', 1)[-1] for t in types if t.startswith('px4_msgs/')}
        if px4_types:
            names.setdefault(name, set()).update(px4_types)
    return names


def release_candidates(graph: Iterable[Tuple[str, Sequence[str]]],
                       px4_namespace: str = '') -> List[str]:
    """
    Return the releases whose topic names fit ``graph`` (a list of (name, types)).

    A release fits when the graph has its vehicle_status name with the VehicleStatus type
    (PX4 always publishes it) and, for every other topic whose name differs between
    releases, either that release's name or no name of that topic at all.
    """
    names = _px4_names(graph)

    def present(topic: str, release: str) -> bool:
        name = topic_name(topic, release, px4_namespace)
        return MESSAGE_TYPES[topic] in names.get(name, set())

    fitting = []
    for release in RELEASES:
        if not present(topics.PX4_VEHICLE_STATUS, release):
            continue
        if all(present(topic, release) or
               not any(present(topic, other) for other in RELEASES)
               for topic in VERSIONED_TOPICS):
            fitting.append(release)
    return fitting


def choose_release(candidates: Sequence[str], needed: Sequence[str],
                   px4_namespace: str = '') -> Optional[str]:
    """
    Return the release to use, or None when the candidates do not settle it.

    None when there is no candidate, or when candidates disagree on the name of a topic in
    ``needed``. Otherwise the newest candidate (they name every needed topic alike).
    """
    if not candidates:
        return None
    for topic in needed:
        if len({topic_name(topic, release, px4_namespace) for release in candidates}) > 1:
            return None
    return max(candidates, key=RELEASES.index)


def detect_release(graph: Iterable[Tuple[str, Sequence[str]]], mode: str, state_source: str,
                   px4_namespace: str = '') -> Optional[str]:
    """Return the PX4 release ``graph`` shows for the bridge's topics, or None."""
    return choose_release(release_candidates(graph, px4_namespace),
                          needed_topics(mode, state_source), px4_namespace)


def present_fields(available: Iterable[str], values: Mapping[str, object],
                   required: Iterable[str] = ()) -> Dict[str, object]:
    """
    Return the entries of ``values`` whose field the message type has (``available``).

    A field of ``required`` that the type lacks is a ValueError: a layout the bridge cannot
    fill correctly. Optional fields (e.g. the Euler angles that v1.15's
    VehicleAttitudeSetpoint carries and later releases dropped) are set only where present.
    """
    available = set(available)
    missing = [name for name in required if name not in available]
    if missing:
        raise ValueError(f'the installed px4_msgs type has no field {", ".join(missing)}')
    return {name: value for name, value in values.items() if name in available}


def status_offboard_active(status) -> bool:
    """
    Say whether a VehicleStatus of any release says offboard setpoints are followed.

    ``accepts_offboard_setpoints`` where the layout has it; otherwise nav_state OFFBOARD.
    """
    accepts = getattr(status, 'accepts_offboard_setpoints', None)
    if accepts is not None:
        return bool(accepts)
    return int(status.nav_state) == NAVIGATION_STATE_OFFBOARD
