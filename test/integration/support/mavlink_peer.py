"""
A pymavlink peer that plays the autopilot in the bridge's tests, on 127.0.0.1 only.

It runs in a thread of the test process on real sockets:

- UDP: the peer is ``udpout:127.0.0.1:PORT`` (pymavlink's own UDP client) and the
  bridge listens with ``udpin:127.0.0.1:PORT``;
- TCP: the peer listens with a plain socket server on 127.0.0.1 (port 0: the OS picks
  a free one) and wraps pymavlink's MAVLink object; the bridge connects with
  ``tcp:127.0.0.1:PORT``.

It sends HEARTBEAT as MAV_TYPE_QUADROTOR with MAV_AUTOPILOT_PX4 or
ARDUPILOTMEGA, streams ATTITUDE_QUATERNION (and ATTITUDE_TARGET, echoing the last
command), answers COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL with COMMAND_ACK (the
result per message id is configurable) and then streams at the requested rate, and
records every message it receives with its arrival time. With ``track_commands``
it flies like an autopilot's attitude loop: it turns at the commanded body rates
(feed-forward, when the command has them) plus ``tracking_gain`` times its attitude
error to the commanded attitude, integrated in its own thread. With ``lockstep`` it is
instead a discrete plant in step with the controller: each new command is one step
(the vehicle takes the commanded attitude and rates, as an ideal attitude loop
would) answered by one ATTITUDE_QUATERNION, so wall-clock delays do not change
the closed loop; without new commands the state is repeated every
``LOCKSTEP_KEEPALIVE_S``.
"""

import os
import select
import socket
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

os.environ['MAVLINK20'] = '1'

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

LOCALHOST = '127.0.0.1'
AUTOPILOT_IDS = {'px4': mavlink.MAV_AUTOPILOT_PX4,
                 'ardupilot': mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}
# heartbeat custom_mode of the mode an offboard controller needs
OFFBOARD_CUSTOM_MODE = {'px4': 6 << 16, 'ardupilot': 4}  # PX4 OFFBOARD, Copter GUIDED
SIGNING_EPOCH = 1420070400  # MAVLink 2 signing timestamps count from 2015-01-01
# Lockstep: the state is repeated this long after the last one. A repeat looks like a new
# state to the controller, which steps again as if a period had passed with the plant at
# rest; this plant takes the predictions, so that error stays (0.05 s: 1 run in ~16 on a
# loaded machine ended 0.06-0.17 rad off). Longer than the controller's 0.1 s state
# timeout, a repeat comes only after its watchdog has restarted it.
LOCKSTEP_KEEPALIVE_S = 0.3


def signing_timestamp() -> int:
    """Now, in the 10 us units of MAVLink 2 signing."""
    return int((time.time() - SIGNING_EPOCH) * 100000)


class _Writer:
    """The file object pymavlink's MAVLink writes to."""

    def __init__(self, send: Callable[[bytes], None]):
        self._send = send

    def write(self, data: bytes) -> None:
        self._send(bytes(data))


class _UdpTransport:
    """The peer's side of a UDP link: pymavlink's udpout client."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f'udpout:{LOCALHOST}:{port}',
                                               source_system=1, source_component=1)
        self.port = port

    def sockets(self) -> list:
        return [self.conn.port]

    def read(self) -> bytes:
        data = self.conn.recv()
        return data if isinstance(data, bytes) else b''

    def write(self, data: bytes) -> None:
        self.conn.write(data)

    def connected(self) -> bool:
        return True

    def drop(self) -> None:
        """UDP has no connection to drop."""

    def close(self) -> None:
        self.conn.close()


class _TcpTransport:
    """The peer's side of a TCP link: a listening socket and at most one client."""

    def __init__(self, port: int = 0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((LOCALHOST, port))
        self.server.listen(1)
        self.server.setblocking(False)
        self.port = self.server.getsockname()[1]
        self.client: Optional[socket.socket] = None
        self.accepted = 0

    def sockets(self) -> list:
        return [self.server] + ([self.client] if self.client is not None else [])

    def _accept(self) -> None:
        try:
            client, _ = self.server.accept()
        except (BlockingIOError, OSError):
            return
        if self.client is not None:
            self.client.close()
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = client
        self.accepted += 1

    def read(self) -> bytes:
        self._accept()
        if self.client is None:
            return b''
        try:
            data = self.client.recv(65536)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self.drop()
        return data

    def write(self, data: bytes) -> None:
        if self.client is None:
            return
        try:
            self.client.sendall(data)
        except OSError:
            self.drop()

    def connected(self) -> bool:
        return self.client is not None

    def drop(self) -> None:
        """Close the current client connection (the bridge sees EOF)."""
        if self.client is not None:
            self.client.close()
            self.client = None

    def close(self) -> None:
        self.drop()
        self.server.close()


class MavlinkPeer:
    """A fake autopilot; use as a context manager. See the module docstring."""

    def __init__(self, transport: str = 'udp', port: int = 0, autopilot: str = 'px4',
                 system: int = 1, component: int = 1, attitude_rate_hz: float = 20.0,
                 heartbeat_hz: float = 1.0, ack_results: Optional[Dict[int, int]] = None,
                 track_commands: bool = False, echo_rate_hz: float = 0.0,
                 tracking_gain: float = 5.0, lockstep: bool = False):
        self._transport = _UdpTransport(port) if transport == 'udp' else _TcpTransport(port)
        self.port = self._transport.port
        self.autopilot = autopilot
        self.system, self.component = system, component
        self._lock = threading.Lock()
        self._tx = mavlink.MAVLink(_Writer(self._transport.write), system, component)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.rates_hz = {'HEARTBEAT': heartbeat_hz, 'ATTITUDE_QUATERNION': attitude_rate_hz,
                         'ATTITUDE_TARGET': echo_rate_hz}
        self.ack_results = dict(ack_results or {})
        self.track_commands = track_commands
        self.tracking_gain = tracking_gain
        self._command: Optional[Tuple[Rotation, Tuple[float, ...]]] = None
        self._last_step = time.monotonic()
        self.lockstep = lockstep
        self.lockstep_steps = 0
        self._last_command_key = None
        self._last_state_sent = -float('inf')
        self.sending = {'HEARTBEAT': True, 'ATTITUDE_QUATERNION': True, 'ATTITUDE_TARGET': True}
        self.q_wxyz: Tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
        self.rates_frd: Tuple[float, ...] = (0.0, 0.0, 0.0)
        self.last_target = None
        self.received: List[Tuple[float, object]] = []
        self.link_errors: List[str] = []  # socket errors the peer lived through
        self._next_send: Dict[str, float] = {}
        self._repeating: List[list] = []  # [period, function, next due]
        self._start = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='mavlink-peer', daemon=True)

    # ----- lifecycle ----------------------------------------------------------------------
    def __enter__(self) -> 'MavlinkPeer':
        self._thread.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._transport.close()

    # ----- the peer's loop ----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select(self._transport.sockets(), [], [], 0.001)
            except (OSError, ValueError):
                readable = []
            try:
                if readable:
                    self._receive()
                self._fly(time.monotonic())
                self._send_due(time.monotonic())
                self._run_repeating(time.monotonic())
            except OSError as error:  # e.g. ICMP 'port unreachable' before the bridge binds
                self.link_errors.append(repr(error))  # keep the peer alive, as an autopilot

    def _receive(self) -> None:
        with self._lock:
            data = self._transport.read()
            if not data:
                return
            for msg in self._rx.parse_buffer(data) or []:
                if msg.get_type() == 'BAD_DATA':
                    continue
                self.received.append((time.monotonic(), msg))
                self._react(msg)

    def _react(self, msg) -> None:
        kind = msg.get_type()
        if kind == 'COMMAND_LONG' and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._answer_interval(msg)
        elif kind == 'SET_ATTITUDE_TARGET':
            self.last_target = msg
            if self.lockstep:
                self._lockstep_step(msg)
            elif self.track_commands:
                self._follow(msg)

    def _answer_interval(self, msg) -> None:
        message_id = int(round(msg.param1))
        result = self.ack_results.get(message_id, mavlink.MAV_RESULT_ACCEPTED)
        self._tx.send(self._tx.command_ack_encode(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if result != mavlink.MAV_RESULT_ACCEPTED or msg.param2 <= 0:
            return
        name = mavlink.mavlink_map[message_id].msgname if message_id in mavlink.mavlink_map \
            else str(message_id)
        if name in self.rates_hz:
            self.rates_hz[name] = 1e6 / msg.param2

    def _follow(self, msg) -> None:
        """Take a SET_ATTITUDE_TARGET as the attitude loop's new command."""
        w, x, y, z = self.q_wxyz
        target = Rotation.from_quat([x, y, z, w])
        if not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            w, x, y, z = msg.q
            target = Rotation.from_quat([x, y, z, w])
        rates = (0.0, 0.0, 0.0)
        if not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE:
            rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        self._command = (target, rates)

    def _lockstep_step(self, msg) -> None:
        """One plant step per new command: take its attitude and rates, report the state."""
        key = (tuple(msg.q), msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if key == self._last_command_key:
            return  # the bridge repeats a command until the controller sends a new one
        self._last_command_key = key
        if not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self.q_wxyz = tuple(msg.q)
        if not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE:
            self.rates_frd = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        self.lockstep_steps += 1
        self._send_state()

    def _send_state(self) -> None:
        self._tx.send(self.attitude_quaternion())
        self._last_state_sent = time.monotonic()

    def _fly(self, now: float) -> None:
        """Integrate the attitude loop: body rate = feed-forward + gain * attitude error."""
        with self._lock:
            dt, self._last_step = now - self._last_step, now
            if self._command is None or dt <= 0.0:
                return
            if self.lockstep:
                return
            target, feed_forward = self._command
            w, x, y, z = self.q_wxyz
            attitude = Rotation.from_quat([x, y, z, w])
            error = (attitude.inv() * target).as_rotvec()  # body frame (FRD)
            rates = [ff + self.tracking_gain * e for ff, e in zip(feed_forward, error)]
            x, y, z, w = (attitude * Rotation.from_rotvec([r * dt for r in rates])).as_quat()
            self.q_wxyz, self.rates_frd = (w, x, y, z), tuple(rates)

    def _send_due(self, now: float) -> None:
        with self._lock:
            if not self._transport.connected():
                return
            if self.lockstep and now - self._last_state_sent >= LOCKSTEP_KEEPALIVE_S:
                self._send_state()
            for name, rate in self.rates_hz.items():
                if self.lockstep and name == 'ATTITUDE_QUATERNION':
                    continue
                if rate <= 0.0 or not self.sending[name]:
                    continue
                due = self._next_send.setdefault(name, now)
                if now < due:
                    continue
                self._next_send[name] = max(due + 1.0 / rate, now)
                self._send_periodic(name)

    def _run_repeating(self, now: float) -> None:
        for entry in list(self._repeating):
            period, function, due = entry
            if now >= due:
                entry[2] = max(due + period, now)
                function()

    def _send_periodic(self, name: str) -> None:
        if name == 'HEARTBEAT':
            self._tx.send(self.heartbeat())
        elif name == 'ATTITUDE_QUATERNION':
            self._tx.send(self.attitude_quaternion())
        elif self.last_target is not None:
            target = self.last_target
            self._tx.send(self._tx.attitude_target_encode(
                self.time_boot_ms(), target.type_mask, target.q, target.body_roll_rate,
                target.body_pitch_rate, target.body_yaw_rate, target.thrust))

    # ----- messages -----------------------------------------------------------------------
    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self._start) * 1000.0) & 0xFFFFFFFF

    def heartbeat(self, mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
                  autopilot: Optional[int] = None, mav=None):
        """Encode a HEARTBEAT of this peer (or ``mav``'s ids): armed, offboard mode."""
        mav = mav or self._tx
        return mav.heartbeat_encode(
            mav_type, AUTOPILOT_IDS[self.autopilot] if autopilot is None else autopilot,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            OFFBOARD_CUSTOM_MODE[self.autopilot], mavlink.MAV_STATE_ACTIVE)

    def attitude_quaternion(self, q_wxyz: Optional[Sequence[float]] = None,
                            rates_frd: Optional[Sequence[float]] = None, mav=None):
        mav = mav or self._tx
        q = self.q_wxyz if q_wxyz is None else q_wxyz
        rates = self.rates_frd if rates_frd is None else rates_frd
        return mav.attitude_quaternion_encode(self.time_boot_ms(), *q, *rates)

    def encoder(self, system: int, component: int) -> mavlink.MAVLink:
        """Return a MAVLink object that packs messages as another system/component."""
        return mavlink.MAVLink(None, system, component)

    # ----- what a test does ---------------------------------------------------------------
    def set_attitude(self, q_wxyz: Sequence[float], rates_frd=(0.0, 0.0, 0.0)) -> None:
        with self._lock:
            self.q_wxyz = tuple(float(c) for c in q_wxyz)
            self.rates_frd = tuple(float(c) for c in rates_frd)

    def pause(self, name: str, paused: bool = True) -> None:
        """Stop (or resume) one periodic message, e.g. 'HEARTBEAT' to fake a link loss."""
        with self._lock:
            self.sending[name] = not paused

    def every(self, period: float, function: Callable[[], None]) -> None:
        """Call ``function`` every ``period`` s in the peer's thread (e.g. other traffic)."""
        with self._lock:
            self._repeating.append([period, function, time.monotonic()])

    def stop_repeating(self) -> None:
        with self._lock:
            self._repeating.clear()

    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are: garbage, truncated or corrupted frames."""
        with self._lock:
            self._transport.write(data)

    def send(self, msg, mav=None) -> None:
        """Pack ``msg`` with ``mav`` (default: the peer's own ids and signing) and send it."""
        with self._lock:
            self._transport.write(bytes(msg.pack(mav or self._tx)))

    def sign_outgoing(self, key: Optional[bytes], link_id: int = 1) -> None:
        """Sign what the peer sends with ``key`` (None: stop signing)."""
        with self._lock:
            signing = self._tx.signing
            signing.secret_key = key
            signing.sign_outgoing = key is not None
            signing.link_id = link_id
            signing.timestamp = max(signing.timestamp, signing_timestamp())

    def drop_connection(self) -> None:
        """TCP: close the bridge's connection (it must reconnect); UDP: nothing."""
        with self._lock:
            self._transport.drop()

    @property
    def tcp_accepts(self) -> int:
        return getattr(self._transport, 'accepted', 0)

    # ----- what a test checks -------------------------------------------------------------
    def messages(self, kind: str, since: float = -float('inf')) -> list:
        with self._lock:
            return [m for t, m in self.received if t >= since and m.get_type() == kind]

    def arrivals(self, kind: str, since: float = -float('inf')) -> List[float]:
        with self._lock:
            return [t for t, m in self.received if t >= since and m.get_type() == kind]

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()
