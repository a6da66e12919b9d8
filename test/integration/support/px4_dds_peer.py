"""
A PX4-like uXRCE-DDS peer for the tests: PX4's /fmu topics over real DDS, no PX4 binary.

It plays what PX4's uxrce_dds_client and commander do for ``px4_dds_bridge``:

- the topic names of ``--px4-version`` (1.15, 1.16 or 1.17: ``msg_bridge.px4_topics``,
  e.g. ``/fmu/out/vehicle_status_v1`` from v1.16 and
  ``/fmu/in/vehicle_attitude_setpoint_v1`` from v1.17), in ``--namespace``;
- subscribes ``/fmu/in/offboard_control_mode``, ``vehicle_torque_setpoint``,
  ``vehicle_thrust_setpoint``, ``vehicle_rates_setpoint``, ``vehicle_attitude_setpoint``
  and ``vehicle_command`` with PX4's QoS (best effort, volatile);
- publishes what PX4's default dds_topics.yaml publishes, best effort + transient local:
  ``vehicle_odometry`` (``--odometry-hz``, 100: attitude and FRD body rates of one
  sample), ``vehicle_attitude`` (``--attitude-hz``, 50), ``sensor_combined``
  (``--sensor-hz``, 100: the gyro), and ``vehicle_status`` at 5 Hz and at once on each
  change of nav state or arming (as commander does); ``vehicle_angular_velocity`` only
  with ``--angular-velocity-hz`` > 0 (PX4 ships it commented out). Stamped in its own
  microsecond clock (time since it started, plus ``--boot-offset-s``: a clock that is not
  the bridge's). ``--latency-ms``, ``--jitter-ms`` and ``--loss`` put the /fmu/out
  messages through a ``DelayLine`` (flmpc_ros.sim.autopilot) as a serial or UDP link
  to the agent would; ``--silent-after-s`` stops all of them at that time (a dead link),
  ``--state-gap START LENGTH`` only the state topics for a while (from START after the
  first OffboardControlMode);
- PX4's offboard rule: VEHICLE_CMD_DO_SET_MODE to offboard (custom main mode 6) is taken
  only while OffboardControlMode streams (one within ``--offboard-loss-s``, COM_OF_LOSS_T);
  arming (VEHICLE_CMD_COMPONENT_ARM_DISARM) likewise only with the stream; when the
  stream stops for ``--offboard-loss-s`` in offboard, it falls back to Hold
  (NAVIGATION_STATE_AUTO_LOITER) and counts it;
- flies the nonlinear plant (``flmpc_ros.core.model.QuadrotorPlant``, quadrotor.yaml's
  inertia, RK4 at ``--physics-hz``, in step with the wall clock) from the normalized
  torque times ``--torque-max``, only when armed, in offboard, with the stream's
  thrust_and_torque flag set and a torque setpoint within ``--offboard-loss-s``
  (zero torque otherwise). Outside offboard the state is held (the peer has no
  attitude or rate loop of its own; body_rate and attitude setpoints are counted only).
  Each torque acts from when it arrived (the middleware's receipt time), as on a vehicle
  whose mixer takes it at once: the plant is integrated piecewise through the torques
  that came since the last step, so that this process's own scheduling (a late tick)
  does not change which torque acted when.

``--lockstep-dt DT`` (s; 0: real time) makes it a lockstep peer once in offboard: it
publishes one state (every enabled state topic, one sample), waits for the torque
whose ``timestamp_sample`` names that state (the bridge's promise), then integrates DT
with it and publishes the next state. The plant's time then no longer depends on how
fast this machine runs (a state unanswered for 0.1 s is sent again under a new sample,
the plant unmoved).

``--record FILE`` writes, on exit (SIGINT/SIGTERM), the plant's trace from the moment it
entered offboard: t (s), state (phi, theta, psi, p, q, r; NED/FRD), torque (N*m, FRD)
and the counts, as npz. Run::

    python test/integration/support/px4_dds_peer.py --record /tmp/peer.npz
"""

import argparse
from collections import deque
import json
import signal
import sys
import time

from flmpc_ros.core.config import load_quadrotor_params
from flmpc_ros.core.model import QuadrotorPlant
from flmpc_ros.ros import frames
from flmpc_ros.ros import topics
from flmpc_ros.sim.autopilot import DelayLine
from msg_bridge import px4_topics
import numpy as np
from px4_msgs.msg import OffboardControlMode, SensorCombined, VehicleAngularVelocity
from px4_msgs.msg import VehicleAttitude, VehicleAttitudeSetpoint, VehicleCommand
from px4_msgs.msg import VehicleOdometry, VehicleRatesSetpoint, VehicleStatus
from px4_msgs.msg import VehicleThrustSetpoint, VehicleTorqueSetpoint
import rclpy
from rclpy.executors import SingleThreadedExecutor

OFFBOARD_MAIN_MODE = 6
STATUS_PERIOD_S = 0.2
LINK_TICK_S = 0.001          # how often the delayed /fmu/out messages are handed over


class Px4DdsPeer:
    """The peer's state machine and plant; ``node`` carries its DDS endpoints."""

    def __init__(self, node, options):
        self.node = node
        self.options = options
        self.torque_max = np.asarray(options.torque_max, dtype=float)
        self.plant = QuadrotorPlant(load_quadrotor_params(),
                                    np.asarray(options.initial_state, dtype=float))
        self.dt = 1.0 / options.physics_hz
        self.start = time.monotonic()
        self.nav_state = VehicleStatus.NAVIGATION_STATE_POSCTL
        self.armed = False
        self.mode_msg = None
        self.mode_at = -np.inf
        self.first_mode_at = None   # the first OffboardControlMode: when a stream began
        self.torque_frd = np.zeros(3)
        self.torque_at = -np.inf
        self.arrived = deque()  # real time: (arrival, torque) not yet in effect in the plant
        self.acting, self.acting_at = np.zeros(3), -np.inf  # the torque in the plant, since
        self.engaged_at = None
        self.steps_done = 0
        self.trace_t, self.trace_state, self.trace_torque = [], [], []
        self.lockstep = options.lockstep_dt > 0.0
        self.last_sample_us = -1
        self.last_sample_at = -np.inf
        self.counts = dict.fromkeys((
            'offboard_control_mode', 'torque_setpoints', 'thrust_setpoints', 'rates_setpoints',
            'attitude_setpoints', 'commands', 'offboard_rejected', 'arm_rejected',
            'offboard_lost', 'bad_torque_setpoints', 'lockstep_steps', 'lockstep_resends',
            'unanswered_torques', 'published', 'link_lost'), 0)
        self.torque_hops_ms = []  # receipt - source timestamp of each torque setpoint
        self.link = DelayLine(options.latency_ms * 1e-3, options.jitter_ms * 1e-3,
                              options.loss, seed=options.seed)
        # state topic -> (period s, next due on the monotonic clock)
        self.schedule = {topic: [1.0 / hz, -np.inf] for topic, hz in (
            (topics.PX4_VEHICLE_ODOMETRY, options.odometry_hz),
            (topics.PX4_VEHICLE_ATTITUDE, options.attitude_hz),
            (topics.PX4_SENSOR_COMBINED, options.sensor_hz),
            (topics.PX4_ANGULAR_VELOCITY, options.angular_velocity_hz)) if hz > 0.0}
        self._endpoints()

    # ----- DDS ----------------------------------------------------------------------------

    def _name(self, topic):
        return px4_topics.topic_name(topic, self.options.px4_version, self.options.namespace)

    def _endpoints(self):
        node = self.node
        subscriptions = (
            (OffboardControlMode, topics.PX4_OFFBOARD_CONTROL_MODE, self._on_mode),
            (VehicleTorqueSetpoint, topics.PX4_TORQUE_SETPOINT, self._on_torque),
            (VehicleThrustSetpoint, topics.PX4_THRUST_SETPOINT, self._counter('thrust')),
            (VehicleRatesSetpoint, topics.PX4_RATES_SETPOINT, self._counter('rates')),
            (VehicleAttitudeSetpoint, topics.PX4_ATTITUDE_SETPOINT, self._counter('attitude')),
            (VehicleCommand, topics.PX4_VEHICLE_COMMAND, self._on_command))
        for msg_type, topic, callback in subscriptions:
            node.create_subscription(msg_type, self._name(topic), callback,
                                     topics.px4_peer_qos(topic))
        self.publishers = {
            topic: node.create_publisher(msg_type, self._name(topic), topics.px4_peer_qos(topic))
            for msg_type, topic in ((VehicleOdometry, topics.PX4_VEHICLE_ODOMETRY),
                                    (VehicleAttitude, topics.PX4_VEHICLE_ATTITUDE),
                                    (SensorCombined, topics.PX4_SENSOR_COMBINED),
                                    (VehicleAngularVelocity, topics.PX4_ANGULAR_VELOCITY),
                                    (VehicleStatus, topics.PX4_VEHICLE_STATUS))
            if topic in self.schedule or topic == topics.PX4_VEHICLE_STATUS}
        self.counts['published'] = dict.fromkeys(
            (self._name(topic) for topic in self.publishers), 0)
        periods = [period for period, _ in self.schedule.values()] + [STATUS_PERIOD_S]
        node.create_timer(min(periods), self._on_tick)
        node.create_timer(STATUS_PERIOD_S, self._publish_status)
        if self.options.latency_ms or self.options.jitter_ms:
            node.create_timer(LINK_TICK_S, self._deliver)

    def _send(self, topic, msg, now):
        """Put one /fmu/out message on the link to the agent (at once when it has no delay)."""
        if now - self.start >= self.options.silent_after_s:
            return
        gap_start, gap_length = self.options.state_gap
        if topic in self.schedule and self.first_mode_at is not None and \
                0.0 <= now - self.first_mode_at - gap_start < gap_length:
            return
        if not self.link.send(now, (topic, msg)):
            self.counts['link_lost'] += 1
        if not (self.options.latency_ms or self.options.jitter_ms):
            self._deliver()

    def _deliver(self):
        for _, (topic, msg) in self.link.receive(time.monotonic()):
            self.publishers[topic].publish(msg)
            self.counts['published'][self._name(topic)] += 1

    def now_us(self, now=None) -> int:
        """Return the peer's PX4 clock (us)."""
        now = time.monotonic() if now is None else now
        return int(round((now - self.start + self.options.boot_offset_s) * 1e6))

    def _counter(self, kind):
        def count(_msg):
            self.counts[f'{kind}_setpoints'] += 1
        return count

    # ----- offboard rule ------------------------------------------------------------------

    def stream_alive(self, now) -> bool:
        """Say whether OffboardControlMode came within the loss timeout."""
        return now - self.mode_at <= self.options.offboard_loss_s

    def _on_mode(self, msg):
        self.counts['offboard_control_mode'] += 1
        self.mode_msg, self.mode_at = msg, time.monotonic()
        if self.first_mode_at is None:
            self.first_mode_at = self.mode_at

    def _on_torque(self, msg, info):
        self.counts['torque_setpoints'] += 1
        xyz = np.asarray(msg.xyz, dtype=float)
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)) or np.any(np.abs(xyz) > 1.0):
            self.counts['bad_torque_setpoints'] += 1
            return
        now = time.monotonic()
        received_ns = info.get('received_timestamp') or 0
        # the middleware's receipt (system clock) on the monotonic clock: not when this
        # process got round to taking it
        arrival = min(now, now - (time.time_ns() - received_ns) * 1e-9) if received_ns \
            else now
        source_ns = info.get('source_timestamp') or 0
        if received_ns and source_ns:  # the bridge -> PX4 hop, as PX4's middleware saw it
            self.torque_hops_ms.append((received_ns - source_ns) * 1e-6)
        self.torque_frd, self.torque_at = xyz * self.torque_max, arrival
        if not self.lockstep:
            if self.engaged_at is None:
                self.arrived.clear()  # before offboard only the latest matters
            self.arrived.append((arrival, self.torque_frd.copy()))
        if self.lockstep and self.engaged_at is not None:
            if int(msg.timestamp_sample) != self.last_sample_us:
                self.counts['unanswered_torques'] += 1   # answers an older state
                return
            self._lockstep_step()

    def _on_command(self, msg):
        self.counts['commands'] += 1
        now = time.monotonic()
        if msg.command == VehicleCommand.VEHICLE_CMD_DO_SET_MODE:
            if int(round(msg.param2)) == OFFBOARD_MAIN_MODE:
                if self.stream_alive(now):
                    self._engage(now)
                else:
                    self.counts['offboard_rejected'] += 1
        elif msg.command == VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                if self.stream_alive(now) or self.nav_state != \
                        VehicleStatus.NAVIGATION_STATE_OFFBOARD:
                    self.armed = True
                else:
                    self.counts['arm_rejected'] += 1
            else:
                self.armed = False
            self._publish_status()  # commander publishes a change at once

    def _engage(self, now):
        self.nav_state = VehicleStatus.NAVIGATION_STATE_OFFBOARD
        self._publish_status()
        if self.engaged_at is None:
            self.engaged_at = now
            self.steps_done = 0
            self.record(0.0)

    def flying(self, now) -> bool:
        """Say whether the plant follows the torque setpoints now."""
        return (self.armed and self.nav_state == VehicleStatus.NAVIGATION_STATE_OFFBOARD
                and self.mode_msg is not None and bool(self.mode_msg.thrust_and_torque))

    # ----- plant and telemetry ------------------------------------------------------------

    def record(self, t):
        self.trace_t.append(t)
        self.trace_state.append(self.plant.state)
        self.trace_torque.append(self.applied_torque(time.monotonic()))

    def applied_torque(self, now):
        if not self.flying(now) or now - self.torque_at > self.options.offboard_loss_s:
            return np.zeros(3)
        return self.torque_frd.copy()

    def _lockstep_step(self):
        now = time.monotonic()
        if not self.flying(now):   # not armed yet: the plant's time does not start
            return
        torque = self.torque_frd.copy()
        count = max(1, int(round(self.options.lockstep_dt * self.options.physics_hz)))
        dt = self.options.lockstep_dt / count
        states = self.plant.step_many(torque, dt, count)
        start = len(self.trace_t)
        self.trace_t.extend(self.trace_t[start - 1] + np.arange(1, count + 1) * dt)
        self.trace_state.extend(states)
        self.trace_torque.extend([torque] * count)
        self.counts['lockstep_steps'] += 1
        self._publish_state(now)

    def _on_tick(self):
        now = time.monotonic()
        if self.nav_state == VehicleStatus.NAVIGATION_STATE_OFFBOARD and \
                not self.stream_alive(now):
            self.nav_state = VehicleStatus.NAVIGATION_STATE_AUTO_LOITER
            self.counts['offboard_lost'] += 1
            self._publish_status()
        if self.lockstep and self.engaged_at is not None:
            if now - self.last_sample_at > 0.1:
                self.counts['lockstep_resends'] += 1
                self._publish_state(now)
            return
        if self.engaged_at is not None:
            self._run_until(now)
        due = self._due_topics(now)
        if due:
            self._publish_state(now, due)

    def _run_until(self, now):
        """Integrate the plant up to ``now``, each torque from when it arrived."""
        target = int((now - self.engaged_at) / self.dt)
        flying = self.flying(now)
        while self.steps_done < target:
            start = self.engaged_at + self.steps_done * self.dt  # this step's start
            while self.arrived and self.arrived[0][0] <= start:
                self.acting_at, self.acting = self.arrived.popleft()
            # the same torque until the next one arrives or the offboard loss timeout
            until = self.arrived[0][0] if self.arrived else now
            if now - self.acting_at <= self.options.offboard_loss_s:
                until = min(until, self.acting_at + self.options.offboard_loss_s)
            count = max(1, min(target - self.steps_done,
                               int(np.ceil((until - start) / self.dt - 1e-9))))
            lost = start - self.acting_at > self.options.offboard_loss_s
            torque = np.zeros(3) if (lost or not flying) else self.acting.copy()
            states = self.plant.step_many(torque, self.dt, count) if flying else \
                np.repeat(self.plant.state[None, :], count, axis=0)
            self.trace_t.extend((self.steps_done + np.arange(1, count + 1)) * self.dt)
            self.trace_state.extend(states)
            self.trace_torque.extend([torque] * count)
            self.steps_done += count

    def _publish_state(self, now, due=None):
        """Publish the plant's state on the state topics ``due`` (all enabled: None)."""
        state = self.plant.state
        stamp = max(self.now_us(now), self.last_sample_us + 1)
        self.last_sample_us, self.last_sample_at = stamp, now
        q = [float(v) for v in frames.core_euler_to_mavlink_quaternion(state[0:3])]
        rates = [float(v) for v in state[3:6]]
        for topic in (self.schedule if due is None else due):
            if topic == topics.PX4_VEHICLE_ODOMETRY:
                nan3 = [float('nan')] * 3
                msg = VehicleOdometry(
                    timestamp=stamp, timestamp_sample=stamp,
                    pose_frame=VehicleOdometry.POSE_FRAME_NED, position=nan3, q=q,
                    velocity_frame=VehicleOdometry.VELOCITY_FRAME_NED, velocity=nan3,
                    angular_velocity=rates, position_variance=nan3,
                    orientation_variance=[1e-4] * 3, velocity_variance=nan3)
            elif topic == topics.PX4_VEHICLE_ATTITUDE:
                msg = VehicleAttitude(timestamp=stamp, timestamp_sample=stamp, q=q,
                                      delta_q_reset=[0.0, 0.0, 0.0, 0.0], quat_reset_counter=0)
            elif topic == topics.PX4_SENSOR_COMBINED:
                # the gyro's sample time is the message's timestamp
                msg = SensorCombined(timestamp=stamp, gyro_rad=rates,
                                     gyro_integral_dt=int(1e6 / self.options.sensor_hz),
                                     accelerometer_m_s2=[0.0, 0.0, -9.81])
            else:
                msg = VehicleAngularVelocity(timestamp=stamp, timestamp_sample=stamp, xyz=rates,
                                             xyz_derivative=[0.0, 0.0, 0.0])
            self._send(topic, msg, now)

    def _due_topics(self, now):
        """Return the state topics whose period has come round (and book their next time)."""
        due = []
        for topic, slot in self.schedule.items():
            period, next_at = slot
            if now >= next_at - 0.25 * period:
                due.append(topic)
                slot[1] = now + period if now - next_at > period else next_at + period
        return due

    def _publish_status(self):
        armed = VehicleStatus.ARMING_STATE_ARMED if self.armed else \
            VehicleStatus.ARMING_STATE_DISARMED
        self._send(topics.PX4_VEHICLE_STATUS, VehicleStatus(
            timestamp=self.now_us(), nav_state=self.nav_state, nav_state_user_intention=(
                self.nav_state), arming_state=armed, system_id=1, component_id=1,
            vehicle_type=VehicleStatus.VEHICLE_TYPE_ROTARY_WING, pre_flight_checks_pass=True),
            time.monotonic())

    def save(self, path):
        np.savez(path, t=np.asarray(self.trace_t), state=np.asarray(self.trace_state),
                 torque=np.asarray(self.trace_torque),
                 counts=json.dumps(self.counts), nav_state=self.nav_state, armed=self.armed)


def parse(argv):
    """Parse the peer's command line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--namespace', default='', help="PX4_UXRCE_DDS_NS ('' or px4_1)")
    parser.add_argument('--torque-max', type=float, nargs=3, default=(1.0, 1.0, 1.0),
                        help="N*m that PX4's normalized +-1 stands for, per axis")
    parser.add_argument('--px4-version', default='1.15', choices=px4_topics.RELEASES,
                        help='the release whose topic names it uses')
    parser.add_argument('--physics-hz', type=float, default=1000.0)
    parser.add_argument('--odometry-hz', type=float, default=100.0,
                        help='vehicle_odometry rate (0: not published)')
    parser.add_argument('--attitude-hz', type=float, default=50.0,
                        help='vehicle_attitude rate (0: not published)')
    parser.add_argument('--sensor-hz', type=float, default=100.0,
                        help='sensor_combined rate (0: not published)')
    parser.add_argument('--angular-velocity-hz', type=float, default=0.0,
                        help='vehicle_angular_velocity rate (0, the stock set-up: none)')
    parser.add_argument('--latency-ms', type=float, default=0.0,
                        help='one-way delay of the /fmu/out messages')
    parser.add_argument('--jitter-ms', type=float, default=0.0, help='uniform jitter +- this')
    parser.add_argument('--loss', type=float, default=0.0,
                        help='fraction of /fmu/out messages lost, [0, 1)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the delay and loss')
    parser.add_argument('--silent-after-s', type=float, default=float('inf'),
                        help='publish nothing on /fmu/out from this time on (a dead link)')
    parser.add_argument('--state-gap', type=float, nargs=2, default=(0.0, 0.0),
                        metavar=('START_S', 'LENGTH_S'),
                        help='no state topics (vehicle_status goes on) for LENGTH_S from '
                             'START_S after the first OffboardControlMode: an estimator '
                             'that stops')
    parser.add_argument('--offboard-loss-s', type=float, default=0.5,
                        help='COM_OF_LOSS_T: no OffboardControlMode this long ends offboard')
    parser.add_argument('--boot-offset-s', type=float, default=12.5,
                        help="the peer's clock at its start (s): not the bridge's clock")
    parser.add_argument('--initial-state', type=float, nargs=6, default=(0.0,) * 6)
    parser.add_argument('--lockstep-dt', type=float, default=0.0,
                        help='s per answered torque once in offboard; 0: real time')
    parser.add_argument('--record', default='', help='npz trace written on exit')
    return parser.parse_args(argv)


def main(argv=None) -> int:
    """Run the peer until SIGINT or SIGTERM."""
    options = parse(sys.argv[1:] if argv is None else argv)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('px4_dds_peer', context=context)
    peer = Px4DdsPeer(node, options)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.05)
    finally:
        if options.record:
            peer.save(options.record)
        hops = peer.torque_hops_ms
        print(json.dumps({'counts': peer.counts, 'nav_state': int(peer.nav_state),
                          'armed': peer.armed,
                          'torque_hop_ms': {'p50': float(np.percentile(hops, 50)),
                                            'p99': float(np.percentile(hops, 99))}
                          if hops else None}), flush=True)
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
