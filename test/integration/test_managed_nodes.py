"""
The lifecycle-managed controller and bridge (``managed: true``), driven from this process.

The nodes run as their own processes over real DDS (domains 141-143, LOCALHOST). Their
lifecycle services are called from this process, as ``ros2 lifecycle set`` or a lifecycle
manager would call them; the SITL set-up is started from ``sitl.launch.py managed:=true``'s
own command lines and brought up by the transitions its launch description requests
(``support.launch_emulation.LifecycleFlow``: launch_ros is not on PyPI). What counts as
published is what arrives here; a message in flight when a transition is answered
arrives within ``DELIVERY_S`` on this machine.
"""

import math
import os
from pathlib import Path
import socket

from diagnostic_msgs.msg import DiagnosticArray
from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import processes, topics
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
from lifecycle_msgs.msg import Transition
import pytest
from sensor_msgs.msg import Imu
from support import launch_emulation
from support.mavlink_peer import MavlinkPeer
from support.ros_helpers import imu_msg, read_log, ros_processes_fixture, RosClient  # noqa: F401

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
SHARE = Path(os.environ.get('VIRTUAL_ENV', '')) / 'share' / 'flmpc_ros'

TS = float(read_parameter_file(config_dir() / 'flmpc.yaml')['ts'])
DELIVERY_S = 0.02     # a message published before a transition's answer arrives within this
QUIET_S = 1.0         # how long "nothing is published" is watched
TILTED = (math.sin(0.1), 0.0, 0.0, math.cos(0.1))  # ROS roll 0.2 rad: the torque is not zero
START_TIMEOUT_S = 20.0


def _outputs(ros):
    """Collect, with arrival times, everything the controller publishes."""
    return {topic: ros.collect(topic, msg_type, topics.qos(topic), with_time=True)
            for topic, msg_type in ((topics.TORQUE_COMMAND, WrenchStamped),
                                    (topics.ATTITUDE_TARGET, QuaternionStamped),
                                    (topics.RATE_TARGET, Vector3Stamped),
                                    (topics.DIAGNOSTICS, DiagnosticArray))}


def _torque(msg):
    return (msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z)


def _state_stream(ros, q_xyzw=TILTED):
    """Publish the state at 100 Hz from this process, as an IMU driver would."""
    publisher = ros.publisher(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU))
    ros.node.create_timer(0.01, lambda: publisher.publish(imu_msg(ros, q_xyzw)))


def _received_after(collected, since):
    return [msg for arrived, msg in collected if arrived > since]


def test_managed_controller_publishes_only_while_active(ros_processes):
    with RosClient(141) as ros:
        proc = ros_processes('controller', 141, params={'managed': True,
                                                        'state_timeout_s': 0.5})
        outputs = _outputs(ros)
        torques = outputs[topics.TORQUE_COMMAND]
        _state_stream(ros)
        assert ros.lifecycle_state('/controller', START_TIMEOUT_S) == 'unconfigured', \
            read_log(proc)
        ros.spin_for(QUIET_S)
        assert not any(outputs.values()), 'published while unconfigured'

        ok, _ = ros.change_state('/controller', Transition.TRANSITION_CONFIGURE)
        assert ok and ros.lifecycle_state('/controller') == 'inactive'
        assert 'configured: controller warmed in' in read_log(proc)
        ros.spin_for(QUIET_S)
        assert not any(outputs.values()), 'published while inactive'

        # activate: the loop runs on the state received meanwhile, within one period
        ok, answered = ros.change_state('/controller', Transition.TRANSITION_ACTIVATE)
        assert ok
        assert ros.spin_until(lambda: torques, 1.0), read_log(proc)
        assert torques[0][0] - answered <= TS + DELIVERY_S
        ros.spin_for(0.5)
        assert any(abs(_torque(m)[0]) > 1e-6 for _, m in torques), 'no control torque'
        assert outputs[topics.ATTITUDE_TARGET] and outputs[topics.RATE_TARGET]
        assert ros.spin_until(lambda: outputs[topics.DIAGNOSTICS], 2.0)

        # deactivate: zero torque is the last thing sent, and nothing follows it
        ok, answered = ros.change_state('/controller', Transition.TRANSITION_DEACTIVATE)
        assert ok and ros.lifecycle_state('/controller') == 'inactive'
        ros.spin_for(QUIET_S)
        for topic, collected in outputs.items():
            assert not _received_after(collected, answered + DELIVERY_S), topic
        assert _torque(torques[-1][1]) == (0.0, 0.0, 0.0)

        # an invalid transition is answered (rclpy 7.1.6 alone would not answer it) and
        # refused; the node stays alive and where it was
        for invalid in (Transition.TRANSITION_DEACTIVATE, 'configure'):
            ok, _ = ros.change_state('/controller', invalid)
            assert ok is False
            assert ros.lifecycle_state('/controller') == 'inactive'
        assert proc.poll() is None and 'refused transition' in read_log(proc)

        # again: activate, then all the way down and up
        count = len(torques)
        ok, _ = ros.change_state('/controller', 'activate')
        assert ok and ros.spin_until(lambda: len(torques) > count + 10, 2.0)
        for transition, state in (('deactivate', 'inactive'), ('cleanup', 'unconfigured'),
                                  ('configure', 'inactive'), ('shutdown', 'finalized')):
            ok, _ = ros.change_state('/controller', transition)
            assert ok and ros.lifecycle_state('/controller') == state, transition
        count = len(torques)
        ros.spin_for(0.5)
        assert len(torques) == count and proc.poll() is None


def test_unmanaged_controller_has_no_lifecycle_and_runs_at_once(ros_processes):
    with RosClient(142) as ros:
        ros_processes('controller', 142)
        outputs = _outputs(ros)
        _state_stream(ros)
        assert ros.spin_until(lambda: len(outputs[topics.TORQUE_COMMAND]) > 10,
                              START_TIMEOUT_S)
        services = {name for name, _ in ros.node.get_service_names_and_types_by_node(
            'controller', '/')}
        assert '/controller/get_parameters' in services
        assert not any(name.endswith(('change_state', 'get_state')) for name in services)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_sitl_launch_managed_comes_up_through_its_transitions_and_stops_the_stream(
        monkeypatch, tmp_path):
    """
    sitl.launch.py managed:=true comes up through its launch description's transitions.

    Nothing reaches the autopilot until configure, and no stream until activate; the
    launch's requests (configure, then activate once inactive) bring both nodes up; the
    bridge's deactivate stops the stream at once, and cleanup closes the link (its
    heartbeats stop).
    """
    port = _free_udp_port()
    launch_emulation.install_fake_launch(monkeypatch, SHARE)
    actions = launch_emulation.run_launch_actions(
        ROOT / 'launch' / 'sitl.launch.py',
        {'managed': 'true', 'connection': f'udpin:127.0.0.1:{port}'})
    lib = processes.installed_executable('controller').parent
    started = [processes.start_process(node.command(lib, tmp_path), 143,
                                       tmp_path / f"{node.kwargs['name']}.log")
               for node in actions if isinstance(node, launch_emulation.Node)]
    names = [f"/{node.kwargs['name']}" for node in actions
             if isinstance(node, launch_emulation.LifecycleNode)]
    try:
        with MavlinkPeer('udp', port=port, autopilot='px4') as peer, RosClient(143) as ros:
            imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU))
            assert sorted(names) == ['/controller', '/mavlink_bridge']
            for name in names:
                assert ros.lifecycle_state(name, START_TIMEOUT_S) == 'unconfigured'
            ros.spin_for(QUIET_S)
            assert not peer.messages('HEARTBEAT') and not imu, 'active before configure'

            # play launch's part: each request, and what its transition event triggers
            flow = launch_emulation.LifecycleFlow(actions)
            answered = {}

            def perform(requests):
                follow_ups = []
                for node, transition in requests:
                    before = ros.lifecycle_state(f'/{node}')
                    ok, answered[(node, transition)] = ros.change_state(f'/{node}', transition)
                    assert ok, (node, transition)
                    start = {'unconfigured': 'configuring', 'inactive': 'activating'}[before]
                    follow_ups += flow.after_transition(node, start,
                                                        ros.lifecycle_state(f'/{node}'))
                return follow_ups

            activations = perform(flow.initial_requests())
            # configured, not yet active (launch would go on at once): the link is up (the
            # bridge's heartbeats reach the autopilot), and nothing is streamed or published
            assert ros.spin_until(lambda: peer.messages('HEARTBEAT'), 3.0)
            ros.spin_for(QUIET_S)
            assert not peer.messages('SET_ATTITUDE_TARGET') and not imu
            assert not perform(activations)
            assert all(ros.lifecycle_state(name) == 'active' for name in names)
            assert {t for _, t in answered} == {Transition.TRANSITION_CONFIGURE,
                                                Transition.TRANSITION_ACTIVATE}
            activated = answered[('mavlink_bridge', Transition.TRANSITION_ACTIVATE)]
            assert ros.spin_until(lambda: len(peer.arrivals('SET_ATTITUDE_TARGET')) > 10, 5.0), \
                read_log(started[-1])
            assert min(peer.arrivals('SET_ATTITUDE_TARGET')) > activated - DELIVERY_S
            assert imu

            ok, stopped = ros.change_state('/mavlink_bridge', 'deactivate')
            assert ok
            ros.spin_for(QUIET_S)
            assert not peer.arrivals('SET_ATTITUDE_TARGET', since=stopped + DELIVERY_S)
            ok, closed = ros.change_state('/mavlink_bridge', 'cleanup')
            assert ok and ros.lifecycle_state('/mavlink_bridge') == 'unconfigured'
            ros.spin_for(2.5)  # the bridge's heartbeat is 1 Hz
            assert not peer.arrivals('HEARTBEAT', since=closed + DELIVERY_S)
            assert all(proc.poll() is None for proc in started)
    finally:
        processes.stop_processes(started)
