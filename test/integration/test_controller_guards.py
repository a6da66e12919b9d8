"""
The controller node's input guards, over real DDS: each behaviour a user relies on.

The controller runs as its own process (domain 86) with a level state stream from here,
and is read through its outputs and its /diagnostics report:

- with ``mavros_thrust_source: topic``, a thrust that stops arriving goes stale after
  ``state_timeout_s``: MAVROS then gets nothing (its offboard failsafe acts), although the
  state is still fresh and the torque still flows;
- a link latency outside [0, LINK_LATENCY_MAX_S] (1 s) is refused and counted; the last
  accepted one stays in use, and the bound itself is accepted;
- setting ``estimator_reset`` returns the online estimate to the prior: its sample count
  starts again from zero (without the reset it only grows).
"""

import time

from diagnostic_msgs.msg import DiagnosticArray
from flmpc_ros.ros import topics
from geometry_msgs.msg import WrenchStamped
from mavros_msgs.msg import AttitudeTarget
import pytest
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu
from std_msgs.msg import Float32
from support.ros_helpers import imu_msg, read_log, ros_processes_fixture, RosClient  # noqa: F401

pytestmark = pytest.mark.integration

DOMAIN = 86
# the node's own namespace: its topics and its /diagnostics entry are told from any other
NAMESPACE = '/guard_probe'
STATE_TIMEOUT_S = 0.2
DIAGNOSTICS_PERIOD_S = 0.2
# a first start after an install compiles the kernels: slow on a loaded machine
START_S = 90.0


def ns(topic: str) -> str:
    """Return the topic in the node's namespace."""
    return f'{NAMESPACE}/{topic}'


def start_loop(ros, ros_processes, **params):
    """Start the controller (per_state) and a 100 Hz state stream; return the process."""
    proc = ros_processes('controller', DOMAIN, namespace=NAMESPACE, params={
        'loop_mode': 'per_state', 'state_timeout_s': STATE_TIMEOUT_S,
        'diagnostics_period_s': DIAGNOSTICS_PERIOD_S, **params})
    state = ros.publisher(ns(topics.STATE_IMU), Imu, topics.qos(topics.STATE_IMU))
    ros.node.create_timer(0.01, lambda: state.publish(imu_msg(ros)))
    return proc


def collect_reports(ros):
    """Return the list of (receipt time, {key: value}) of the controller's reports."""
    reports = []

    def store(msg):
        for status in msg.status:
            if status.name.startswith(f'{NAMESPACE}/controller:'):
                reports.append((time.monotonic(), {kv.key: kv.value for kv in status.values}))
    ros.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, store,
                                 topics.qos(topics.DIAGNOSTICS))
    return reports


def report_after(ros, reports, since: float, timeout: float = 10.0) -> dict:
    """Return the first report received after ``since`` (time.monotonic)."""
    assert ros.spin_until(lambda: any(t > since for t, _ in reports), timeout)
    return next(values for t, values in reports if t > since)


def test_a_thrust_that_stops_arriving_stops_the_mavros_stream(ros_processes):
    with RosClient(DOMAIN, 'thrust_probe') as ros:
        proc = start_loop(ros, ros_processes, mavros_output='rates',
                          mavros_thrust_source='topic')
        raw = ros.collect(ns(topics.MAVROS_ATTITUDE_TARGET), AttitudeTarget, QoSProfile(depth=10))
        torques = ros.collect(ns(topics.TORQUE_COMMAND), WrenchStamped,
                              topics.qos(topics.TORQUE_COMMAND))
        thrust = ros.publisher(ns(topics.THRUST_COMMAND), Float32,
                               topics.qos(topics.THRUST_COMMAND))
        sending = [True]
        ros.node.create_timer(0.02, lambda: sending[0] and thrust.publish(Float32(data=0.62)))
        assert ros.spin_until(lambda: len(raw) >= 20, START_S), read_log(proc)
        assert raw[-1].thrust == pytest.approx(0.62)
        sending[0] = False  # the thrust stops; the state goes on
        ros.spin_for(STATE_TIMEOUT_S + 0.3)
        raw.clear()
        torques.clear()
        ros.spin_for(1.0)
        assert len(torques) > 20, 'the loop must still run on the fresh state'
        assert not raw, f'{len(raw)} AttitudeTargets with a thrust that stopped arriving'
        sending[0] = True  # and a fresh thrust brings the stream back
        assert ros.spin_until(lambda: len(raw) >= 5, 5.0)


def test_a_link_latency_over_the_bound_is_refused_and_the_last_one_kept(ros_processes):
    with RosClient(DOMAIN, 'latency_probe') as ros:
        proc = start_loop(ros, ros_processes)
        reports = collect_reports(ros)
        latency = ros.publisher(ns(topics.AUTOPILOT_LINK_LATENCY), Float32,
                                topics.qos(topics.AUTOPILOT_LINK_LATENCY))
        assert ros.wait_for_subscribers(latency, START_S), read_log(proc)

        def latest():
            return reports[-1][1] if reports else {}

        def refused():
            return int(latest().get('rejected_inputs.link_latency_out_of_range', 0))

        latency.publish(Float32(data=0.05))
        assert ros.spin_until(lambda: latest().get('link_latency_s') == '0.0500', START_S), \
            latest()
        refused_before = refused()
        for too_long in (1.5, 30.0):
            latency.publish(Float32(data=too_long))
            ros.spin_for(0.05)
        assert ros.spin_until(lambda: refused() == refused_before + 2, 10.0), latest()
        assert latest()['link_latency_s'] == '0.0500', latest()
        latency.publish(Float32(data=1.0))  # the bound itself is a latency
        assert ros.spin_until(lambda: latest().get('link_latency_s') == '1.0000', 10.0), latest()
        assert refused() == refused_before + 2


def test_estimator_reset_starts_the_estimate_again(ros_processes):
    with RosClient(DOMAIN, 'estimator_probe') as ros:
        proc = start_loop(ros, ros_processes, estimator='rls')
        reports = collect_reports(ros)
        assert ros.spin_until(
            lambda: reports and int(reports[-1][1].get('estimator.samples', 0)) >= 150,
            START_S), read_log(proc)
        before = int(reports[-1][1]['estimator.samples'])
        [result] = ros.set_parameters(f'{NAMESPACE}/controller', {'estimator_reset': True})
        assert result.successful, result.reason
        after = int(report_after(ros, reports, time.monotonic())['estimator.samples'])
        assert after < before, (before, after)
        # a second set to true resets again, though the value is already true
        ros.spin_until(lambda: int(reports[-1][1]['estimator.samples']) >= after + 100, 20.0)
        grown = int(reports[-1][1]['estimator.samples'])
        [result] = ros.set_parameters(f'{NAMESPACE}/controller', {'estimator_reset': True})
        assert result.successful, result.reason
        again = int(report_after(ros, reports, time.monotonic())['estimator.samples'])
        assert again < grown, (grown, again)
