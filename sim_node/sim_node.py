"""
sim_node: the core's nonlinear quadrotor plant (``flmpc_ros.core.model``) as a ROS 2 node.

A thin adapter: ``QuadrotorPlant`` integrates the equations, ``MeasurementNoise`` and
``TorqueDisturbance`` (``flmpc_ros.sim.scenario``) add the noise and disturbance layers,
``flmpc_ros.ros.frames`` converts between the core (NED/FRD) and ROS (ENU/FLU), and
``flmpc_ros.ros.topics`` names every topic. The node only moves data and keeps time.

Real-time mode (``lockstep`` false): a steady-clock timer at ``state_rate_hz`` integrates
the plant in fixed steps of 1/``rate_hz`` up to the wall time elapsed since the start,
holding the latest torque command, and publishes the state. When it falls behind by more
than ``MAX_CATCH_UP_S`` it drops the excess (counted, logged) instead of spiralling.
With ``realtime_wait_subscribers`` > 0 the run is held (nothing published, time not
advancing) until that many state readers and a torque publisher are matched, then
``START_SETTLE_S`` more: the other nodes' start-up and discovery would otherwise
delay the loop's first periods.

Lockstep mode (``lockstep`` true; the node owns /clock, as crazyswarm2's crazyflie_sim
does): for t = k * ``control_period_s`` it publishes /clock = t; with
``lockstep_wait_setpoint`` it waits for a setpoint stamped t (the reference node answers
every /clock) and then ``lockstep_setpoint_settle_s`` more, since delivery to different
readers is not ordered and the controller may get the setpoint a little later; then it
publishes the state stamped t on reliable topics and waits for a torque command whose
header.stamp equals t. It holds that torque for ``control_period_s`` (``rate_hz`` RK4
steps, a fresh disturbance sample per step, as ``flmpc_ros.sim.simulation`` does) and moves
on to k + 1. While the setpoint is missing /clock is repeated every
``SETPOINT_RESEND_S``; without a command within ``lockstep_timeout_s`` of wall time the
same state (same noise sample) is re-sent. Before k = 0 it waits until a controller is
matched (a subscriber of the state, a publisher of the torque) and
``lockstep_wait_subscribers`` subscribers of the true state, then ``START_SETTLE_S``
more, so the first state is not sent into the void. The plant never sees wall time:
given the same commands, runs are bit-identical.

Topics (relative, so a namespace moves them): publishes STATE_IMU (measurement: true
state plus noise), STATE_ATTITUDE and STATE_RATES (the same measurement split),
TRUE_STATE_IMU (noise-free), /clock (lockstep only); subscribes TORQUE_COMMAND (torque in
body FLU; a non-finite one is ignored, counted and logged, and the last good torque
held) and, with ``lockstep_wait_setpoint``, SETPOINT_EULER. Service SIM_RESET
(std_srvs/Trigger) puts the plant, noise and disturbance back to their start at t = 0
(in lockstep /clock jumps back to 0; the controller keeps its own memory).

A ``scenario`` (shipped name or path) supplies the defaults of ``initial_state``, the
noise and disturbance parameters, their seeds, the inertia overrides and its plant change
(``inertia_change_time_s``, ``inertia_change_scale``: a payload mid-run, applied at the
first integration step at or after that plant time, as ``flmpc_ros.sim.simulation`` does);
parameters given explicitly still win. With ``max_sim_time_s`` > 0 the node publishes the state at
that time and exits with code 0.
"""

import sys
import time
from typing import Optional

from flmpc_ros.core.config import load_node_defaults
from flmpc_ros.core.config import load_quadrotor_params
from flmpc_ros.core.config import ParamSpec
from flmpc_ros.core.config import Settings
from flmpc_ros.core.model import QuadrotorPlant
from flmpc_ros.ros import frames
from flmpc_ros.ros import messages
from flmpc_ros.ros import topics
from flmpc_ros.ros.messages import NS_PER_S, stamp_from_ns, stamp_ns
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main, spin_node
from flmpc_ros.ros.params import declare_schema, RuntimeParameters
from flmpc_ros.sim.scenario import load_scenario
from flmpc_ros.sim.scenario import MeasurementNoise
from flmpc_ros.sim.scenario import PlantChange
from flmpc_ros.sim.scenario import PlantSchedule
from flmpc_ros.sim.scenario import resolve_scenario
from flmpc_ros.sim.scenario import TorqueDisturbance
from flmpc_ros.sim.simulation import plant_steps_per_control_step
from geometry_msgs.msg import QuaternionStamped
from geometry_msgs.msg import Vector3Stamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger

MAX_CATCH_UP_S = 0.05      # real time: at most this much plant time per tick
POLL_PERIOD_S = 0.02       # lockstep: how often the start gate and timeouts are checked
SETPOINT_RESEND_S = 0.1    # lockstep: /clock is repeated this often while no setpoint came
START_SETTLE_S = 0.5       # wait this long after the start gate opened (both modes)
ACK_TIMEOUT_S = 1.0        # how long the last messages may take to be acknowledged
LOG_THROTTLE_S = 5.0

INERTIA_NAMES = ('ixx', 'iyy', 'izz')  # quadrotor.yaml's names; plant_<name> here

SIM_SCHEMA = (
    ParamSpec('scenario', 'str', '-', 'shipped scenario name (case2) or path; supplies the '
              "defaults of the state, noise, disturbance, seed and inertia parameters; '' = "
              'none'),
    ParamSpec('rate_hz', 'float', 'Hz', 'plant integration rate: one RK4 step of 1/rate_hz',
              1.0, 1e5),
    ParamSpec('state_rate_hz', 'float', 'Hz', 'state publish rate in real-time mode',
              0.1, 1e5),
    ParamSpec('initial_state', 'float_array', 'rad, rad/s',
              'initial (phi, theta, psi, p, q, r): core NED/FRD Z-Y-X Euler, body rates',
              -100.0, 100.0, length=6),
    ParamSpec('angle_noise_std_rad', 'float_array', 'rad',
              'measurement noise std on phi, theta, psi', 0.0, 10.0, length=3),
    ParamSpec('rate_noise_std_rad_s', 'float_array', 'rad/s',
              'measurement noise std on p, q, r', 0.0, 100.0, length=3),
    ParamSpec('torque_disturbance_nm', 'float_array', 'N*m',
              'constant torque disturbance, body FRD', -100.0, 100.0, length=3),
    ParamSpec('torque_noise_std_nm', 'float_array', 'N*m',
              'white torque disturbance std, drawn every plant step, body FRD',
              0.0, 100.0, length=3),
    ParamSpec('seed', 'int', '-', 'seed of the measurement noise', 0, 2 ** 31 - 1),
    ParamSpec('disturbance_seed', 'int', '-', 'seed of the white torque disturbance',
              0, 2 ** 31 - 1),
    ParamSpec('plant_ixx', 'float', 'kg*m^2', "the plant's roll inertia; 0 = nominal "
              '(config/quadrotor.yaml ixx)', 0.0, 100.0),
    ParamSpec('plant_iyy', 'float', 'kg*m^2', "the plant's pitch inertia; 0 = nominal",
              0.0, 100.0),
    ParamSpec('plant_izz', 'float', 'kg*m^2', "the plant's yaw inertia; 0 = nominal",
              0.0, 100.0),
    ParamSpec('inertia_change_time_s', 'float', 's',
              'plant time at which the inertia changes (a payload); 0 = never', 0.0, 1e7),
    ParamSpec('inertia_change_scale', 'float_array', '-',
              'the inertia (Ix, Iy, Iz) from then on, times that at t = 0', 0.0, 100.0,
              low_open=True, length=3),
    ParamSpec('lockstep', 'bool', '-',
              'true: own /clock and advance only on torque commands stamped with the state'),
    ParamSpec('control_period_s', 'float', 's',
              'lockstep: plant time advanced per torque command', 0.0, 1.0, low_open=True),
    ParamSpec('lockstep_timeout_s', 'float', 's',
              'lockstep: wall time without an answer before the messages are re-sent',
              0.0, 600.0, low_open=True),
    ParamSpec('lockstep_wait_setpoint', 'bool', '-',
              'lockstep: send the state of t only once a setpoint stamped t has arrived'),
    ParamSpec('lockstep_setpoint_settle_s', 'float', 's',
              'lockstep: wall time between the setpoint of t arriving and the state of t '
              'being sent, so that the controller surely has the setpoint first', 0.0, 1.0),
    ParamSpec('lockstep_wait_subscribers', 'int', '-',
              'lockstep: matched subscribers of sim/true_imu needed before t = 0 is sent',
              0, 100),
    ParamSpec('realtime_wait_subscribers', 'int', '-',
              'real time: hold the run (nothing published, time not advancing) until '
              'state/imu has this many matched subscribers and command/torque a publisher '
              '(then 0.5 s more)',
              0, 100),
    ParamSpec('max_sim_time_s', 'float', 's',
              'stop (exit code 0) at this plant time; 0 = run forever', 0.0, 1e7),
    ParamSpec('torque_timeout_s', 'float', 's',
              'real time: wall time without a torque command after which the applied torque '
              "is zero (an ESC's or an autopilot's offboard loss); 0 = hold it forever",
              0.0, 600.0),
)
PARAMETER_SCHEMA = SIM_SCHEMA
# taken at run time (the noise and disturbance restart from their seeds, the state timer
# from now, initial_state at the next reset); the others are read at start-up only
NOISE_PARAMETERS = ('angle_noise_std_rad', 'rate_noise_std_rad_s', 'seed')
DISTURBANCE_PARAMETERS = ('torque_disturbance_nm', 'torque_noise_std_nm', 'disturbance_seed')
LIVE_PARAMETERS = (*NOISE_PARAMETERS, *DISTURBANCE_PARAMETERS, 'state_rate_hz',
                   'initial_state', 'max_sim_time_s', 'lockstep_timeout_s',
                   'lockstep_setpoint_settle_s', 'lockstep_wait_subscribers',
                   'realtime_wait_subscribers')
FIXED_DEFAULTS = load_node_defaults('sim_node.yaml', '/**/sim_node', SIM_SCHEMA)
SCENARIO_SPEC = SIM_SCHEMA[0]


def timed_out(last_command_s, now_s: float, timeout_s: float) -> bool:
    """Return whether the last torque command (monotonic time, None: none yet) is too old."""
    return timeout_s > 0.0 and last_command_s is not None and now_s - last_command_s > timeout_s


def scenario_defaults(scenario) -> dict:
    """Return the parameter defaults a scenario implies (zeros without one)."""
    if scenario is None:
        zeros = (0.0, 0.0, 0.0)
        return {'initial_state': (0.0,) * 6, 'angle_noise_std_rad': zeros,
                'rate_noise_std_rad_s': zeros, 'torque_disturbance_nm': zeros,
                'torque_noise_std_nm': zeros, 'seed': 0, 'disturbance_seed': 0,
                **{f'plant_{name}': 0.0 for name in INERTIA_NAMES},
                'inertia_change_time_s': 0.0, 'inertia_change_scale': (1.0, 1.0, 1.0)}
    overrides = scenario.plant_overrides
    if len(scenario.plant_changes) > 1:
        raise ValueError(f'{scenario.source}: sim_node takes one plant change, the scenario '
                         f'has {len(scenario.plant_changes)}')
    change = scenario.plant_changes[0] if scenario.plant_changes else None
    return {
        'initial_state': scenario.initial_state,
        'angle_noise_std_rad': scenario.noise.angle_std_rad,
        'rate_noise_std_rad_s': scenario.noise.rate_std_rad_s,
        'torque_disturbance_nm': scenario.disturbance.torque_nm,
        'torque_noise_std_nm': scenario.disturbance.torque_std_nm,
        'seed': scenario.noise.seed,
        'disturbance_seed': scenario.disturbance.seed,
        **{f'plant_{name}': float(overrides.get(name, 0.0)) for name in INERTIA_NAMES},
        'inertia_change_time_s': change.time_s if change else 0.0,
        'inertia_change_scale': tuple(float(change.inertia_scale.get(name, 1.0)) if change
                                      else 1.0 for name in INERTIA_NAMES),
    }


def check_sim_settings(settings: Settings):
    """Cross-parameter rules: a lockstep period must be whole plant steps at >= 1 kHz."""
    if settings['lockstep']:
        plant_steps_per_control_step(settings['rate_hz'], settings['control_period_s'])


def _diagonal(values) -> list:
    return [float(values[0]), 0.0, 0.0, 0.0, float(values[1]), 0.0, 0.0, 0.0, float(values[2])]


def imu_message(state, stamp, variances=None) -> Imu:
    """Build an Imu (ENU/FLU) from a core state; ``variances``: 6 variances or None."""
    quaternion, rates_flu = frames.core_state_to_ros_imu(state)
    msg = messages.imu_message(stamp, topics.BODY_FRAME_ID, quaternion, rates_flu)
    if variances is not None:
        # The noise is on Z-Y-X Euler angles, so about the fixed axes this is only an
        # approximation; it still tells a consumer how noisy the measurement is.
        msg.orientation_covariance = _diagonal(variances[0:3])
        msg.angular_velocity_covariance = _diagonal(variances[3:6])
    return msg


def state_messages(true_state, measured, stamp, variances=None) -> list:
    """Return (topic, message) pairs for one instant: true state first, then measurement."""
    imu = imu_message(measured, stamp, variances)
    attitude = QuaternionStamped()
    attitude.header.stamp, attitude.header.frame_id = stamp, topics.WORLD_FRAME_ID
    attitude.quaternion = imu.orientation
    rates = Vector3Stamped()
    rates.header.stamp, rates.header.frame_id = stamp, topics.BODY_FRAME_ID
    rates.vector = imu.angular_velocity
    return [(topics.TRUE_STATE_IMU, imu_message(true_state, stamp)),
            (topics.STATE_ATTITUDE, attitude), (topics.STATE_RATES, rates),
            (topics.STATE_IMU, imu)]


class SimNode(Node):
    """Integrate the plant and exchange state and torque with the controller."""

    def __init__(self, **kwargs):
        super().__init__('sim_node', **kwargs)
        self.settings = self._read_parameters()
        self.finished = Future()
        self.counters = {'bad_commands': 0, 'stale_commands': 0, 'resends': 0,
                         'clock_resends': 0, 'dropped_steps': 0, 'diverged': 0,
                         'torque_timeouts': 0}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = None
        self._setup_plant()
        self._setup_interfaces()
        self._start_run()
        self._log_start()

    # ----- set-up -------------------------------------------------------------------------

    def _read_parameters(self) -> Settings:
        try:
            name = declare_schema(self, (SCENARIO_SPEC,), FIXED_DEFAULTS,
                                  live=LIVE_PARAMETERS)['scenario']
            self.scenario = load_scenario(resolve_scenario(name)) if name else None
            defaults = {**FIXED_DEFAULTS, **scenario_defaults(self.scenario)}
            values = declare_schema(self, SIM_SCHEMA[1:], defaults, live=LIVE_PARAMETERS)
        except ParameterException as error:
            # The usual cause: `-p rate_hz:=1000` is an integer to ROS, not a double.
            raise ValueError(f'{error} (write doubles with a decimal point: 1000.0, '
                             '[0.0, 0.0, 0.0])') from error
        settings = Settings(SIM_SCHEMA, {'scenario': name, **values}, check_sim_settings)
        self._runtime_parameters = RuntimeParameters(
            self, SIM_SCHEMA, settings, LIVE_PARAMETERS, apply=self._apply_parameters)
        return settings

    def _apply_parameters(self, old, new, changed, _):
        """Take a run-time change: RuntimeParameters validated it."""
        self.settings = new
        if changed & set(NOISE_PARAMETERS):
            self._noise = MeasurementNoise(new['angle_noise_std_rad'],
                                           new['rate_noise_std_rad_s'], new['seed'])
            self._variances = self._noise.std ** 2 if self._noise.active else None
        if changed & set(DISTURBANCE_PARAMETERS):
            self._disturbance = TorqueDisturbance(new['torque_disturbance_nm'],
                                                  new['torque_noise_std_nm'],
                                                  new['disturbance_seed'])
        if 'state_rate_hz' in changed and not new['lockstep']:
            self._timer.timer_period_ns = round(1e9 / new['state_rate_hz'])

    def _setup_plant(self):
        s = self.settings
        inertia = {name: s[f'plant_{name}'] for name in INERTIA_NAMES
                   if s[f'plant_{name}'] > 0.0}
        overrides = dict(self.scenario.plant_overrides) if self.scenario else {}
        # Explicit (or scenario) inertia wins; other scenario overrides (mass...) stay.
        params = load_quadrotor_params(overrides={**overrides, **inertia} or None)
        self._dt = 1.0 / s['rate_hz']
        changes = [] if s['inertia_change_time_s'] <= 0.0 else [PlantChange(
            s['inertia_change_time_s'], dict(zip(INERTIA_NAMES, s['inertia_change_scale'])))]
        self._schedule = PlantSchedule(params, changes)  # as flmpc_ros.sim.simulation uses it
        self.plant = QuadrotorPlant(params, s['initial_state'], max_substep=self._dt)
        self._noise = MeasurementNoise(s['angle_noise_std_rad'], s['rate_noise_std_rad_s'],
                                       s['seed'])
        self._disturbance = TorqueDisturbance(s['torque_disturbance_nm'],
                                              s['torque_noise_std_nm'], s['disturbance_seed'])
        self._variances = self._noise.std ** 2 if self._noise.active else None
        if s['lockstep']:
            self._steps_per_period = plant_steps_per_control_step(s['rate_hz'],
                                                                  s['control_period_s'])
            self._period_ns = int(round(s['control_period_s'] * NS_PER_S))

    def _setup_interfaces(self):
        lockstep = self.settings['lockstep']
        self._pubs = {topic: self.create_publisher(kind, topic, topics.qos(topic, lockstep))
                      for topic, kind in ((topics.TRUE_STATE_IMU, Imu),
                                          (topics.STATE_ATTITUDE, QuaternionStamped),
                                          (topics.STATE_RATES, Vector3Stamped),
                                          (topics.STATE_IMU, Imu))}
        self._command_sub = self.create_subscription(
            WrenchStamped, topics.TORQUE_COMMAND, self._on_command,
            topics.qos(topics.TORQUE_COMMAND))
        self.create_service(Trigger, topics.SIM_RESET, self._on_reset)
        self._clock_pub = None
        if lockstep:
            self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK,
                                                    topics.qos(topics.CLOCK))
            if self.settings['lockstep_wait_setpoint']:
                self.create_subscription(Vector3Stamped, topics.SETPOINT_EULER,
                                         self._on_setpoint, topics.qos(topics.SETPOINT_EULER))
        # A steady clock: neither mode may depend on ROS time (the node owns /clock).
        period = POLL_PERIOD_S if lockstep else 1.0 / self.settings['state_rate_hz']
        self._timer = self.create_timer(period, self._on_poll if lockstep else self._on_tick,
                                        clock=self._steady)

    def _log_start(self):
        s = self.settings
        mode = (f"lockstep, {s['control_period_s']:g} s per command" if s['lockstep']
                else f"real time, state at {s['state_rate_hz']:g} Hz")
        self.get_logger().info(
            f"plant at {s['rate_hz']:g} Hz ({mode}); scenario {s['scenario'] or 'none'}; "
            f"x0 {s['initial_state'].tolist()}; inertia {self.plant.params.inertia.tolist()}")

    # ----- run control --------------------------------------------------------------------

    def _start_run(self):
        """(Re)start from the initial state at t = 0: at start-up and on reset."""
        self._schedule.reset()
        if self.plant.params != self._schedule.params:  # a payload changed it: back to t = 0
            self.plant = QuadrotorPlant(self._schedule.params, max_substep=self._dt)
        self.plant.reset(self.settings['initial_state'], 0.0)
        self._noise.reset()
        self._disturbance.reset()
        self._torque = np.zeros(3)
        self._last_command_s = None  # real time: monotonic time of the last good command
        self._step_index = 0
        self._phase = 'starting'
        self._deadline = None
        self._outbox = None
        self._last_setpoint_ns = None
        self._restart_wall_time()
        self._held = not self.settings['lockstep'] and \
            self.settings['realtime_wait_subscribers'] > 0
        self._settle_until = None  # real time: when the held start ends, once matched

    def _restart_wall_time(self):
        self._wall_start = time.monotonic()
        self._stamp_base_ns = self.get_clock().now().nanoseconds
        self._steps_done = 0

    def _integrate(self, torque, steps: int) -> bool:
        """Hold ``torque`` (FRD) for ``steps`` plant steps; False if the run was restarted."""
        if steps <= 0:
            return True
        changed = self._schedule.due(self.plant.time)
        if changed is not None:  # a payload: the motion goes on with the new inertia
            state, now = self.plant.state, self.plant.time
            self.plant = QuadrotorPlant(changed, state, max_substep=self._dt)
            self.plant.reset(state, now)
            self.get_logger().info(
                f'plant inertia now {changed.inertia.tolist()} at t = {now:.3f} s')
        if self._disturbance.active:
            for _ in range(steps):
                self.plant.step(torque + self._disturbance.sample(), self._dt)
        else:
            # Same arithmetic as flmpc_ros.sim.simulation uses for an undisturbed period.
            self.plant.step_many(torque, self._dt, steps)
        if not np.all(np.isfinite(self.plant.state)):
            # Only an absurd (finite) torque gets here; restart instead of crashing.
            self.counters['diverged'] += 1
            self.get_logger().error('plant state became non-finite; resetting to x0')
            self._start_run()
            return False
        return True

    def _at_end(self, t: float) -> bool:
        limit = self.settings['max_sim_time_s']
        return limit > 0.0 and t >= limit - 1e-9

    def _finish(self):
        """Wait until the last messages are acknowledged, then let main() return 0."""
        self._phase = 'done'
        self._timer.cancel()
        # Bounded in total: an acknowledgement can wait for a heartbeat period (~3 s).
        deadline = time.monotonic() + ACK_TIMEOUT_S
        for publisher in [*self._pubs.values(), self._clock_pub]:
            if publisher is not None:
                left = max(0.0, deadline - time.monotonic())
                publisher.wait_for_all_acked(Duration(seconds=left))
        self.get_logger().info(
            f'max_sim_time_s reached at t = {self.plant.time:.6g} s; ' + ', '.join(
                f'{name.replace("_", " ")} {count}' for name, count in self.counters.items()))
        if not self.finished.done():
            self.finished.set_result(True)

    def _publish(self, messages):
        for topic, msg in messages:
            self._pubs[topic].publish(msg)

    def _measure(self, stamp) -> list:
        x = self.plant.state
        measured = self._noise.apply(x) if self._noise.active else x
        return state_messages(x, measured, stamp, self._variances)

    def _torque_from(self, msg: WrenchStamped) -> Optional[np.ndarray]:
        """Return the command's torque in body FRD, or None (counted, logged) if unusable."""
        t = msg.wrench.torque
        try:
            return frames.body_flu_to_frd(frames.checked_vector((t.x, t.y, t.z), 'torque'))
        except ValueError as error:
            self.counters['bad_commands'] += 1
            self.get_logger().warn(
                f'ignoring torque command ({error}); holding the last good torque '
                f'({self.counters["bad_commands"]} bad so far)',
                throttle_duration_sec=LOG_THROTTLE_S)
            return None

    # ----- real time ----------------------------------------------------------------------

    def _loop_connected(self) -> bool:
        """Real time: True once the controller and the recorders are matched (or not asked)."""
        if self._held:
            wanted = self.settings['realtime_wait_subscribers']
            if self._settle_until is None:
                if self._pubs[topics.STATE_IMU].get_subscription_count() < wanted or \
                        self._command_sub.get_publisher_count() < 1:
                    return False
                # as in lockstep: the others' discovery and start-up are still under way
                self._settle_until = time.monotonic() + START_SETTLE_S
            if time.monotonic() < self._settle_until:
                return False
            self._held = False
            self.get_logger().info(f'{wanted} state subscriber(s) and a torque publisher '
                                   f'matched {START_SETTLE_S:g} s ago: t = 0 starts now')
        return True

    def _on_tick(self):
        if self._phase == 'done':
            return
        if not self._loop_connected():
            self._restart_wall_time()  # t = 0 is when the loop is connected
            return
        rate = self.settings['rate_hz']
        due = int((time.monotonic() - self._wall_start) * rate) - self._steps_done
        limit = max(1, int(MAX_CATCH_UP_S * rate))
        if due > limit:
            # Behind wall time: drop the excess rather than fall ever further behind.
            dropped = due - limit
            self._wall_start += dropped / rate
            self._stamp_base_ns += int(round(dropped * NS_PER_S / rate))
            self.counters['dropped_steps'] += dropped
            self.get_logger().warn(f'behind real time: dropped {dropped} plant steps',
                                   throttle_duration_sec=LOG_THROTTLE_S)
            due = limit
        self._apply_torque_timeout()
        if not self._integrate(self._torque, due):
            return
        self._steps_done += due
        plant_ns = int(round(self._steps_done * NS_PER_S / rate))
        self._publish(self._measure(stamp_from_ns(self._stamp_base_ns + plant_ns)))
        if self._at_end(self.plant.time):
            self._finish()

    def _apply_torque_timeout(self):
        """Real time: a controller silent for torque_timeout_s no longer drives the plant."""
        timeout = self.settings['torque_timeout_s']
        if not timed_out(self._last_command_s, time.monotonic(), timeout):
            return
        # as an ESC or an autopilot's offboard loss: the motors no longer take that torque
        self._torque = np.zeros(3)
        self._last_command_s = None  # counted once per silence: the next command re-arms it
        self.counters['torque_timeouts'] += 1
        self.get_logger().warn(
            f'no torque command for {timeout:g} s: applying zero torque '
            f'({self.counters["torque_timeouts"]} timeouts so far)',
            throttle_duration_sec=LOG_THROTTLE_S)

    # ----- lockstep -----------------------------------------------------------------------

    def _t_ns(self) -> int:
        return self._step_index * self._period_ns

    def _on_poll(self):
        if self._phase == 'starting':
            if self._ready_to_start():
                # Matched here does not mean matched everywhere yet (the controller and
                # the reference discover each other on their own): let discovery settle.
                self._phase = 'settling'
                self._deadline = self._steady_ns() + int(START_SETTLE_S * NS_PER_S)
        elif self._phase == 'settling':
            if self._steady_ns() > self._deadline:
                self._begin_step()
        elif self._phase == 'setpoint' and self._steady_ns() > self._deadline:
            # Cheap and harmless to repeat: the state is not sent before the setpoint.
            self.counters['clock_resends'] += 1
            self.get_logger().info(
                f'waiting for a setpoint stamped t = {self._t_ns() / NS_PER_S:.3f} s '
                '(a reference node on sim time?)', throttle_duration_sec=LOG_THROTTLE_S)
            self._send_clock(SETPOINT_RESEND_S)
        elif self._phase == 'command' and self._steady_ns() > self._deadline:
            self.counters['resends'] += 1
            self.get_logger().warn(
                f'no torque command for t = {self._t_ns() / NS_PER_S:.3f} s within '
                f"{self.settings['lockstep_timeout_s']:g} s; re-sending the state",
                throttle_duration_sec=LOG_THROTTLE_S)
            self._begin_step(resend=True)

    def _steady_ns(self) -> int:
        return self._steady.now().nanoseconds

    def _ready_to_start(self) -> bool:
        """Return True once a controller is matched both ways (and the wanted recorders)."""
        def subscribed(topic):
            return self._pubs[topic].get_subscription_count() >= 1

        state_read = subscribed(topics.STATE_IMU) or (
            subscribed(topics.STATE_ATTITUDE) and subscribed(topics.STATE_RATES))
        recorders = self._pubs[topics.TRUE_STATE_IMU].get_subscription_count()
        return (state_read and self._command_sub.get_publisher_count() >= 1
                and recorders >= self.settings['lockstep_wait_subscribers'])

    def _send_clock(self, wait_s: float):
        self._deadline = self._steady_ns() + int(wait_s * NS_PER_S)
        self._clock_pub.publish(ClockMsg(clock=stamp_from_ns(self._t_ns())))

    def _begin_step(self, resend: bool = False):
        """Publish /clock for the current t, then the state (now, or once the setpoint came)."""
        if not resend:
            self._measure_step()
        self._send_clock(SETPOINT_RESEND_S)
        self._after_clock()

    def _measure_step(self):
        # Drawn once per step, so a re-send repeats the very same measurement.
        self._outbox = self._measure(stamp_from_ns(self._t_ns()))

    def _after_clock(self):
        if self.settings['lockstep_wait_setpoint'] and self._last_setpoint_ns != self._t_ns():
            self._phase = 'setpoint'
        else:
            self._send_state()

    def _send_state(self, after_setpoint: bool = False):
        if after_setpoint and self.settings['lockstep_setpoint_settle_s'] > 0.0:
            # Delivery to different readers is not ordered: the controller may get the
            # setpoint a little after this node did. Nothing else is pending here.
            time.sleep(self.settings['lockstep_setpoint_settle_s'])
        self._phase = 'command'
        self._deadline = self._steady_ns() + int(self.settings['lockstep_timeout_s'] * NS_PER_S)
        self._publish(self._outbox)
        if self._at_end(self._t_ns() / NS_PER_S):
            self._finish()

    def _on_setpoint(self, msg: Vector3Stamped):
        self._last_setpoint_ns = stamp_ns(msg.header.stamp)
        if self._phase == 'setpoint' and self._last_setpoint_ns == self._t_ns():
            self._send_state(after_setpoint=True)

    def _on_command(self, msg: WrenchStamped):
        torque = self._torque_from(msg)
        if not self.settings['lockstep']:
            if torque is not None:
                self._torque = torque
                self._last_command_s = time.monotonic()
            return
        if self._phase != 'command' or stamp_ns(msg.header.stamp) != self._t_ns():
            self.counters['stale_commands'] += 1
            return
        if torque is not None:
            self._torque = torque
        # A bad command still answers its step (with the last good torque), so a
        # misbehaving controller cannot stall the simulation.
        self._step_index += 1
        # /clock goes out before the integration, so the reference and the controller do
        # their clock work meanwhile and are idle when the setpoint and the state come.
        self._send_clock(SETPOINT_RESEND_S)
        if not self._integrate(self._torque, self._steps_per_period):
            return   # restarted: the poll timer begins again at t = 0
        self._measure_step()
        self._after_clock()

    # ----- reset --------------------------------------------------------------------------

    def _on_reset(self, request, response):
        if self._phase == 'done':
            response.success = False
            response.message = 'max_sim_time_s reached; the simulation has ended'
            return response
        self._start_run()
        response.success = True
        response.message = f"plant reset to t = 0, x0 = {self.settings['initial_state'].tolist()}"
        self.get_logger().info(response.message)
        return response


def _help_parameters():
    """SIM_SCHEMA's rows with the shipped defaults (a scenario's where the file has none)."""
    defaults = {**scenario_defaults(None), **FIXED_DEFAULTS}
    return [(spec, defaults.get(spec.name, '')) for spec in SIM_SCHEMA]


NODE_HELP = NodeHelp(description=__doc__.strip(), example='--ros-args -p scenario:=case2',
                     parameters=_help_parameters)


def main(args=None) -> int:
    """Run sim_node; return the exit code (0 also when max_sim_time_s is reached)."""
    return run_node_main(SimNode, 'sim_node', args, NODE_HELP, spin=_spin_until_finished)


def _spin_until_finished(node):
    # Not rclpy.spin_until_future_complete: in rclpy 7.1 every pass of it adds a
    # done-callback to the future, which in real time never completes, so memory grows
    # (docs/history.md#2026-12-1314-the-soak). spin_node's loop of spin_once keeps no
    # state between passes.
    spin_node(node, until=node.finished.done)


if __name__ == '__main__':
    sys.exit(main())
