"""flmpc_ros.ros.target_outputs: the next-step targets, sent only where wanted, never NaN."""

from collections import Counter
import math
from types import SimpleNamespace

from flmpc_ros.ros import topics
from flmpc_ros.ros.target_outputs import TargetOutputs
import pytest


class FakePublisher:
    def __init__(self, topic):
        self.topic_name, self.subscribers, self.sent = topic, 0, []

    def get_subscription_count(self):
        return self.subscribers


class FakeNode:
    """What TargetOutputs needs of a node: publishers it can count, and a timed publish."""

    def __init__(self):
        self.publishers = {}

    def make_publisher(self, msg_type, topic, qos):
        self.publishers[topic] = FakePublisher(topic)
        return self.publishers[topic]

    def publish_timed(self, publisher, msg):
        # the message object is refilled each cycle: keep what it held when sent
        if hasattr(msg, 'quaternion'):
            q = msg.quaternion
            publisher.sent.append((msg.header.frame_id, (q.x, q.y, q.z, q.w)))
        else:
            v = msg.vector
            publisher.sent.append((msg.header.frame_id, (v.x, v.y, v.z)))


class FakeMavros:
    def __init__(self, wants):
        self.wants, self.sent = wants, []

    def wanted(self):
        return self.wants

    def publish(self, attitude, rates_flu, stamp):
        self.sent.append((tuple(attitude), tuple(rates_flu)))


LEVEL_NORTH = SimpleNamespace(predicted_attitude=(0.0, 0.0, 0.0),
                              predicted_rates=(0.1, 0.2, 0.3))
# NED yaw 0 (north) is ROS yaw +90 deg (ENU): a quarter turn about z; FRD -> FLU flips y, z
ROS_NORTH = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
RATES_FLU = (0.1, -0.2, -0.3)


def _same_rotation(q, r):
    """Say whether q and r are one rotation (q and -q are)."""
    return abs(sum(a * b for a, b in zip(q, r))) == pytest.approx(1.0, abs=1e-12)


def _outputs(attitude_subscribers, rate_subscribers):
    node, counts = FakeNode(), Counter()
    outputs = TargetOutputs(node, counts)
    node.publishers[topics.ATTITUDE_TARGET].subscribers = attitude_subscribers
    node.publishers[topics.RATE_TARGET].subscribers = rate_subscribers
    return outputs, node, counts


@pytest.mark.parametrize('attitude_subscribers, rate_subscribers, mavros', [
    (1, 0, False), (0, 2, False), (1, 1, True), (0, 0, True)])
def test_each_target_goes_only_where_it_is_wanted(attitude_subscribers, rate_subscribers,
                                                  mavros):
    outputs, node, counts = _outputs(attitude_subscribers, rate_subscribers)
    drop_in = FakeMavros(mavros)
    assert outputs.wanted(drop_in)
    assert outputs.publish(LEVEL_NORTH, None, drop_in)
    attitude = node.publishers[topics.ATTITUDE_TARGET].sent
    rates = node.publishers[topics.RATE_TARGET].sent
    assert len(attitude) == counts['attitude'] == int(bool(attitude_subscribers))
    assert len(rates) == counts['rate'] == int(bool(rate_subscribers))
    for frame_id, xyzw in attitude:
        assert frame_id == topics.WORLD_FRAME_ID
        assert _same_rotation(xyzw, ROS_NORTH)
    for frame_id, xyz in rates:
        assert frame_id == topics.BODY_FRAME_ID
        assert xyz == pytest.approx(RATES_FLU, abs=1e-12)
    assert len(drop_in.sent) == int(mavros)
    for xyzw, rates_flu in drop_in.sent:
        assert _same_rotation(xyzw, ROS_NORTH)
        assert rates_flu == pytest.approx(RATES_FLU, abs=1e-12)


def test_nobody_listening_wants_nothing():
    outputs, _, _ = _outputs(0, 0)
    assert not outputs.wanted(FakeMavros(False))


@pytest.mark.parametrize('info', [
    SimpleNamespace(predicted_attitude=(math.nan, 0.0, 0.0), predicted_rates=(0.0, 0.0, 0.0)),
    SimpleNamespace(predicted_attitude=(0.0, 0.0, 0.0), predicted_rates=(0.0, math.inf, 0.0)),
])
def test_a_non_finite_target_sends_nothing_at_all(info):
    outputs, node, counts = _outputs(1, 1)
    drop_in = FakeMavros(True)
    assert outputs.wanted(drop_in)
    assert not outputs.publish(info, None, drop_in)
    assert not any(p.sent for p in node.publishers.values())
    assert not drop_in.sent and not counts
