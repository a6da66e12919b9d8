"""
A MAVLink autopilot for the tests and the SITL bench: PX4 or ArduPilot, on 127.0.0.1 only.

It flies an ``AutopilotVehicle`` (``flmpc_ros.sim.autopilot``: the rate loop 'ideal',
'first_order' with time constant tau, 'px4_pid', the torque plant under a PX4-style
rate PID, or 'px4_like', PX4's rate loop with its filters, motors and yaw authority, the
yaw loop's 63 % time settable), integrated at ``physics_hz`` (1 kHz) in fixed steps kept
in step with the wall clock, from the commands as they arrive after the link delay. Import it
(``AutopilotPeer``, a context manager running in a thread) or run it as a process::

    python test/integration/support/autopilot_peer.py --help

The link, in both directions (``flmpc_ros.sim.autopilot.DelayLine``, ordered):

- one-way latency with uniform jitter; a message is never delivered before the one
  sent ahead of it (loopback UDP and TCP both keep the order);
- packet loss: over UDP a lost message is gone; over TCP it comes again after Linux's
  minimum retransmission timeout (200 ms), holding up what follows;
- UDP: the peer is ``udpout`` to the bridge's ``udpin`` port (PX4 SITL's offboard
  link); TCP: the peer listens and the bridge connects (ArduPilot SITL's serial 0),
  with TCP_NODELAY on the accepted socket, as both autopilots set it.

What it does as the autopilot it plays (PX4: mavlink_receiver.cpp and Commander;
ArduPilot Copter: GCS_Mavlink.cpp and mode_guided.cpp):

- HEARTBEAT at 1 Hz: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 / ARDUPILOTMEGA, armed
  (MAV_MODE_FLAG_SAFETY_ARMED) unless ``pilot(armed=False)`` disarmed it, base mode and
  custom mode of the current flight mode (PX4: main mode << 16 |
  sub mode << 24; ArduPilot: the mode number);
- ATTITUDE_QUATERNION, ATTITUDE and HIGHRES_IMU at the telemetry rate, ATTITUDE_TARGET
  (the setpoint it is flying) when asked; MAV_CMD_SET_MESSAGE_INTERVAL answered with
  COMMAND_ACK and honoured (interval -1: off, 0: the default rate),
  MAV_CMD_GET_MESSAGE_INTERVAL with MESSAGE_INTERVAL;
- TIMESYNC: a request (tc1 = 0) is answered with tc1 = its own clock in ns and the
  request's ts1, as both autopilots do; PX4 also sends its own requests (1 Hz here);
- MAV_CMD_DO_SET_MODE (param2: PX4 main mode / ArduPilot mode number) answered by
  COMMAND_ACK; with ``engage='auto'`` an operator asks for the offboard mode whenever
  the autopilot is not in it (as MAVROS' offboard examples keep doing);
  ``pilot(mode=..., armed=...)`` is the RC pilot: a mode switch or a disarm, announced
  by a HEARTBEAT at once.

SET_ATTITUDE_TARGET, PX4:

- taken (and counted as offboard proof of life) if aimed at this system (or 0) and the
  attitude is not ignored, or neither roll nor pitch rate is ignored;
- attitude not ignored: the attitude is tracked; of the rates only body_yaw_rate is
  used, as the yaw feed-forward (yaw_sp_move_rate), unless yaw rate is ignored;
  attitude ignored: the body rates are the rate setpoint (an ignored yaw rate is 0);
- flown only in OFFBOARD. OFFBOARD is granted once the stream has run for
  ``OFFBOARD_ENGAGE_S`` at > 2 Hz (MAV_RESULT_TEMPORARILY_REJECTED before); with no
  proof of life for COM_OF_LOSS_T (``offboard_loss_s``) it falls back to Position
  mode (COM_OBL_RC_ACT 0), which holds the vehicle level at its yaw.

SET_ATTITUDE_TARGET, ArduPilot Copter:

- flown only in GUIDED or GUIDED_NOGPS; rejected (the mode re-initialises: level, hold
  yaw) when THROTTLE_IGNORE is set, when the quaternion is not of unit length
  (within 1e-3) or when the rate-ignore bits are neither all set nor all clear;
- attitude ignored: the body rates are the rate setpoint; otherwise the attitude is
  tracked with the three body rates as feed-forward (zero when ignored);
- no update for GUID_TIMEOUT (``guided_timeout_s``, 3 s): level, hold the target yaw,
  zero rates, staying in the mode.
"""

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

os.environ['MAVLINK20'] = '1'
if __name__ == '__main__':  # its own process: spare loading pymavlink's default dialect
    os.environ['MAVLINK_DIALECT'] = 'common'

from flmpc_ros.core.model import euler_to_rotation, rotation_to_euler  # noqa: E402
from flmpc_ros.ros import frames  # noqa: E402
from flmpc_ros.sim.autopilot import AutopilotVehicle, DelayLine, RATE_LOOPS  # noqa: E402
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

try:
    from support.mavlink_peer import _TcpTransport, _UdpTransport, _Writer, LOCALHOST
except ImportError:  # run as a script: test/integration/support is sys.path[0]
    from mavlink_peer import _TcpTransport, _UdpTransport, _Writer, LOCALHOST

AUTOPILOTS = ('px4', 'ardupilot')
AUTOPILOT_IDS = {'px4': mavlink.MAV_AUTOPILOT_PX4,
                 'ardupilot': mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}
# PX4 custom_mode: main mode << 16 | sub mode << 24 (px4_custom_mode.h)
PX4_MODES = {'MANUAL': 1 << 16, 'ALTCTL': 2 << 16, 'POSCTL': 3 << 16, 'OFFBOARD': 6 << 16,
             'STABILIZED': 7 << 16}
ARDUPILOT_MODES = {'STABILIZE': 0, 'GUIDED': 4, 'GUIDED_NOGPS': 20}
OFFBOARD = {'px4': ('OFFBOARD',), 'ardupilot': ('GUIDED', 'GUIDED_NOGPS')}
START_MODE = {'px4': 'POSCTL', 'ardupilot': 'STABILIZE'}
PX4_FAILSAFE_MODE = 'POSCTL'    # COM_OBL_RC_ACT 0: Position mode
PX4_COM_OF_LOSS_T_S = 1.0       # PX4's default offboard-loss timeout
ARDUPILOT_GUID_TIMEOUT_S = 3.0  # ArduPilot's default GUID_TIMEOUT
OFFBOARD_ENGAGE_S = 1.0         # the stream must have run this long before OFFBOARD is granted
OFFBOARD_MIN_RATE_HZ = 2.0      # ... with no gap longer than 1 / this
QUATERNION_UNIT_TOLERANCE = 1e-3  # ArduPilot's Quaternion::is_unit_length
TCP_MIN_RTO_S = 0.2             # Linux TCP_RTO_MIN: a lost segment comes again after this
GRAVITY = 9.80665
TELEMETRY = ('ATTITUDE_QUATERNION', 'ATTITUDE', 'HIGHRES_IMU')
MESSAGE_IDS = {'HEARTBEAT': 0, 'ATTITUDE': 30, 'ATTITUDE_QUATERNION': 31,
               'ATTITUDE_TARGET': 83, 'HIGHRES_IMU': 105}
HIGHRES_IMU_FIELDS = 0x1FFF     # acc, gyro, mag, pressures, altitude, temperature updated
RATE_IGNORE_BITS = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
MODE_REQUEST_PERIOD_S = 0.2     # how often the 'auto' operator asks for the offboard mode
TIMESYNC_REQUEST_PERIOD_S = 1.0
MAX_WAIT_S = 0.001              # the loop wakes at least this often (1 kHz physics)


class LinkDirection:
    """One direction of the link: a DelayLine; over TCP a lost message is retransmitted."""

    def __init__(self, latency_s: float, jitter_s: float, loss: float, tcp: bool, seed: int):
        self.line = DelayLine(latency_s, jitter_s, loss, seed=seed, ordered=True)
        self.tcp = tcp
        self.retransmitted = 0

    def push(self, item, now: float) -> bool:
        """Put ``item`` on the link at ``now``; False if it is lost for good (UDP)."""
        resend_at = now
        while not self.line.send(resend_at, item):
            if not self.tcp:
                return False
            self.retransmitted += 1
            resend_at += TCP_MIN_RTO_S  # the order is kept: what follows waits for it
        return True

    def due(self, now: float) -> list:
        return [payload for _, payload in self.line.receive(now)]

    def counts(self) -> dict:
        lost = 0 if self.tcp else self.line.lost
        return {'sent': self.line.sent - self.retransmitted, 'lost': lost,
                'retransmitted': self.retransmitted}


def mavlink_to_core_euler(q_wxyz) -> np.ndarray:
    """Convert a MAVLink quaternion (NED/FRD, w x y z) to core Z-Y-X Euler angles."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return rotation_to_euler(Rotation.from_quat([x, y, z, w]))


class AutopilotPeer:
    """A MAVLink autopilot flying an AutopilotVehicle; see the module docstring."""

    def __init__(self, autopilot: str = 'px4', transport: str = 'udp', port: int = 0,
                 rate_loop: str = 'first_order', tau_s: float = 0.03,
                 motor_tau_s: float = 0.03, yaw_time_s: Optional[float] = None,
                 telemetry_hz: float = 50.0, latency_s: float = 0.0, jitter_s: float = 0.0,
                 loss: float = 0.0, seed: int = 0, engage: str = 'auto',
                 offboard_loss_s: float = PX4_COM_OF_LOSS_T_S,
                 guided_timeout_s: float = ARDUPILOT_GUID_TIMEOUT_S,
                 guided_mode: str = 'GUIDED_NOGPS', x0: Optional[Sequence[float]] = None,
                 rate_max: float = 1.5, physics_hz: float = 1000.0, record: bool = False,
                 system: int = 1, component: int = 1,
                 ack_results: Optional[Dict[int, int]] = None,
                 on_event: Optional[Callable[[str], None]] = None):
        if autopilot not in AUTOPILOTS:
            raise ValueError(f'autopilot must be one of {AUTOPILOTS}, got {autopilot!r}')
        if rate_loop not in RATE_LOOPS:
            raise ValueError(f'rate_loop must be one of {RATE_LOOPS}, got {rate_loop!r}')
        if engage not in ('auto', 'command'):
            raise ValueError(f"engage must be 'auto' or 'command', got {engage!r}")
        if guided_mode not in OFFBOARD['ardupilot']:
            raise ValueError(f'guided_mode must be one of {OFFBOARD["ardupilot"]}')
        self.autopilot, self.transport_kind = autopilot, transport
        self._transport = _UdpTransport(port) if transport == 'udp' else _TcpTransport(port)
        self.port = self._transport.port
        self.system, self.component = system, component
        self.vehicle = AutopilotVehicle(rate_loop=rate_loop, tau_s=tau_s, x0=x0,
                                        rate_max=rate_max, motor_tau_s=motor_tau_s,
                                        yaw_time_s=yaw_time_s)
        self.rate_loop, self.tau_s = rate_loop, tau_s
        self.motor_tau_s, self.yaw_time_s = motor_tau_s, yaw_time_s
        tcp = transport == 'tcp'
        self.uplink = LinkDirection(latency_s, jitter_s, loss, tcp, seed)          # to the peer
        self.downlink = LinkDirection(latency_s, jitter_s, loss, tcp, seed + 1)    # from it
        self.latency_s, self.jitter_s, self.loss = latency_s, jitter_s, loss
        self._outbox: List[bytes] = []
        self._lock = threading.RLock()
        self._tx = mavlink.MAVLink(_Writer(self._outbox.append), system, component)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.default_hz = {'HEARTBEAT': 1.0, **dict.fromkeys(TELEMETRY, float(telemetry_hz)),
                           'ATTITUDE_TARGET': 0.0}
        self.rates_hz = dict(self.default_hz)
        self.ack_results = dict(ack_results or {})
        self.engage = engage
        self.offboard_loss_s = offboard_loss_s
        self.guided_timeout_s = guided_timeout_s
        self.guided_mode = guided_mode
        self.physics_dt = 1.0 / physics_hz
        self.mode = START_MODE[autopilot]
        self.armed = True
        self.mode_changes: List[Tuple[float, str]] = []
        self._on_event = on_event   # called with 'mode <MODE>' and 'flying' (see _announce)
        self._flying_announced = False
        self._stream_since: Optional[float] = None
        self._last_proof = -math.inf
        self._last_mode_request = -math.inf
        self._last_timesync_request = -math.inf
        self.flying: dict = {}     # the setpoint the vehicle is given now, and where from
        self.counts = dict.fromkeys((
            'set_attitude_target', 'accepted', 'rejected', 'ignored_not_offboard',
            'timesync_answered', 'timesync_replies', 'interval_requests', 'mode_requests',
            'failsafes'), 0)
        self.received: List[Tuple[float, object]] = []   # (arrival after the link delay, msg)
        self.sent_at: Dict[str, List[float]] = {}         # message name -> times handed over
        self.link_errors: List[str] = []
        self.record = record
        self.samples: List[Tuple[float, ...]] = []        # (monotonic t, phi..r)
        self._start = time.monotonic()
        self._physics_t = self._start
        self._next_send: Dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='autopilot-peer', daemon=True)
        self._hold_level()

    # ----- lifecycle ----------------------------------------------------------------------
    def __enter__(self) -> 'AutopilotPeer':
        self.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def start(self) -> None:
        self._start = self._physics_t = time.monotonic()
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._transport.close()

    # ----- the loop -----------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            wait = min(max(self._physics_t + self.physics_dt - time.monotonic(), 0.0),
                       MAX_WAIT_S)
            try:
                readable, _, _ = select.select(self._transport.sockets(), [], [], wait)
            except (OSError, ValueError):
                readable = []
            try:
                with self._lock:
                    if readable:
                        self._read(time.monotonic())
                    self._service(time.monotonic())
            except OSError as error:  # e.g. ICMP 'port unreachable' before the bridge binds
                self.link_errors.append(repr(error))

    def _read(self, now: float) -> None:
        data = self._transport.read()
        if not data:
            return
        for msg in self._rx.parse_buffer(data) or []:
            if msg.get_type() != 'BAD_DATA':
                self.uplink.push(msg, now)

    def _service(self, now: float) -> None:
        for msg in self.uplink.due(now):
            self.received.append((now, msg))
            self._react(msg, now)
        self._modes(now)
        self._fly(now)
        self._send_due(now)
        for data in self.downlink.due(now):
            if self._transport.connected():
                self._transport.write(data)

    def _fly(self, now: float) -> None:
        """Integrate the vehicle in fixed steps up to ``now``."""
        while self._physics_t + self.physics_dt <= now:
            self.vehicle.step(self.physics_dt)
            self._physics_t += self.physics_dt
            if self.record:
                self.samples.append((self._physics_t, *self.vehicle.state.tolist()))

    # ----- sending ------------------------------------------------------------------------
    def _send(self, msg, now: float, name: Optional[str] = None) -> None:
        """Pack ``msg`` now (its timestamps are of now) and put it on the downlink."""
        self._outbox.clear()
        self._tx.send(msg)
        for data in self._outbox:
            self.downlink.push(bytes(data), now)
        self._outbox.clear()
        self.sent_at.setdefault(name or msg.get_type(), []).append(now)

    def _send_due(self, now: float) -> None:
        if not self._transport.connected():
            return
        for name, rate in self.rates_hz.items():
            if rate <= 0.0:
                continue
            due = self._next_send.setdefault(name, now)
            if now < due:
                continue
            # a late loop catches up at most one period: the mean rate is kept
            self._next_send[name] = max(due + 1.0 / rate, now - 1.0 / rate)
            self._send(self._encode(name), now, name)
        if self.autopilot == 'px4' and \
                now - self._last_timesync_request >= TIMESYNC_REQUEST_PERIOD_S:
            self._last_timesync_request = now
            self._send(self._tx.timesync_encode(0, self.clock_ns()), now, 'TIMESYNC_REQUEST')

    def _encode(self, name: str):
        state = self.vehicle.state.tolist()
        rates = state[3:6]
        if name == 'HEARTBEAT':
            return self.heartbeat()
        if name == 'ATTITUDE_QUATERNION':
            q = frames.core_euler_to_mavlink_quaternion(state[0:3]).tolist()
            return self._tx.attitude_quaternion_encode(self.time_boot_ms(), *q, *rates)
        if name == 'ATTITUDE':
            return self._tx.attitude_encode(self.time_boot_ms(), *state[0:3], *rates)
        if name == 'HIGHRES_IMU':
            # hovering, no translation: the specific force is -g, in the body frame
            accel = euler_to_rotation(state[0:3]).inv().apply((0.0, 0.0, -GRAVITY)).tolist()
            return self._tx.highres_imu_encode(
                self.clock_ns() // 1000, *accel, *rates, 0.2, 0.0, 0.4, 1013.25, 0.0, 0.0,
                25.0, HIGHRES_IMU_FIELDS)
        return self._attitude_target()

    def _attitude_target(self):
        flying = self.flying
        q = flying.get('q_wxyz') or tuple(frames.core_euler_to_mavlink_quaternion(
            self.vehicle.state[0:3]).tolist())
        rates = flying.get('rates_frd') or (0.0, 0.0, 0.0)
        return self._tx.attitude_target_encode(self.time_boot_ms(), flying.get('type_mask', 0),
                                               list(q), *rates, flying.get('thrust', 0.5))

    def heartbeat(self):
        """Encode this autopilot's HEARTBEAT in its current mode."""
        armed = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            armed |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.autopilot == 'px4':
            # PX4's get_mavlink_mode_state(): offboard counts as auto + guided + stabilised
            flags = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED if self.mode == 'OFFBOARD' else \
                mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            custom = PX4_MODES[self.mode]
        else:
            # ArduCopter's base_mode(): stabilise and manual input in every mode; guided
            # only with position control, which this vehicle has not
            flags = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | \
                mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            custom = ARDUPILOT_MODES[self.mode]
        return self._tx.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR,
                                         AUTOPILOT_IDS[self.autopilot], armed | flags, custom,
                                         mavlink.MAV_STATE_ACTIVE)

    # ----- receiving ----------------------------------------------------------------------
    def _react(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == 'SET_ATTITUDE_TARGET':
            self._on_setpoint(msg, now)
        elif kind == 'TIMESYNC':
            self._on_timesync(msg, now)
        elif kind == 'COMMAND_LONG':
            self._on_command(msg, now)

    def _for_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.system) and target_component in (0, self.component)

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:
            self.counts['timesync_answered'] += 1
            self._send(self._tx.timesync_encode(self.clock_ns(), msg.ts1), now, 'TIMESYNC')
        else:
            self.counts['timesync_replies'] += 1

    def _ack(self, msg, result: int, now: float) -> None:
        self._send(self._tx.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                               msg.get_srcComponent()), now)

    def _on_command(self, msg, now: float) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._on_interval(msg, now)
        elif msg.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            message_id = int(round(msg.param1))
            name = self._message_name(message_id)
            rate = self.rates_hz.get(name, 0.0)
            interval = int(round(1e6 / rate)) if rate > 0.0 else (-1 if name else 0)
            self._send(self._tx.message_interval_encode(message_id, interval), now)
            self._ack(msg, mavlink.MAV_RESULT_ACCEPTED, now)
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.counts['mode_requests'] += 1
            self._ack(msg, self._request_mode(self._mode_named(msg), now), now)
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED, now)

    @staticmethod
    def _message_name(message_id: int) -> Optional[str]:
        return next((n for n, i in MESSAGE_IDS.items() if i == message_id), None)

    def _on_interval(self, msg, now: float) -> None:
        self.counts['interval_requests'] += 1
        message_id = int(round(msg.param1))
        name = self._message_name(message_id)
        result = self.ack_results.get(
            message_id, mavlink.MAV_RESULT_ACCEPTED if name else mavlink.MAV_RESULT_DENIED)
        self._ack(msg, result, now)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return
        interval_us = msg.param2
        if interval_us < 0:
            self.rates_hz[name] = 0.0
        elif interval_us == 0:
            self.rates_hz[name] = self.default_hz[name]
        else:
            self.rates_hz[name] = 1e6 / interval_us
        self._next_send.pop(name, None)

    def _mode_named(self, msg) -> Optional[str]:
        custom = int(round(msg.param2))
        if self.autopilot == 'px4':
            custom = custom << 16 | int(round(msg.param3)) << 24
            return next((n for n, c in PX4_MODES.items() if c == custom), None)
        return next((n for n, c in ARDUPILOT_MODES.items() if c == custom), None)

    # ----- modes --------------------------------------------------------------------------
    def offboard_allowed(self, now: float) -> bool:
        """Say whether the autopilot would switch to its offboard mode now."""
        if self.autopilot == 'ardupilot':
            return True  # GUIDED_NOGPS needs no stream; the setpoints time out inside it
        return (self._stream_since is not None
                and now - self._last_proof <= 1.0 / OFFBOARD_MIN_RATE_HZ
                and now - self._stream_since >= OFFBOARD_ENGAGE_S)

    @property
    def in_offboard(self) -> bool:
        return self.mode in OFFBOARD[self.autopilot]

    def _request_mode(self, mode: Optional[str], now: float) -> int:
        if mode is None:
            return mavlink.MAV_RESULT_DENIED
        if mode in OFFBOARD[self.autopilot] and not self.offboard_allowed(now):
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_mode(mode, now)
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: str, now: float) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.mode_changes.append((now, mode))
        self._flying_announced = False
        self._announce(f'mode {mode}')
        if not self.in_offboard:
            self._hold_level()
        self._send(self.heartbeat(), now)  # PX4 and ArduPilot announce a new mode at once

    def pilot(self, mode: Optional[str] = None, armed: Optional[bool] = None) -> None:
        """Act as the RC pilot: switch to ``mode`` and/or arm or disarm, at once."""
        with self._lock:
            now = time.monotonic()
            if mode is not None:
                if mode not in (PX4_MODES if self.autopilot == 'px4' else ARDUPILOT_MODES):
                    raise ValueError(f'{self.autopilot} has no mode {mode!r}')
                self.engage = 'command'   # the operator no longer asks for offboard
                self._set_mode(mode, now)
            if armed is not None and armed != self.armed:
                self.armed = armed
                self._send(self.heartbeat(), now)

    def _announce(self, event: str) -> None:
        """Tell ``on_event`` of a mode change, and of the first setpoint flown in a mode."""
        if self._on_event is not None:
            self._on_event(event)

    def _modes(self, now: float) -> None:
        if self.autopilot == 'px4':
            if self._stream_since is not None and \
                    now - self._last_proof > 1.0 / OFFBOARD_MIN_RATE_HZ:
                self._stream_since = None  # the stream fell below 2 Hz: it starts again
            if self.mode == 'OFFBOARD' and now - self._last_proof > self.offboard_loss_s:
                self.counts['failsafes'] += 1
                self._set_mode(PX4_FAILSAFE_MODE, now)
        elif self.in_offboard and self.flying.get('source') == 'link' and \
                now - self.flying['received'] > self.guided_timeout_s:
            self.counts['failsafes'] += 1
            self._hold_level(yaw=self.flying['yaw'])
        if self.engage == 'auto' and not self.in_offboard and \
                now - self._last_mode_request >= MODE_REQUEST_PERIOD_S:
            self._last_mode_request = now
            self._request_mode('OFFBOARD' if self.autopilot == 'px4' else self.guided_mode, now)

    def _hold_level(self, yaw: Optional[float] = None) -> None:
        """Hold the vehicle level at ``yaw`` (default: its own), rates zero."""
        psi = float(self.vehicle.state[2]) if yaw is None else float(yaw)
        self.vehicle.command(rates_frd=(0.0, 0.0, 0.0), attitude_euler=(0.0, 0.0, psi))
        self.flying = {'source': 'autopilot', 'type_mask': 0, 'yaw': psi, 'thrust': 0.5,
                       'q_wxyz': tuple(frames.core_euler_to_mavlink_quaternion(
                           (0.0, 0.0, psi)).tolist()),
                       'rates_frd': (0.0, 0.0, 0.0)}

    # ----- setpoints ----------------------------------------------------------------------
    def _on_setpoint(self, msg, now: float) -> None:
        self.counts['set_attitude_target'] += 1
        if not self._for_me(msg.target_system, msg.target_component):
            return
        reader = self.px4_setpoint if self.autopilot == 'px4' else self.ardupilot_setpoint
        parsed = reader(msg)
        if parsed is None:
            self.counts['rejected'] += 1
            if self.autopilot == 'ardupilot' and self.in_offboard:
                self._hold_level()  # copter.mode_guided.init(true)
            return
        self.counts['accepted'] += 1
        if self.autopilot == 'px4':
            if self._stream_since is None:
                self._stream_since = now
            self._last_proof = now
        if not self.in_offboard:
            self.counts['ignored_not_offboard'] += 1
            return
        attitude, rates = parsed
        self.vehicle.command(rates_frd=rates, attitude_euler=attitude)
        if not self._flying_announced:
            self._flying_announced = True
            self._announce('flying')
        self.flying = {'source': 'link', 'received': now, 'type_mask': int(msg.type_mask),
                       'q_wxyz': tuple(msg.q) if attitude is not None else None,
                       'rates_frd': rates, 'thrust': float(msg.thrust),
                       'yaw': float(attitude[2]) if attitude is not None else
                       float(self.vehicle.state[2])}

    @staticmethod
    def px4_setpoint(msg):
        """Read a SET_ATTITUDE_TARGET as PX4 does: (attitude or None, rates), None if refused."""
        mask = msg.type_mask
        yaw_rate = 0.0 if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE \
            else float(msg.body_yaw_rate)
        if not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return mavlink_to_core_euler(msg.q), (0.0, 0.0, yaw_rate)
        if mask & (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                   | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE):
            return None
        return None, (float(msg.body_roll_rate), float(msg.body_pitch_rate), yaw_rate)

    @staticmethod
    def ardupilot_setpoint(msg):
        """Read a SET_ATTITUDE_TARGET as ArduCopter does: (attitude or None, rates) or None."""
        mask = msg.type_mask
        if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            return None
        attitude = None
        if not mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            norm = math.sqrt(sum(float(c) ** 2 for c in msg.q))
            if abs(norm - 1.0) > QUATERNION_UNIT_TOLERANCE:
                return None
            attitude = mavlink_to_core_euler(msg.q)
        rate_bits = mask & RATE_IGNORE_BITS
        if rate_bits == 0:
            return attitude, (float(msg.body_roll_rate), float(msg.body_pitch_rate),
                              float(msg.body_yaw_rate))
        if rate_bits == RATE_IGNORE_BITS and attitude is not None:
            return attitude, (0.0, 0.0, 0.0)
        return None

    # ----- clocks -------------------------------------------------------------------------
    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self._start) * 1000.0) & 0xFFFFFFFF

    def clock_ns(self) -> int:
        return int((time.monotonic() - self._start) * 1e9)

    # ----- what a test or the bench reads -------------------------------------------------
    def state(self) -> np.ndarray:
        with self._lock:
            return self.vehicle.state

    def messages(self, kind: str, since: float = -math.inf) -> list:
        with self._lock:
            return [m for t, m in self.received if t >= since and m.get_type() == kind]

    def arrivals(self, kind: str, since: float = -math.inf) -> List[float]:
        with self._lock:
            return [t for t, m in self.received if t >= since and m.get_type() == kind]

    def send_times(self, name: str) -> List[float]:
        with self._lock:
            return list(self.sent_at.get(name, []))

    def tcp_nodelay(self) -> Optional[bool]:
        """Say whether the accepted TCP socket has TCP_NODELAY (None: no TCP client)."""
        with self._lock:
            client = getattr(self._transport, 'client', None)
            if client is None:
                return None
            return bool(client.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))

    def recording(self) -> np.ndarray:
        """Return the recorded (t, phi, theta, psi, p, q, r) rows (monotonic t, s)."""
        with self._lock:
            return np.array(self.samples, dtype=float).reshape(-1, 7)

    def summary(self) -> dict:
        with self._lock:
            return {'autopilot': self.autopilot, 'transport': self.transport_kind,
                    'port': self.port, 'rate_loop': self.rate_loop, 'tau_s': self.tau_s,
                    'motor_tau_s': self.motor_tau_s, 'yaw_time_s': self.yaw_time_s,
                    'latency_s': self.latency_s, 'jitter_s': self.jitter_s, 'loss': self.loss,
                    'mode': self.mode, 'rates_hz': self.rates_hz, 'counts': dict(self.counts),
                    'uplink': self.uplink.counts(), 'downlink': self.downlink.counts(),
                    'mode_changes': self.mode_changes, 'link_errors': self.link_errors[-5:]}

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()


# ----- as a process -------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser of the peer process."""
    parser = argparse.ArgumentParser(
        prog='autopilot_peer', description='A MAVLink autopilot (PX4 or ArduPilot) on '
        '127.0.0.1 flying an AutopilotVehicle, for tests and flmpc-bench sitl.')
    parser.add_argument('--autopilot', choices=AUTOPILOTS, default='px4')
    parser.add_argument('--transport', choices=('udp', 'tcp'), default='udp')
    parser.add_argument('--port', type=int, default=0,
                        help="UDP: the bridge's udpin port (required); TCP: the port to "
                             'listen on (0: any free one, printed on the ready line)')
    parser.add_argument('--rate-loop', choices=RATE_LOOPS, default='first_order')
    parser.add_argument('--tau-ms', type=float, default=30.0,
                        help='first-order rate-loop time constant (10, 30, 60 ms)')
    parser.add_argument('--motor-ms', type=float, default=30.0,
                        help='px4_like: motor lag time constant (15-40 ms)')
    parser.add_argument('--yaw-time-s', type=float, default=None,
                        help="px4_like: the yaw rate loop's 63 %% time (default: PX4's gains)")
    parser.add_argument('--telemetry-hz', type=float, default=50.0,
                        help='default rate of ATTITUDE_QUATERNION, ATTITUDE, HIGHRES_IMU '
                             '(25, 50, 100, 250); MESSAGE_INTERVAL requests override it')
    parser.add_argument('--latency-ms', type=float, default=0.0,
                        help='one-way link latency, both directions (0, 20, 50, 100)')
    parser.add_argument('--jitter-ms', type=float, default=None,
                        help='uniform jitter +- this (default: 10 when latency > 0, else 0)')
    parser.add_argument('--loss', type=float, default=0.0, help='packet loss, e.g. 0.05')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--engage', choices=('auto', 'command'), default='auto',
                        help='auto: switch to OFFBOARD / GUIDED by itself when allowed; '
                             'command: only on MAV_CMD_DO_SET_MODE')
    parser.add_argument('--offboard-loss-s', type=float, default=PX4_COM_OF_LOSS_T_S,
                        help="PX4's COM_OF_LOSS_T")
    parser.add_argument('--guided-timeout-s', type=float, default=ARDUPILOT_GUID_TIMEOUT_S,
                        help="ArduPilot's GUID_TIMEOUT")
    parser.add_argument('--guided-mode', choices=OFFBOARD['ardupilot'], default='GUIDED_NOGPS')
    parser.add_argument('--x0', type=float, nargs=6, default=None,
                        metavar=('PHI', 'THETA', 'PSI', 'P', 'Q', 'R'),
                        help='initial state, core NED/FRD (rad, rad/s)')
    parser.add_argument('--rate-max', type=float, default=1.5)
    parser.add_argument('--physics-hz', type=float, default=1000.0)
    parser.add_argument('--duration', type=float, default=0.0,
                        help='exit after this many seconds (0: until SIGINT/SIGTERM)')
    parser.add_argument('--record', default='',
                        help='at exit write the vehicle state here (npz: t, state) and a '
                             'summary next to it (.json)')
    return parser


def main(argv=None) -> int:
    """Run the peer until --duration, SIGINT or SIGTERM; write --record at exit."""
    args = build_parser().parse_args(argv)
    if args.transport == 'udp' and not args.port:
        print('autopilot_peer: --port is required with UDP', file=sys.stderr)
        return 2
    jitter_ms = args.jitter_ms if args.jitter_ms is not None else \
        (10.0 if args.latency_ms > 0.0 else 0.0)
    peer = AutopilotPeer(
        autopilot=args.autopilot, transport=args.transport, port=args.port,
        rate_loop=args.rate_loop, tau_s=args.tau_ms * 1e-3, motor_tau_s=args.motor_ms * 1e-3,
        yaw_time_s=args.yaw_time_s, telemetry_hz=args.telemetry_hz,
        latency_s=args.latency_ms * 1e-3, jitter_s=jitter_ms * 1e-3, loss=args.loss,
        seed=args.seed, engage=args.engage, offboard_loss_s=args.offboard_loss_s,
        guided_timeout_s=args.guided_timeout_s, guided_mode=args.guided_mode, x0=args.x0,
        rate_max=args.rate_max, physics_hz=args.physics_hz, record=bool(args.record),
        on_event=lambda event: print(f'autopilot_peer {event}', flush=True))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    peer.start()
    print(f'autopilot_peer ready {args.transport} {LOCALHOST}:{peer.port}', flush=True)
    deadline = time.monotonic() + args.duration if args.duration > 0.0 else math.inf
    while not stop.is_set() and time.monotonic() < deadline:
        stop.wait(0.1)
    peer.close()
    if args.record:
        rows = peer.recording()
        np.savez(args.record, t=rows[:, 0], state=rows[:, 1:])
        with open(os.path.splitext(args.record)[0] + '.json', 'w') as handle:
            json.dump(peer.summary(), handle, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
