"""
What ``px4_dds_bridge`` reads from PX4: the release's topic names and the vehicle state.

Two mixins of the node (before ``rclpy.node.Node``):

- ``Px4Release``: the release whose names the bridge uses, from ``px4_version`` or, with
  ``auto``, from the ROS graph (``msg_bridge.px4_topics.detect_release``), looked at every
  ``AUTO_POLL_S`` until it settles; a warning after ``AUTO_WARN_S`` without one. Until
  then the bridge has no PX4 endpoint at all, so it streams nothing on a guess.
- ``Px4StateInput``: the state from what stock PX4 publishes, by ``state_source``:
  ``odometry`` (VehicleOdometry: quaternion and FRD body rates of one estimator sample),
  ``attitude_sensor_combined`` (VehicleAttitude paired with SensorCombined's gyro) or
  ``attitude_angular_velocity`` (VehicleAttitude with VehicleAngularVelocity, which PX4
  publishes only when enabled in its dds_topics.yaml). Each state becomes one
  ``autopilot/imu`` (REP 103), stamped with the sample's own ``timestamp_sample`` in this
  node's clock, so the controller's latency compensation ages it from the measurement.
  ``state_age`` is how old the newest state is, which the stream gate checks.

Garbage (NaN, zero-norm quaternions, an unknown pose frame) is dropped and counted, as
are samples older than ``state_timeout`` or not newer than the last.
"""

import math
import time
from typing import Callable, Optional

from flmpc_ros.ros import topics
from flmpc_ros.ros.messages import imu_message, stamp_from_ns
from msg_bridge import px4_encode, px4_topics

AUTO_POLL_S = 0.5        # how often auto looks at the graph
AUTO_WARN_S = 5.0        # auto warns once when nothing settled by then
# While more than one release fits (PX4's endpoints still being discovered), auto waits
# this long from when PX4 first showed before it takes one of them: they name every topic
# the bridge uses alike, but the one it reports should be the one PX4 runs.
AUTO_SETTLE_S = 3.0
WARN_THROTTLE_S = 5.0
STATE_COUNTS = ('imu_published', 'rejected_attitude', 'rejected_angular_velocity',
                'rejected_odometry', 'stale_px4_samples', 'unpaired_rates')


class Px4Release:
    """The PX4 release of the bridge's topic names; see the module docstring."""

    def _start_release(self, on_release: Callable[[str], None], timer) -> None:
        """Call ``on_release(release)`` now (fixed) or once auto settles (``timer`` polls)."""
        self.release: Optional[str] = None
        self._on_release = on_release
        self._auto_since = time.monotonic()
        self._px4_seen_at: Optional[float] = None
        self._auto_warned = False
        self._auto_timer = None
        fixed = self.settings['px4_version']
        if fixed != px4_topics.AUTO:
            self._settle(fixed)
            return
        self._auto_timer = timer(AUTO_POLL_S, self._look_for_release)
        self._look_for_release()

    def _look_for_release(self) -> None:
        graph = self.get_topic_names_and_types()
        namespace = self.settings['px4_namespace']
        candidates = px4_topics.release_candidates(graph, namespace)
        now = time.monotonic()
        if self.release is not None:   # settled on names two releases share: which is it
            if len(candidates) == 1 and candidates[0] != self.release and \
                    px4_topics.choose_release(candidates + [self.release], self._needed(),
                                              namespace) is not None:
                self.get_logger().info(f'PX4 is {candidates[0]} (the same topic names)')
                self.release = candidates[0]
            if len(candidates) == 1:
                self._auto_timer.cancel()
            return
        if candidates and self._px4_seen_at is None:
            self._px4_seen_at = now
        release = px4_topics.choose_release(candidates, self._needed(), namespace)
        if release is not None and (len(candidates) == 1 or
                                    now - self._px4_seen_at >= AUTO_SETTLE_S):
            self._settle(release, candidates)
            return
        if not self._auto_warned and time.monotonic() - self._auto_since > AUTO_WARN_S:
            self._auto_warned = True
            found = px4_topics.release_candidates(graph, self.settings['px4_namespace'])
            self.get_logger().warning(
                f'px4_version auto: no PX4 release settled after {AUTO_WARN_S:g} s '
                f"(releases that fit the graph: {', '.join(found) or 'none'}); nothing is "
                'streamed until one does. Is the uXRCE-DDS agent running, and '
                'px4_namespace right? Set px4_version to 1.15, 1.16 or 1.17 to fix it.')

    def _needed(self):
        return px4_topics.needed_topics(self.settings['mode'], self.settings['state_source'])

    def _settle(self, release: str, candidates=()) -> None:
        self.release = release
        if self._auto_timer is not None and len(candidates) <= 1:
            self._auto_timer.cancel()   # else it goes on telling the two apart
        found = ''
        if self.settings['px4_version'] == px4_topics.AUTO:
            found = ' found in the graph' + (
                f" (it fits {' and '.join(candidates)} alike, whose names for these topics "
                'are the same)' if len(candidates) > 1 else '')
        self.get_logger().info(
            f'PX4 {release} topic names ({self.px4_name(topics.PX4_VEHICLE_STATUS)}, ...)'
            + found)
        self._on_release(release)

    def px4_name(self, topic: str) -> str:
        """Return the ROS name of a PX4 topic in the settled release ('' before one)."""
        if self.release is None:
            return ''
        return px4_topics.topic_name(topic, self.release, self.settings['px4_namespace'])


class Px4StateInput:
    """The vehicle state from PX4's topics into ``autopilot/imu``; see the module docstring."""

    def _reset_state(self) -> None:
        self._attitude = None         # (timestamp_sample, orientation) of the last attitude
        self._last_sample = {}        # topic -> the last accepted timestamp_sample
        self._state_sample_us: Optional[int] = None   # the newest state published

    def _make_state_inputs(self, subscribe) -> None:
        """Subscribe the topics of ``state_source``; ``subscribe(type, topic, callback)``."""
        # imported here, not at the top: without px4_msgs the node's main says what to
        # install instead of failing on an import
        from px4_msgs.msg import SensorCombined, VehicleAngularVelocity, VehicleAttitude
        from px4_msgs.msg import VehicleOdometry
        self._reset_state()
        handlers = {
            topics.PX4_VEHICLE_ODOMETRY: (VehicleOdometry, self._on_px4_odometry),
            topics.PX4_VEHICLE_ATTITUDE: (VehicleAttitude, self._on_px4_attitude),
            topics.PX4_SENSOR_COMBINED: (SensorCombined, self._on_px4_gyro),
            topics.PX4_ANGULAR_VELOCITY: (VehicleAngularVelocity, self._on_px4_rates),
        }
        for topic in px4_topics.STATE_SOURCES[self.settings['state_source']]:
            msg_type, callback = handlers[topic]
            subscribe(msg_type, topic, callback)

    def state_age(self, now: float) -> float:
        """Age (s) of the newest state published, in PX4's clock (inf: none yet)."""
        if self._state_sample_us is None:
            return math.inf
        return self.time_base.age_s(self._state_sample_us, now)

    def _sample_ok(self, topic: str, timestamp: int, sample: int, what: str) -> bool:
        """Sync the time base; drop (and count) a sample that is stale or goes back."""
        now = time.monotonic()
        resets = self.time_base.resets
        self.time_base.observe(timestamp, now)
        if self.time_base.resets != resets:   # PX4 restarted: its samples start again
            self._reset_state()
        if sample <= self._last_sample.get(topic, -1) or \
                self.time_base.age_s(sample, now) > self.settings['state_timeout']:
            self.counts['stale_px4_samples'] += 1
            self.get_logger().warning(f'dropped a stale {what} sample',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return False
        self._last_sample[topic] = sample
        return True

    def _reject_px4(self, key: str, what: str, error: ValueError) -> None:
        self.counts[key] += 1
        self.get_logger().warning(f'rejected {what}: {error}',
                                  throttle_duration_sec=WARN_THROTTLE_S)

    def _on_px4_odometry(self, msg) -> None:
        try:
            state = px4_encode.odometry_state(msg.q, msg.angular_velocity, msg.pose_frame)
        except ValueError as error:
            self._reject_px4('rejected_odometry', 'VehicleOdometry', error)
            return
        sample = int(msg.timestamp_sample) or int(msg.timestamp)
        if self._sample_ok(topics.PX4_VEHICLE_ODOMETRY, int(msg.timestamp), sample,
                           'odometry'):
            self._publish_state(state, sample)

    def _on_px4_attitude(self, msg) -> None:
        try:
            orientation = px4_encode.ros_state(msg.q, (0.0, 0.0, 0.0)).orientation_xyzw
        except ValueError as error:
            self._reject_px4('rejected_attitude', 'VehicleAttitude', error)
            return
        sample = int(msg.timestamp_sample) or int(msg.timestamp)
        if self._sample_ok(topics.PX4_VEHICLE_ATTITUDE, int(msg.timestamp), sample,
                           'attitude'):
            self._attitude = (sample, orientation)

    def _on_px4_gyro(self, msg) -> None:
        # SensorCombined's timestamp is the gyro sample's own time
        self._on_body_rates(topics.PX4_SENSOR_COMBINED, int(msg.timestamp),
                            int(msg.timestamp), msg.gyro_rad, 'SensorCombined.gyro_rad')

    def _on_px4_rates(self, msg) -> None:
        self._on_body_rates(topics.PX4_ANGULAR_VELOCITY, int(msg.timestamp),
                            int(msg.timestamp_sample) or int(msg.timestamp), msg.xyz,
                            'VehicleAngularVelocity.xyz')

    def _on_body_rates(self, topic: str, timestamp: int, sample: int, rates_frd,
                       what: str) -> None:
        """One Imu per rate sample, with the latest attitude within attitude_pairing_s."""
        if self._attitude is None:
            return
        try:
            rates = px4_encode.ros_rates(rates_frd, what)
        except ValueError as error:
            self._reject_px4('rejected_angular_velocity', what, error)
            return
        if not self._sample_ok(topic, timestamp, sample, 'body rate'):
            return
        if not px4_encode.pair_fresh(sample, self._attitude[0],
                                     self.settings['attitude_pairing_s']):
            self.counts['unpaired_rates'] += 1
            return
        self._publish_state(px4_encode.Px4State(self._attitude[1], rates), sample)

    def _publish_state(self, state: px4_encode.Px4State, sample_us: int) -> None:
        # stamp: when PX4 took the sample, in this node's clock (its age subtracted)
        now = self.get_clock().now().nanoseconds
        age_ns = max(0.0, self.time_base.age_s(sample_us, time.monotonic())) * 1e9
        stamp = max(1, int(now - age_ns))
        msg = imu_message(stamp_from_ns(stamp), self.settings['frame_id'],
                          state.orientation_xyzw, state.angular_velocity_flu)
        self.samples.add(stamp, sample_us)
        self._state_sample_us = sample_us
        self.imu_pub.publish(msg)
        self.counts['imu_published'] += 1
