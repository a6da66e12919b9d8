"""
recorder: record chosen topics of any running stack (sim or SITL) into a rosbag2 bag.

Usage: ``recorder [--ros-args -p output:=DIR -p topics:=state/imu,autopilot/imu ...]``
(``ros2 run flmpc_ros recorder``, or ``python -m flmpc_ros.ros.recorder``).

Parameters: ``output`` (the bag directory; default ``bag_<UTC time>``; it must not
exist unless ``overwrite``), ``topics`` (comma-separated names, relative ones under the
node's namespace; default every topic of ``flmpc_ros.ros.topics``, the bridge's
``autopilot/*`` included), ``stamps`` (``receipt``: the middleware's receipt time, as
``ros2 bag record``; ``header``: each message's header stamp, /clock's value for a
Clock, the receipt time for messages without a header), ``storage`` (mcap or sqlite3),
``compress`` (zstd, default true), ``max_duration_s`` (stop after this wall time; 0:
until stopped), ``overwrite``.

A topic is subscribed as soon as the graph shows a publisher and its type (checked
every ``DISCOVERY_PERIOD_S``), with a QoS every publisher matches: reliable only if all
of them offer reliable, transient-local only if all offer it (as ``ros2 bag record``);
the queue is deep, so a busy moment of this process costs no sample. Each topic goes
into the bag with the QoS profiles its publishers offered. A topic whose type is not
installed is reported once and skipped. On SIGINT/SIGTERM the bag is closed and one
line per topic is logged. Writing is ``flmpc_ros.ros.bag``.
"""

import sys
import time

from flmpc_ros.core.config import ParamSpec, Settings
from flmpc_ros.ros import topics
from flmpc_ros.ros.bag import BagTap, BagWriter, message_class, RECEIPT, STAMP_RULES
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main, spin_node
from flmpc_ros.ros.params import declare_schema, RuntimeParameters
from rclpy.node import Node

DISCOVERY_PERIOD_S = 0.5
QUEUE_DEPTH = 1000
DEFAULT_TOPICS = tuple(topics.TOPIC_QOS)

RECORDER_SCHEMA = (
    ParamSpec('output', 'str', '-',
              'the bag directory; empty: bag_<UTC time>; it must not exist unless overwrite'),
    ParamSpec('topics', 'str', '-',
              "comma-separated topic names, relative ones under the node's namespace"),
    ParamSpec('stamps', 'str', '-',
              "receipt: the middleware's receipt time (as ros2 bag record); header: each "
              "message's header stamp", choices=STAMP_RULES),
    ParamSpec('storage', 'str', '-', 'the bag format', choices=('mcap', 'sqlite3')),
    ParamSpec('compress', 'bool', '-', 'zstd chunk compression (mcap)'),
    ParamSpec('overwrite', 'bool', '-', 'replace an existing bag directory'),
    ParamSpec('max_duration_s', 'float', 's', 'stop after this wall time; 0: until stopped',
              0.0, 1e9),
)
PARAMETER_SCHEMA = RECORDER_SCHEMA
LIVE_PARAMETERS = ('max_duration_s',)  # a bag's topics, file and format are fixed at start
RECORDER_DEFAULTS = {'output': '', 'topics': ','.join(DEFAULT_TOPICS), 'stamps': RECEIPT,
                     'storage': 'mcap', 'compress': True, 'overwrite': False,
                     'max_duration_s': 0.0}


def subscription_qos(offered):
    """Return a QoS that matches every offered profile (rclpy QoSProfiles), deep queued."""
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                           ReliabilityPolicy)
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE
                                     for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Subscribe to the chosen topics as they appear and write every message to a bag."""

    def __init__(self):
        super().__init__('recorder')
        settings = Settings(RECORDER_SCHEMA, declare_schema(
            self, RECORDER_SCHEMA, RECORDER_DEFAULTS, live=LIVE_PARAMETERS))
        self._runtime_parameters = RuntimeParameters(
            self, RECORDER_SCHEMA, settings, LIVE_PARAMETERS, apply=self._apply_parameters)
        output = settings['output'] or time.strftime('bag_%Y%m%d_%H%M%S', time.gmtime())
        names, stamps = settings['topics'], settings['stamps']
        storage, compress, overwrite = (settings[name]
                                        for name in ('storage', 'compress', 'overwrite'))
        self.max_duration_s = float(settings['max_duration_s'])
        wanted = [name.strip() for name in str(names).split(',') if name.strip()]
        if not wanted:
            raise ValueError('topics is empty: name at least one topic')
        try:
            self.bag = BagWriter(output, storage=storage, compress=bool(compress),
                                 overwrite=bool(overwrite))
        except Exception as error:  # noqa: BLE001 - rosbags' WriterError: a clear refusal
            raise ValueError(f'cannot write the bag {output}: {error}') from None
        self.tap = BagTap(self, self.bag, stamp=stamps)
        self.pending = {self.resolve_topic_name(name): name for name in wanted}
        self.subscriptions_made, self.refused = {}, set()
        self.started = time.monotonic()
        self.finished = False
        self.get_logger().info(f'recording {", ".join(self.pending)} into {self.bag.path} '
                               f'({storage}, stamps: {stamps})')
        self._discover()
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)

    def _discover(self):
        """Subscribe to each wanted topic once the graph shows its type and publishers."""
        if self.max_duration_s > 0 and time.monotonic() - self.started >= self.max_duration_s:
            self.finished = True
        types = dict(self.get_topic_names_and_types())
        for resolved, name in list(self.pending.items()):
            if resolved not in types or resolved in self.refused:
                continue
            offered = [info.qos_profile for info in self.get_publishers_info_by_topic(resolved)]
            if not offered:
                continue
            type_name = types[resolved][0]
            try:
                msg_class = message_class(type_name)
            except ValueError as error:
                self.get_logger().error(f'{resolved}: {error}; not recorded')
                self.refused.add(resolved)
                continue
            self.subscriptions_made[resolved] = self.tap.subscribe(
                msg_class, resolved, subscription_qos(offered))
            del self.pending[resolved]
            self.get_logger().info(f'{resolved}: recording {type_name}')

    def _apply_parameters(self, old, new, changed, _):
        self.max_duration_s = float(new['max_duration_s'])

    def close(self):
        """Close the bag and log what it holds."""
        self.bag.close()
        for topic, count in sorted(self.bag.counts.items()):
            self.get_logger().info(f'{topic}: {count} messages ({self.bag.types[topic]})')
        for resolved in self.pending:
            self.get_logger().warning(f'{resolved}: never published; not in the bag')
        for resolved, count in self.tap.undecodable.items():
            self.get_logger().warning(f'{resolved}: {count} messages did not decode')

    def destroy_node(self):
        """Close the bag, then destroy the node."""
        self.close()
        return super().destroy_node()


def main(args=None) -> int:
    """Run the recorder node; return the exit code."""
    return run_node_main(RecorderNode, 'recorder', args, NODE_HELP,
                         spin=lambda node: spin_node(node, until=lambda: node.finished))


NODE_HELP = NodeHelp(
    description=__doc__.strip(),
    example='--ros-args -p output:=DIR -p topics:=state/imu,autopilot/imu',
    parameters=lambda: [(spec, RECORDER_DEFAULTS[spec.name]) for spec in RECORDER_SCHEMA])

if __name__ == '__main__':
    sys.exit(main())
