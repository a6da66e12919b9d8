"""
The vehicle as SET_ATTITUDE_TARGET sees it: an autopilot's attitude and rate loops.

Through MAVLink the controller does not drive the airframe's torque: it sends body-rate
(and attitude) targets, and the autopilot's own loops turn them into torque. This module
models that plant, in the core frame (NED/FRD, Z-Y-X Euler angles, rates p, q, r):

- ``AutopilotVehicle``: the attitude kinematics Phi_dot = W(Phi) omega under one of
  three rate loops (``RATE_LOOPS``):

  - ``ideal``: omega follows the rate setpoint at once;
  - ``first_order``: omega_dot = (omega_sp - omega) / tau per axis (exact exponential);
  - ``px4_pid``: the full torque plant (``QuadrotorPlant``) under the PX4 rate PID
    (``RatePID``, the cascaded controller's inner loop and gains), torque clipped;
  - ``px4_like``: the torque plant under ``PX4RateLoop``: PX4's rate PID with its default
    gains, filtered gyro and D term, the yaw-torque low-pass, motors (``motor_tau_s``) and
    a yaw authority of 0.3; ``yaw_time_s`` sets the yaw loop's 63 % time (None: PX4's
    defaults, about 0.3 s).

  An attitude target runs the PX4 attitude P law (``attitude_rate_setpoint``, the
  cascaded controller's outer loop) at ``attitude_rate_hz``; body rates sent beside
  it are added as a feed-forward. Every rate setpoint is clipped to ``rate_max``.
- ``DelayLine``: a one-way link with latency, uniform +-jitter, loss and a fixed seed.
- ``run_autopilot_loop``: a controller, two delay lines and a vehicle in one process
  (the in-process matrix of issue 14; ``flmpc-bench autopilot`` and the tests use it).

No ROS imports: the MAVLink test peer runs the same vehicle behind a socket.
"""

from collections import deque
from dataclasses import dataclass
import functools
import heapq
import math
import time

from flmpc_ros.core.config import load_controller_settings
from flmpc_ros.core.controllers.autopilot import lag_kinematics_step
from flmpc_ros.core.controllers.cascaded import attitude_rate_setpoint, RatePID
from flmpc_ros.core.model import (
    euler_to_rotation, gyroscopic_coupling, QuadrotorParams, QuadrotorPlant)
from flmpc_ros.core.rate_loop import STEP_LEVEL, time_to_level
import numpy as np
from scipy.linalg import expm

RATE_LOOPS = ('ideal', 'first_order', 'px4_pid', 'px4_like')
MAX_SUBSTEP_S = 1e-3          # the vehicle integrates at 1 kHz or finer
ATTITUDE_RATE_HZ = 250.0      # PX4 runs mc_att_control at the attitude estimate's rate


# ----- a PX4-like rate loop ----------------------------------------------------------------
# Written from PX4's parameter reference (mc_rate_control, sensors; docs/autopilot_controller.md
# lists the parameters and the defaults used): the gyro low-passed (IMU_GYRO_CUTOFF, second
# order), the D term on a low-passed derivative of the filtered gyro (IMU_DGYRO_CUTOFF), a
# PID with feed-forward, gain K, a clamped integrator that stops at saturation, normalized
# torque in [-1, 1], the yaw torque low-passed (MC_YAW_TQ_CUTOFF), then motors (a first-order
# lag) and the airframe's torque authority, yaw a fraction of roll/pitch.

PX4_RATE_P = (0.15, 0.15, 0.2)        # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
PX4_RATE_I = (0.2, 0.2, 0.1)          # MC_*RATE_I
PX4_RATE_D = (0.003, 0.003, 0.0)      # MC_*RATE_D
PX4_RATE_FF = (0.0, 0.0, 0.0)         # MC_*RATE_FF
PX4_RATE_K = (1.0, 1.0, 1.0)          # MC_*RATE_K
PX4_INTEGRATOR_LIMIT = (0.3, 0.3, 0.3)  # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
PX4_GYRO_CUTOFF_HZ = 40.0             # IMU_GYRO_CUTOFF
PX4_DGYRO_CUTOFF_HZ = 20.0            # IMU_DGYRO_CUTOFF
PX4_YAW_TORQUE_CUTOFF_HZ = 2.0        # MC_YAW_TQ_CUTOFF
MOTOR_TAU_S = 0.03                    # motors and ESCs, a first-order lag
YAW_AUTHORITY = 0.3                   # yaw torque (rotor drag) per unit of roll/pitch torque
STEP_RESPONSE_LEVEL = STEP_LEVEL   # the 63 % of a step that names a loop's time


def second_order_lowpass(cutoff_hz: float, h: float):
    """Return (Ad, Bd) of a Butterworth low-pass (state y, y'), exact ZOH over h."""
    wn = 2.0 * math.pi * cutoff_hz
    a = np.array([[0.0, 1.0], [-wn * wn, -math.sqrt(2.0) * wn]])
    b = np.array([0.0, wn * wn])
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[:2, 2] = a * h, b * h
    phi = expm(augmented)
    return phi[:2, :2], phi[:2, 2]


class PX4RateLoop:
    """
    A PX4-like multicopter rate loop for three axes; ``update`` returns the airframe torque.

    ``yaw_gain_scale`` speeds the yaw loop up (> 1) or slows it (< 1) in time: yaw P times
    s, I times s^2, the yaw-torque cutoff times s (``yaw_scale_for_time`` finds the s of a
    wanted 63 % time). ``torque_max``: N*m of a normalized torque of 1 on roll/pitch.
    """

    def __init__(self, torque_max=(1.0, 1.0, 1.0), motor_tau_s=MOTOR_TAU_S,
                 yaw_authority=YAW_AUTHORITY, yaw_gain_scale=1.0, h=1e-3):
        for name, value in (('motor_tau_s', motor_tau_s), ('yaw_authority', yaw_authority),
                            ('yaw_gain_scale', yaw_gain_scale), ('h', h)):
            zero_allowed = name == 'motor_tau_s'
            if not (math.isfinite(value) and (value > 0.0 or (zero_allowed and value == 0.0))):
                raise ValueError(f'{name} must be a finite number > 0 (motor_tau_s: >= 0), '
                                 f'got {value!r}')
        scale = float(yaw_gain_scale)
        self.p = np.array(PX4_RATE_P) * (1.0, 1.0, scale)
        self.i = np.array(PX4_RATE_I) * (1.0, 1.0, scale * scale)
        self.d, self.ff, self.k = np.array(PX4_RATE_D), np.array(PX4_RATE_FF), np.array(PX4_RATE_K)
        self.integrator_limit = np.array(PX4_INTEGRATOR_LIMIT)
        self.authority = np.abs(np.asarray(torque_max, dtype=float)) * (1.0, 1.0, yaw_authority)
        self.motor_tau_s, self.h = float(motor_tau_s), float(h)
        self.yaw_cutoff_hz = PX4_YAW_TORQUE_CUTOFF_HZ * scale
        self._discretized = {}
        self.reset()

    def _discretization(self, h):
        """Return the filters' and lags' per-period maps for a period h (kept per h)."""
        if h not in self._discretized:
            self._discretized[h] = (
                second_order_lowpass(PX4_GYRO_CUTOFF_HZ, h),
                second_order_lowpass(PX4_DGYRO_CUTOFF_HZ, h),
                math.exp(-2.0 * math.pi * self.yaw_cutoff_hz * h),
                math.exp(-h / self.motor_tau_s) if self.motor_tau_s else 0.0)
        return self._discretized[h]

    def reset(self, rates=None):
        """Start at rest on ``rates`` (filters settled there, integrator and torque zero)."""
        rates = np.zeros(3) if rates is None else np.asarray(rates, dtype=float)
        self.gyro_state = np.vstack((rates, np.zeros(3)))    # (y, y') per axis, columns
        self.dgyro_state = np.zeros((2, 3))
        self.integrator = np.zeros(3)
        self.yaw_filtered = 0.0
        self.motor = np.zeros(3)     # normalized torque the motors give now
        self._prev_gyro = rates.copy()

    def update(self, rate_sp, rates, h=None) -> np.ndarray:
        """Run one period h (default: the loop's) towards ``rate_sp``; return the torque (N*m)."""
        h = self.h if h is None else h
        (gyro_ad, gyro_bd), (dgyro_ad, dgyro_bd), yaw_decay, motor_decay = self._discretization(h)
        self.gyro_state = gyro_ad @ self.gyro_state + np.outer(gyro_bd, rates)
        gyro = self.gyro_state[0]
        derivative = (gyro - self._prev_gyro) / h
        self._prev_gyro = gyro.copy()
        ad, bd = dgyro_ad, dgyro_bd
        self.dgyro_state = ad @ self.dgyro_state + np.outer(bd, derivative)
        error = rate_sp - gyro
        output = self.k * (self.p * error + self.integrator - self.d * self.dgyro_state[0]) \
            + self.ff * rate_sp
        torque = np.clip(output, -1.0, 1.0)
        # anti-windup: the integrator stops where the output saturates in the error's way
        pushing = ((torque >= 1.0) & (error > 0.0)) | ((torque <= -1.0) & (error < 0.0))
        self.integrator = np.where(pushing, self.integrator,
                                   self.integrator + self.i * error * h)
        self.integrator = np.clip(self.integrator, -self.integrator_limit, self.integrator_limit)
        self.yaw_filtered = yaw_decay * self.yaw_filtered + (1.0 - yaw_decay) * torque[2]
        torque[2] = self.yaw_filtered
        self.motor = motor_decay * self.motor + (1.0 - motor_decay) * torque
        return self.motor * self.authority


def rate_step_response(loop: PX4RateLoop, inertia, axis: int, duration_s: float, step=0.5,
                       stop_at=math.inf):
    """
    Return (t, rate / step) of one axis's rate step through ``loop`` on a rigid body.

    The other axes stay at rest; the run ends early once the response reaches ``stop_at``.
    """
    loop.reset()
    count = int(round(duration_s / loop.h))
    rate, out = np.zeros(3), [0.0]
    setpoint = np.zeros(3)
    setpoint[axis] = step
    for _ in range(count):
        torque = loop.update(setpoint, rate)
        rate[axis] += loop.h * torque[axis] / inertia[axis]
        out.append(rate[axis] / step)
        if out[-1] >= stop_at:
            break
    return np.arange(len(out)) * loop.h, np.array(out)


def px4_like_time_to_63(quad, settings, motor_tau_s=MOTOR_TAU_S, yaw_time_s=None,
                        step=0.5) -> np.ndarray:
    """
    Return per axis the 63 % time of the px4_like vehicle's rate loop (s).

    The open-loop truth an identification is held to: a ``step`` rad/s rate step on each
    axis of a fresh vehicle's loop, the other axes at rest.
    """
    vehicle = AutopilotVehicle('px4_like', quad=quad, settings=settings,
                               motor_tau_s=motor_tau_s, yaw_time_s=yaw_time_s)
    duration = 4.0 * max(yaw_time_s or 0.3, 0.1) + 0.5
    return np.array([time_to_level(*rate_step_response(vehicle._pid, quad.inertia, axis,
                                                       duration, step))
                     for axis in range(3)])


@functools.lru_cache(maxsize=64)
def yaw_scale_for_time(yaw_time_s: float, inertia_z: float, torque_max_z: float,
                       motor_tau_s: float = MOTOR_TAU_S, yaw_authority: float = YAW_AUTHORITY):
    """Return the yaw_gain_scale whose yaw rate step reaches 63 % at ``yaw_time_s``."""
    if not (math.isfinite(yaw_time_s) and yaw_time_s > 0.0):
        raise ValueError(f'yaw_time_s must be a finite number > 0 s, got {yaw_time_s!r}')
    inertia = (1.0, 1.0, inertia_z)

    def t63(log_scale):
        loop = PX4RateLoop((1.0, 1.0, torque_max_z), motor_tau_s, yaw_authority,
                           math.exp(log_scale))
        response = rate_step_response(loop, inertia, 2, 4.0 * yaw_time_s + 0.2,
                                      stop_at=STEP_RESPONSE_LEVEL)
        return time_to_level(*response)

    low, high = math.log(0.05), math.log(100.0)    # t63 falls as the scale grows
    for _ in range(18):
        middle = 0.5 * (low + high)
        if t63(middle) > yaw_time_s:
            low = middle
        else:
            high = middle
    return math.exp(0.5 * (low + high))


class AutopilotVehicle:
    """
    The vehicle as SET_ATTITUDE_TARGET sees it: an autopilot's attitude/rate loops on the airframe.

    ``command`` takes a target (body rates, attitude or both), ``step(dt)`` integrates,
    ``state`` is (phi, theta, psi, p, q, r) in the core frame, ``torque`` what it took.
    """

    def __init__(self, rate_loop='first_order', tau_s=0.03, quad=None, x0=None, rate_max=1.5,
                 settings=None, attitude_rate_hz=ATTITUDE_RATE_HZ, motor_tau_s=MOTOR_TAU_S,
                 yaw_time_s=None):
        if rate_loop not in RATE_LOOPS:
            raise ValueError(f'rate_loop must be one of {RATE_LOOPS}, got {rate_loop!r}')
        if rate_loop == 'first_order' and not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f'tau_s must be a finite number > 0 s, got {tau_s!r}')
        rate_max = np.broadcast_to(np.asarray(rate_max, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(rate_max)) and np.all(rate_max > 0.0)):
            raise ValueError(f'rate_max must be finite and > 0 rad/s, got {rate_max!r}')
        if not (math.isfinite(attitude_rate_hz) and attitude_rate_hz > 0.0):
            raise ValueError(f'attitude_rate_hz must be > 0, got {attitude_rate_hz!r}')
        self.rate_loop, self.rate_max = rate_loop, rate_max
        self.tau_s = float(tau_s) if rate_loop == 'first_order' else 0.0
        self.quad = quad if quad is not None else QuadrotorParams()
        self.settings = settings if settings is not None else load_controller_settings()
        self.attitude_p = self.settings['cascaded.attitude_p']
        self.attitude_period_s = 1.0 / attitude_rate_hz
        self._pid = RatePID(self.settings)
        self.motor_tau_s, self.yaw_time_s = motor_tau_s, yaw_time_s
        if rate_loop == 'px4_like':
            scale = 1.0 if yaw_time_s is None else yaw_scale_for_time(
                float(yaw_time_s), float(self.quad.inertia[2]),
                float(self.settings['torque_max'][2]), float(motor_tau_s))
            self._pid = PX4RateLoop(self.settings['torque_max'], motor_tau_s,
                                    yaw_gain_scale=scale)
        self._plant = QuadrotorPlant(self.quad, x0, max_substep=MAX_SUBSTEP_S)
        self._x = self._plant.state
        self._time = 0.0
        self._rates_cmd = None       # the body rates of the last command (None: not given)
        self._attitude_cmd = None    # the attitude of the last command (None: not given)
        # before any command the rate loop holds the rates it has (px4_pid: it levels them)
        torque_loop = rate_loop in ('px4_pid', 'px4_like')
        self._rate_sp = np.zeros(3) if torque_loop else self._x[3:6].copy()
        if rate_loop == 'px4_like':
            self._pid.reset(self._x[3:6])
        self._attitude_due_s = 0.0
        self._torque, self._rate_dot = np.zeros(3), np.zeros(3)
        self.commands = 0

    # ----- inputs -------------------------------------------------------------------------

    def command(self, rates_frd=None, attitude_euler=None):
        """
        Take a SET_ATTITUDE_TARGET: body rates (FRD, rad/s), attitude (Z-Y-X, rad), or both.

        None leaves that field ignored. Rates only: the rate setpoint. An attitude: the
        autopilot's attitude P law, with the rates (if given) as a feed-forward.
        """
        rates = None if rates_frd is None else self._finite(rates_frd, 'rates_frd')
        attitude = None
        if attitude_euler is not None:
            attitude = self._finite(attitude_euler, 'attitude_euler')
        if rates is None and attitude is None:
            raise ValueError('a command needs body rates, an attitude or both')
        self._rates_cmd, self._attitude_cmd = rates, attitude
        self.commands += 1
        self._attitude_due_s = self._time  # a new attitude target: evaluate the law now
        self._update_rate_setpoint()

    @staticmethod
    def _finite(values, what):
        array = np.asarray(values, dtype=float).reshape(-1)
        if array.shape != (3,) or not np.all(np.isfinite(array)):
            raise ValueError(f'{what} must be 3 finite numbers, got {values!r}')
        return array

    def _update_rate_setpoint(self):
        if self._attitude_cmd is None:
            setpoint = self._rates_cmd
        else:
            setpoint = attitude_rate_setpoint(euler_to_rotation(self._x[0:3]),
                                              euler_to_rotation(self._attitude_cmd),
                                              self.attitude_p)
            if self._rates_cmd is not None:
                setpoint = setpoint + self._rates_cmd
            self._attitude_due_s += self.attitude_period_s
        self._rate_sp = np.clip(setpoint, -self.rate_max, self.rate_max)
        if self.rate_loop == 'ideal':  # omega follows at once
            self._x[3:6] = self._rate_sp

    # ----- integration --------------------------------------------------------------------

    def step(self, dt: float) -> None:
        """Advance the vehicle by dt seconds (substeps of at most 1 ms)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'dt must be > 0 s, got {dt!r}')
        substeps = max(1, int(math.ceil(dt / MAX_SUBSTEP_S - 1e-9)))
        h = dt / substeps
        for _ in range(substeps):
            if self._attitude_cmd is not None and self._time >= self._attitude_due_s - 1e-12:
                self._update_rate_setpoint()
            self._substep(h)
            self._time += h

    def _substep(self, h):
        if self.rate_loop in ('px4_pid', 'px4_like'):
            self._torque = self._pid.update(self._rate_sp, self._x[3:6], h)
            self._plant.reset(self._x, self._time)
            self._x = self._plant.step(self._torque, h)
            return
        # ideal (tau 0) and first order: the lag's exact rates, Phi by RK4 on them
        start_rates = self._x[3:6]
        self._x = np.array(lag_kinematics_step(self._x, self._rate_sp, self.tau_s, h))
        self._rate_dot = (self._x[3:6] - start_rates) / h

    # ----- outputs ------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """Return (phi, theta, psi, p, q, r) in the core frame (a copy)."""
        return self._x.copy()

    @property
    def time(self) -> float:
        return self._time

    @property
    def torque(self) -> np.ndarray:
        """Return the PID loops' last torque, or I omega_dot + omega x I omega (the lags)."""
        if self.rate_loop in ('px4_pid', 'px4_like'):
            return self._torque.copy()
        inertia = self.quad.inertia
        return inertia * (self._rate_dot - gyroscopic_coupling(self._x[3:6], inertia))

    @property
    def rate_setpoint(self) -> np.ndarray:
        """Return the rate setpoint the rate loop tracks (after the attitude law, clipped)."""
        return self._rate_sp.copy()


class DelayLine:
    """
    A one-way link: each message arrives latency +- jitter (uniform) later, or is lost.

    ``ordered`` (the default) keeps the sending order, as TCP and a serial line do: a
    message never overtakes the one before it. Seeded: the same sends give the same
    arrivals. Times are in seconds on any clock the caller uses for both ``send`` and
    ``receive``.
    """

    def __init__(self, latency_s=0.0, jitter_s=0.0, loss=0.0, seed=0, ordered=True):
        for name, value in (('latency_s', latency_s), ('jitter_s', jitter_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be a finite number >= 0 s, got {value!r}')
        if not (math.isfinite(loss) and 0.0 <= loss < 1.0):
            raise ValueError(f'loss must be in [0, 1), got {loss!r}')
        self.latency_s, self.jitter_s, self.loss = float(latency_s), float(jitter_s), loss
        self.ordered = ordered
        self._random = np.random.default_rng(seed)
        self._queue = []      # heap of (arrival_s, sequence, send_s, payload)
        self._sequence = 0
        self._last_arrival_s = -math.inf
        self.sent = self.lost = 0

    def send(self, time_s: float, payload) -> bool:
        """Put a message on the link at time_s; False if it is lost."""
        self.sent += 1
        jitter = self._random.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0
        if self.loss > 0.0 and self._random.random() < self.loss:
            self.lost += 1
            return False
        arrival = time_s + max(0.0, self.latency_s + jitter)
        if self.ordered:
            arrival = max(arrival, self._last_arrival_s)
            self._last_arrival_s = arrival
        heapq.heappush(self._queue, (arrival, self._sequence, time_s, payload))
        self._sequence += 1
        return True

    def receive(self, time_s: float) -> list:
        """Return the (send_s, payload) pairs that arrived by time_s, in arrival order."""
        arrived = []
        while self._queue and self._queue[0][0] <= time_s + 1e-12:
            _, _, send_s, payload = heapq.heappop(self._queue)
            arrived.append((send_s, payload))
        return arrived


@dataclass
class LoopResult:
    """One in-process run: the true vehicle state at 1 kHz, and what the controller did."""

    t: np.ndarray              # (N,) s
    state: np.ndarray          # (N, 6) the true vehicle state
    reference: np.ndarray      # (3,) the attitude setpoint, rad
    rate_command: np.ndarray   # (K, 3) the body rates sent, rad/s
    cpu_per_step_s: float      # process time per controller step
    steps: int                 # controller steps that produced a command
    fallbacks: int             # steps whose StepInfo said fallback_used


def run_autopilot_loop(controller, vehicle, reference, duration_s, ts=0.01, telemetry_hz=50.0,
                       downlink=None, uplink=None, link_delay_s=None, send_attitude=False,
                       vehicle_dt=MAX_SUBSTEP_S) -> LoopResult:
    """
    Fly ``vehicle`` with ``controller`` through two delay lines, all in this process.

    Every 1/telemetry_hz the vehicle's state goes down ``downlink`` with its stamp;
    every ts the controller steps on the newest state that has arrived (nothing is sent
    before the first), and its ``predicted_rates`` (with ``predicted_attitude`` when
    ``send_attitude``) go up ``uplink``; the vehicle takes each command when it arrives.
    A controller with ``set_timing`` is told the state's age and ``link_delay_s`` (the
    uplink's mean latency if None: what a bridge measures) before each step.
    """
    downlink = downlink if downlink is not None else DelayLine()
    uplink = uplink if uplink is not None else DelayLine()
    link_delay_s = uplink.latency_s if link_delay_s is None else link_delay_s
    reference = np.asarray(reference, dtype=float)
    ticks = int(round(duration_s / vehicle_dt))
    per_control = max(1, int(round(ts / vehicle_dt)))
    per_telemetry = max(1, int(round(1.0 / (telemetry_hz * vehicle_dt))))
    timed = hasattr(controller, 'set_timing')
    controller.reset()
    states = np.empty((ticks + 1, 6))
    states[0] = vehicle.state
    newest, commands, fallbacks, cpu = None, [], 0, 0.0
    pending = deque()
    for tick in range(ticks):
        now = tick * vehicle_dt
        if tick % per_telemetry == 0:
            downlink.send(now, (now, vehicle.state))
        pending.extend(payload for _, payload in downlink.receive(now))
        while pending:
            stamp, state = pending.popleft()
            if newest is None or stamp > newest[0]:
                newest = (stamp, state)
        if tick % per_control == 0 and newest is not None:
            start = time.process_time()
            if timed:
                controller.set_timing(now - newest[0], link_delay_s, now_s=now)
            _, info = controller.step(newest[1], reference)
            cpu += time.process_time() - start
            fallbacks += bool(info.fallback_used)
            rates = np.array(info.predicted_rates, dtype=float)
            attitude = np.array(info.predicted_attitude, dtype=float) if send_attitude else None
            commands.append(rates)
            uplink.send(now, (rates, attitude))
        for _, (rates, attitude) in uplink.receive(now):
            vehicle.command(rates_frd=rates, attitude_euler=attitude)
        vehicle.step(vehicle_dt)
        states[tick + 1] = vehicle.state
    steps = len(commands)
    return LoopResult(
        t=np.arange(ticks + 1) * vehicle_dt, state=states, reference=reference,
        rate_command=np.array(commands).reshape(-1, 3), cpu_per_step_s=cpu / max(steps, 1),
        steps=steps, fallbacks=fallbacks)
