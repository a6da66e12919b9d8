"""
sim_node's seeds make runs with noise reproducible (sim_node processes over DDS).

sim_node runs in lockstep with measurement noise and a white torque disturbance; the test
answers every state with a zero torque stamped like it, so the plant's time is its own and
the k-th state is the same sample in every run. Two runs with the same ``seed`` and
``disturbance_seed`` publish bit-identical noisy states; a different ``seed`` changes
every measurement, a different ``disturbance_seed`` the plant's path (so the measurements
drift apart after the first period). The same noise layers in process
(``MeasurementNoise``, ``TorqueDisturbance``, the classes sim_node uses) give the same
answer from the seed alone.
"""

from flmpc_ros.ros import topics
from flmpc_ros.ros.messages import stamp_ns
from flmpc_ros.sim.scenario import MeasurementNoise, TorqueDisturbance
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from sensor_msgs.msg import Imu
from support.ros_helpers import read_log, RosClient, start_node, stop

pytestmark = pytest.mark.integration

DOMAIN = 86
NAMESPACE = '/seed_probe'  # the node's topics, told from any other on the domain
PERIODS = 20
PERIOD_S = 0.01
NOISE = {'angle_noise_std_rad': [0.01, 0.02, 0.03], 'rate_noise_std_rad_s': [0.1, 0.2, 0.3],
         'torque_noise_std_nm': [0.05, 0.05, 0.05]}
RUN_TIMEOUT_S = 120.0  # a first start after an install compiles the plant: slow when loaded


def noisy_states(seed: int, disturbance_seed: int) -> dict:
    """Run sim_node for PERIODS lockstep periods; return {stamp_ns: (orientation, rates)}."""
    params = {'lockstep': True, 'control_period_s': PERIOD_S, 'lockstep_timeout_s': 0.5,
              'max_sim_time_s': PERIODS * PERIOD_S, 'seed': seed,
              'disturbance_seed': disturbance_seed,
              'initial_state': [0.1, -0.1, 0.2, 0.0, 0.0, 0.0], **NOISE}
    proc = start_node('sim_node', DOMAIN, namespace=NAMESPACE, params=params)
    states = {}
    try:
        with RosClient(DOMAIN, 'seed_probe') as ros:
            torque_pub = ros.publisher(f'{NAMESPACE}/{topics.TORQUE_COMMAND}', WrenchStamped,
                                       topics.qos(topics.TORQUE_COMMAND))

            def answer(msg):
                stamp = stamp_ns(msg.header.stamp)
                o, w = msg.orientation, msg.angular_velocity
                states.setdefault(stamp, ((o.x, o.y, o.z, o.w), (w.x, w.y, w.z)))
                reply = WrenchStamped()
                reply.header.stamp = msg.header.stamp
                reply.header.frame_id = topics.BODY_FRAME_ID
                torque_pub.publish(reply)

            ros.node.create_subscription(Imu, f'{NAMESPACE}/{topics.STATE_IMU}', answer,
                                         topics.qos(topics.STATE_IMU, reliable_state=True))
            finished = ros.spin_until(lambda: proc.poll() is not None, timeout=RUN_TIMEOUT_S)
            assert finished, f'sim_node did not reach max_sim_time_s:\n{read_log(proc)}'
    finally:
        stop(proc)
    assert len(states) >= PERIODS, f'{len(states)} states:\n{read_log(proc)}'
    return states


def as_array(states: dict) -> np.ndarray:
    """Return the states in time order, 7 numbers each (quaternion, rates)."""
    return np.array([np.r_[states[t][0], states[t][1]] for t in sorted(states)])


@pytest.fixture(scope='module')
def runs():
    """Run four times: equal seeds twice, another seed, another disturbance seed."""
    return {'a': noisy_states(11, 21), 'b': noisy_states(11, 21),
            'other_seed': noisy_states(12, 21), 'other_disturbance': noisy_states(11, 22)}


def test_the_same_seeds_publish_identical_noisy_states(runs):
    assert sorted(runs['a']) == sorted(runs['b'])
    np.testing.assert_array_equal(as_array(runs['a']), as_array(runs['b']))
    first = as_array(runs['a'])
    assert np.ptp(first[:, 4:], axis=0).min() > 0.0  # the rates are noisy, not constant


def test_another_seed_changes_every_measurement(runs):
    a, other = as_array(runs['a']), as_array(runs['other_seed'])
    assert a.shape == other.shape
    assert np.all(np.any(a != other, axis=1))


def test_another_disturbance_seed_changes_the_plant_path(runs):
    a, other = as_array(runs['a']), as_array(runs['other_disturbance'])
    assert a.shape == other.shape
    np.testing.assert_array_equal(a[0], other[0])  # t = 0: the same state, the same noise
    assert np.all(np.any(a[2:] != other[2:], axis=1))


def test_the_noise_layers_repeat_from_their_seed():
    """The classes sim_node builds: equal seeds, equal streams; reset restarts them."""
    x = np.array([0.1, -0.1, 0.2, 0.0, 0.0, 0.0])
    first, second = (MeasurementNoise(NOISE['angle_noise_std_rad'],
                                      NOISE['rate_noise_std_rad_s'], 11) for _ in range(2))
    samples = [first.apply(x) for _ in range(5)]
    np.testing.assert_array_equal(samples, [second.apply(x) for _ in range(5)])
    first.reset()
    np.testing.assert_array_equal(samples, [first.apply(x) for _ in range(5)])
    other = MeasurementNoise(NOISE['angle_noise_std_rad'], NOISE['rate_noise_std_rad_s'], 12)
    assert not np.array_equal(samples[0], other.apply(x))
    torques = [TorqueDisturbance(std=NOISE['torque_noise_std_nm'], seed=21) for _ in range(2)]
    np.testing.assert_array_equal([torques[0].sample() for _ in range(5)],
                                  [torques[1].sample() for _ in range(5)])
