"""
The MAVLink link of the bridge, without ROS, so that it can be tested on its own.

``MavlinkLink`` owns one pymavlink connection (MAVLink 2, dialect 'common' unless
told otherwise) and does, for the bridge node:

- connect, and reconnect after a link loss with exponential backoff. A link is lost
  on a socket error, on TCP EOF, or when no heartbeat of the target arrived for
  ``heartbeat_timeout`` seconds;
- target adoption: the target system and component are those of the first
  HEARTBEAT that comes from an autopilot (not from a GCS, an onboard controller, a
  gimbal, a camera or an ADS-B receiver, and not MAV_AUTOPILOT_INVALID). Settings
  can fix either id; 0 means "adopt". The bridge's own system id is the target's
  unless ``source_system`` is set;
- heartbeat tracking (age, flight mode, armed state, autopilot type) and a 1 Hz HEARTBEAT of its
  own, as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID;
- message-interval requests (MAV_CMD_SET_MESSAGE_INTERVAL), sent one at a time so
  that each COMMAND_ACK answers a known request, retried until acknowledged;
- the stream's round trip through the autopilot from its ATTITUDE_TARGET echo
  (``EchoRoundTrip``), where the echo is requested;
- TIMESYNC: requests every ``timesync_period_s``, whose answers give the link's round
  trip (``LinkLatencyEstimator``: the one-way latency is half the median of the last
  round trips); the autopilot's own requests are answered, as MAVROS does;
- MAVLink 2 signing with a key from a file; when signing is required, unsigned or
  badly signed incoming messages are dropped by the parser and counted;
- filtering: only the target's traffic is handed on; the rest is counted.

Malformed bytes never raise: pymavlink parses robustly and any parser exception is
caught and counted.
"""

from collections import deque
import contextlib
from dataclasses import dataclass
import hashlib
import os
from pathlib import Path
import socket
import statistics
import struct
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

# MAVLink 2 must be chosen before pymavlink's mavutil picks its wire protocol, and
# 'common' spares loading the huge default dialect ('all').
os.environ['MAVLINK20'] = '1'
os.environ.setdefault('MAVLINK_DIALECT', 'common')

from msg_bridge import encode  # noqa: E402
from msg_bridge.setpoints import RateMeter  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

NOT_AUTOPILOT_TYPES = frozenset((
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA))
HEARTBEAT_PERIOD_S = 1.0
TIMESYNC_WINDOW = 15        # round trips the latency estimate is the median of
TIMESYNC_MAX_AGE_S = 5.0    # older requests are forgotten; an estimate this old expires
SIGNING_KEY_BYTES = 32
MAX_MESSAGES_PER_POLL = 1000
RESULT_NAMES = {
    mavlink.MAV_RESULT_ACCEPTED: 'accepted',
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: 'temporarily_rejected',
    mavlink.MAV_RESULT_DENIED: 'denied',
    mavlink.MAV_RESULT_UNSUPPORTED: 'unsupported',
    mavlink.MAV_RESULT_FAILED: 'failed',
    mavlink.MAV_RESULT_IN_PROGRESS: 'in_progress',
}


def is_autopilot_heartbeat(msg) -> bool:
    """Say whether a HEARTBEAT comes from an autopilot (not a GCS or companion)."""
    return (msg.type not in NOT_AUTOPILOT_TYPES
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def load_signing_key(path) -> bytes:
    """
    Read a MAVLink 2 signing key from a file.

    The file holds 64 hexadecimal digits, or exactly 32 raw bytes, or a passphrase
    (one line), whose SHA-256 is the key as MAVProxy, QGroundControl and Mission
    Planner derive it. Raises ValueError for an empty or unreadable file.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise ValueError(f'cannot read signing key file {path}: {error}') from error
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(text.decode('ascii'))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == SIGNING_KEY_BYTES:
        return data
    if not text:
        raise ValueError(f'signing key file {path} is empty')
    return hashlib.sha256(text).digest()


@dataclass(frozen=True)
class StreamSpec:
    """A message the bridge asks the autopilot to stream, and at what rate."""

    message_id: int
    name: str
    rate_hz: float
    required: bool = True


@dataclass(frozen=True)
class LinkSettings:
    """Everything the link needs; ids of 0 mean 'adopt from the autopilot'."""

    connection: str
    source_system: int = 0
    source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 0
    target_component: int = 0
    heartbeat_timeout: float = 3.0
    reconnect_min: float = 0.5
    reconnect_max: float = 8.0
    connect_timeout: float = 2.0
    signing_key: Optional[bytes] = None
    signing_required: bool = False
    streams: Sequence[StreamSpec] = ()
    ack_timeout: float = 1.0
    request_attempts: int = 5
    dialect: str = 'common'
    timesync_period_s: float = 0.0  # 0: no TIMESYNC requests


class StreamRequest:
    """State of one SET_MESSAGE_INTERVAL request: pending, sent, or a final result."""

    FINAL = ('accepted', 'denied', 'unsupported', 'failed', 'no_ack')

    def __init__(self, spec: StreamSpec):
        self.spec = spec
        self.state = 'pending'
        self.attempts = 0
        self.last_sent = -float('inf')

    @property
    def done(self) -> bool:
        return self.state in self.FINAL


class LinkLatencyEstimator:
    """
    The link's one-way latency from TIMESYNC round trips: half their median.

    ``request(now)`` returns the ts1 (ns of the link's clock) of a new request and
    remembers when it left; ``reply(ts1, now)`` takes an answer (the autopilot echoes
    ts1) and returns its round trip, or None for a ts1 this side did not send or has
    forgotten (``max_age_s``), which is counted as unmatched. The median of the last
    ``window`` round trips ignores the odd late answer (a retransmission, a stall);
    with no answer for ``max_age_s`` there is no estimate.
    """

    def __init__(self, window: int = TIMESYNC_WINDOW, max_age_s: float = TIMESYNC_MAX_AGE_S):
        self.max_age_s = max_age_s
        self._pending: Dict[int, float] = {}
        self._round_trips = deque(maxlen=window)
        self._last_reply: Optional[float] = None
        self.requests = self.replies = self.unmatched = 0

    def reset(self) -> None:
        """Forget the round trips and the requests in flight (a new connection)."""
        self._pending.clear()
        self._round_trips.clear()
        self._last_reply = None

    def request(self, now: float) -> int:
        """Return the ts1 of a request sent at ``now`` (s)."""
        self._pending = {ts1: sent for ts1, sent in self._pending.items()
                         if now - sent <= self.max_age_s}
        ts1 = max(1, int(round(now * 1e9)))
        while ts1 in self._pending:
            ts1 += 1
        self._pending[ts1] = now
        self.requests += 1
        return ts1

    def reply(self, ts1: int, now: float) -> Optional[float]:
        """Take the answer to request ``ts1`` received at ``now``; return the round trip."""
        sent = self._pending.pop(int(ts1), None)
        if sent is None or not 0.0 <= now - sent <= self.max_age_s:
            self.unmatched += 1
            return None
        round_trip = now - sent
        self._round_trips.append(round_trip)
        self._last_reply = now
        self.replies += 1
        return round_trip

    def round_trip_s(self, now: float) -> Optional[float]:
        """Return the median round trip (s), or None without a recent answer."""
        if self._last_reply is None or now - self._last_reply > self.max_age_s:
            return None
        return statistics.median(self._round_trips)

    def one_way_s(self, now: float) -> Optional[float]:
        """Return half the median round trip (s), or None without a recent answer."""
        round_trip = self.round_trip_s(now)
        return None if round_trip is None else 0.5 * round_trip

    @property
    def samples(self) -> int:
        return len(self._round_trips)


def _float32(values) -> Tuple[float, ...]:
    """Round the values as MAVLink carries them (float32): a sent field equals its echo."""
    layout = '<%df' % len(values)
    return struct.unpack(layout, struct.pack(layout, *values))


class EchoRoundTrip:
    """
    The round trip of the stream through the autopilot, from its ATTITUDE_TARGET echo.

    ``sent(key, now)`` remembers a SET_ATTITUDE_TARGET's commanded fields (the quaternion
    when the mask sends the attitude, else the body rates); ``echo(key, now)`` takes an
    ATTITUDE_TARGET's same fields and matches them to the latest message sent with equal
    fields (within ``tolerance``, as an autopilot may re-normalize the quaternion). The
    round trip is from that message's send to the echo's arrival, so it holds both link
    directions and the wait for the autopilot's next echo (up to one echo period).

    An echo is only timed when the matched message began a run of equal ones: for a
    held setpoint, sent again and again, the echo cannot tell which copy it answers, and
    timing it from the latest would understate the round trip (counted as ambiguous).
    An echo that matches nothing sent in the last ``max_age_s`` (the autopilot shaped its
    own target, as ArduPilot does, or the mask's fields are not echoed) is unmatched.
    """

    def __init__(self, window: int = TIMESYNC_WINDOW, max_age_s: float = 2.0,
                 tolerance: float = 1e-5):
        self.max_age_s = max_age_s
        self.tolerance = tolerance
        self._sent = deque(maxlen=1024)  # (send time, fields, begins a run of equal fields)
        self._round_trips = deque(maxlen=window)
        self.matched = self.ambiguous = self.unmatched = 0

    def reset(self) -> None:
        self._sent.clear()
        self._round_trips.clear()

    def _equal(self, a, b) -> bool:
        return len(a) == len(b) and all(abs(x - y) <= self.tolerance for x, y in zip(a, b))

    def sent(self, fields, now: float) -> None:
        fields = _float32(fields)
        begins_run = not self._sent or not self._equal(self._sent[-1][1], fields)
        self._sent.append((now, fields, begins_run))

    def echo(self, fields, now: float) -> Optional[float]:
        """Take an echo's fields received at ``now``; return its round trip or None."""
        while self._sent and now - self._sent[0][0] > self.max_age_s:
            self._sent.popleft()
        fields = _float32(fields)
        for sent_at, sent_fields, begins_run in reversed(self._sent):
            if self._equal(sent_fields, fields):
                if not begins_run:
                    self.ambiguous += 1
                    return None
                round_trip = now - sent_at
                self._round_trips.append(round_trip)
                self.matched += 1
                return round_trip
        self.unmatched += 1
        return None

    def round_trips(self) -> List[float]:
        """Return the last ``window`` timed round trips (s), oldest first."""
        return list(self._round_trips)


class _TcpLink(mavutil.mavtcp):
    """pymavlink's TCP client, but EOF and resets raise instead of printing."""

    def handle_eof(self):
        raise ConnectionError('TCP link closed by the autopilot (EOF)')

    def handle_disconnect(self):
        raise ConnectionError('TCP link reset by the autopilot')


@contextlib.contextmanager
def _socket_timeout(seconds: float):
    """Bound blocking connects: pymavlink's sockets take the default timeout."""
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(seconds)
    try:
        yield
    finally:
        socket.setdefaulttimeout(previous)


def _keep_timestamps_of_bad_signatures_out(mav) -> None:
    """
    Make pymavlink forget the timestamp of a message whose signature fails.

    pymavlink records a stream's timestamp before it checks the signature, so one
    forged frame with a future timestamp would make every later genuine frame of
    that stream look replayed. Here a failed check leaves the record as it was.
    """
    check = mav.check_signature

    def checked(msgbuf, src_system, src_component):
        before = dict(mav.signing.stream_timestamps)
        if check(msgbuf, src_system, src_component):
            return True
        mav.signing.stream_timestamps = before
        return False

    mav.check_signature = checked


def open_connection(settings: LinkSettings, source_system: int):
    """Open the pymavlink connection once (no retries, no sleeping)."""
    mavutil.set_dialect(settings.dialect)
    device = settings.connection
    with _socket_timeout(settings.connect_timeout):
        if device.startswith('tcp:'):
            return _TcpLink(device[4:], source_system=source_system,
                            source_component=settings.source_component, retries=0)
        return mavutil.mavlink_connection(
            device, source_system=source_system, source_component=settings.source_component,
            dialect=settings.dialect, robust_parsing=True, retries=0)


class MavlinkLink:
    """One autopilot link: see the module docstring. Call poll() and service() often."""

    def __init__(self, settings: LinkSettings, clock: Callable[[], float] = time.monotonic,
                 connect: Callable = open_connection):
        self.settings = settings
        self._clock = clock
        self._connect = connect
        self._conn = None
        self._next_attempt = clock()
        self._backoff = 0.0
        self._start = clock()
        self.counters = dict.fromkeys((
            'connects', 'link_losses', 'connect_failures', 'parse_errors',
            'ignored_other_system', 'ignored_other_component', 'signing_rejected',
            'bad_signatures', 'heartbeats_sent', 'messages_sent', 'send_errors'), 0)
        self.last_error = ''
        self.rx = RateMeter(clock())
        self.latency = LinkLatencyEstimator()
        self.timesync_answered = 0
        self._reset_session()

    # ----------------------------------------------------------------- state
    def _reset_session(self) -> None:
        """Forget everything learnt from the autopilot on the current connection."""
        fixed = self.settings.target_system and self.settings.target_component
        self.target: Optional[Tuple[int, int]] = (
            (self.settings.target_system, self.settings.target_component) if fixed else None)
        self.last_heartbeat: Optional[float] = None
        self.flight_mode = ''
        self.armed: Optional[bool] = None
        self.autopilot_type: Optional[int] = None
        self.vehicle_type: Optional[int] = None
        self._connected_at = self._clock()
        self._last_heartbeat_sent = -float('inf')
        self._last_timesync_sent = -float('inf')
        self.requests = [StreamRequest(spec) for spec in self.settings.streams]
        self.latency.reset()

    @property
    def connected(self) -> bool:
        return self._conn is not None

    @property
    def ready(self) -> bool:
        """Say whether the link is up and the target's heartbeat was seen on it."""
        return self._conn is not None and self.last_heartbeat is not None

    @property
    def mav(self):
        """Return the connection's pymavlink MAVLink object (its encoders), or None."""
        return None if self._conn is None else self._conn.mav

    def heartbeat_age(self, now: Optional[float] = None) -> Optional[float]:
        if self.last_heartbeat is None:
            return None
        return (self._clock() if now is None else now) - self.last_heartbeat

    def time_boot_ms(self) -> int:
        return int((self._clock() - self._start) * 1000.0)

    # --------------------------------------------------------- connect/close
    def _try_connect(self, now: float) -> None:
        source_system = self.settings.source_system or self.settings.target_system or 1
        try:
            conn = self._connect(self.settings, source_system)
        except Exception as error:  # noqa: BLE001 - any failure is retried later
            self.counters['connect_failures'] += 1
            self._record_error(f'connect {self.settings.connection} failed: {error}')
            self._grow_backoff()
            self._next_attempt = now + self._backoff
            return
        self._conn = conn
        self.counters['connects'] += 1
        self._setup_signing()
        self._reset_session()

    def _setup_signing(self) -> None:
        if self.settings.signing_key is None:
            return
        required = self.settings.signing_required
        self._conn.setup_signing(self.settings.signing_key, sign_outgoing=True,
                                 allow_unsigned_callback=lambda mav, msg_id: not required)
        _keep_timestamps_of_bad_signatures_out(self._conn.mav)

    def _lose_link(self, reason: str) -> None:
        """Close the connection and reconnect: at once after a link that worked, else later."""
        if self.last_heartbeat is not None:
            self.counters['link_losses'] += 1
        else:
            self._grow_backoff()
        self._record_error(f'link lost: {reason}')
        self._close_connection()
        self._reset_session()
        self._next_attempt = self._clock() + self._backoff

    def _grow_backoff(self) -> None:
        self._backoff = min(max(2.0 * self._backoff, self.settings.reconnect_min),
                            self.settings.reconnect_max)

    def _listens_on_udp(self) -> bool:
        return self.settings.connection.startswith(('udpin:', 'udp:'))

    def _close_connection(self) -> None:
        if self._conn is None:
            return
        self._collect_signing_counts()
        with contextlib.suppress(Exception):
            self._conn.close()
        self._conn = None

    def _collect_signing_counts(self) -> None:
        signing = self._conn.mav.signing
        self.counters['signing_rejected'] += signing.reject_count
        self.counters['bad_signatures'] += signing.badsig_count
        signing.reject_count = 0
        signing.badsig_count = 0

    def close(self) -> None:
        self._close_connection()

    def _record_error(self, text: str) -> None:
        self.last_error = text

    # ------------------------------------------------------------- receiving
    def poll(self) -> List:
        """Read what has arrived; return the target's messages (heartbeats included)."""
        accepted = []
        if self._conn is None:
            return accepted
        for _ in range(MAX_MESSAGES_PER_POLL):
            msg = self._read_one()
            if msg is None:
                break
            if self._accept(msg):
                accepted.append(msg)
        return accepted

    def _read_one(self):
        try:
            return self._conn.recv_msg()
        except (ConnectionError, OSError) as error:
            self._lose_link(str(error) or type(error).__name__)
        except Exception as error:  # noqa: BLE001 - malformed input must not kill the node
            self.counters['parse_errors'] += 1
            self._record_error(f'parser: {error}')
            self._discard_parser_buffer()
        return None

    def _discard_parser_buffer(self) -> None:
        with contextlib.suppress(Exception):
            self._conn.mav.buf = bytearray()
            self._conn.mav.buf_index = 0

    def _accept(self, msg) -> bool:
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            if 'signature' not in str(getattr(msg, 'reason', '')).lower():
                self.counters['parse_errors'] += 1
            return False
        if kind == 'HEARTBEAT':
            self._adopt_target(msg)
        if self.target is None:
            return False
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if system != self.target[0]:
            self.counters['ignored_other_system'] += 1
            return False
        if component != self.target[1]:
            self.counters['ignored_other_component'] += 1
            return False
        self.rx.count(kind)
        if kind == 'HEARTBEAT':
            self._track_heartbeat(msg)
        elif kind == 'COMMAND_ACK':
            self._handle_ack(msg)
        elif kind == 'TIMESYNC':
            self._handle_timesync(msg)
        return True

    def _handle_timesync(self, msg) -> None:
        """Answer the autopilot's request (tc1 = 0), or take the answer to ours."""
        now = self._clock()
        if msg.tc1 == 0:
            if self._write(self._conn.mav.timesync_encode(int(now * 1e9), msg.ts1)):
                self.timesync_answered += 1
            return
        self.latency.reply(msg.ts1, now)

    def _adopt_target(self, msg) -> None:
        if self.target is not None or not is_autopilot_heartbeat(msg):
            return
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        wanted_system = self.settings.target_system
        wanted_component = self.settings.target_component
        if (wanted_system and system != wanted_system) or (
                wanted_component and component != wanted_component):
            return
        self.target = (system, component)
        if not self.settings.source_system:
            self._conn.mav.srcSystem = system

    def _track_heartbeat(self, msg) -> None:
        self.last_heartbeat = self._clock()
        self._backoff = 0.0
        self.autopilot_type = msg.autopilot
        self.vehicle_type = msg.type
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        try:
            self.flight_mode = mavutil.mode_string_v10(msg)
        except Exception:  # noqa: BLE001 - unknown mode maps are not an error
            self.flight_mode = f'Mode({msg.custom_mode})'

    def _handle_ack(self, msg) -> None:
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        own = self._conn.mav
        if msg.target_system not in (0, own.srcSystem) or msg.target_component not in (
                0, own.srcComponent):
            return
        request = self._current_request()
        if request is None or request.state != 'sent':
            return
        result = RESULT_NAMES.get(msg.result, f'result_{msg.result}')
        if result == 'in_progress':
            return
        if result == 'temporarily_rejected':
            request.state = 'pending'
            return
        request.state = result if result in StreamRequest.FINAL else 'failed'
        if request.state != 'accepted' and request.spec.required:
            self._record_error(f'SET_MESSAGE_INTERVAL {request.spec.name}: {result}')

    # --------------------------------------------------------------- sending
    def send(self, msg) -> bool:
        """Send an encoded message if the link is ready; say whether it went out."""
        if not self.ready:
            return False
        return self._write(msg)

    def _write(self, msg) -> bool:
        try:
            self._conn.mav.send(msg)
        except (ConnectionError, OSError) as error:
            self.counters['send_errors'] += 1
            self._lose_link(f'send: {error}')
            return False
        self.counters['messages_sent'] += 1
        return True

    def service(self) -> None:
        """Connect when due, detect link loss, send the heartbeat and stream requests."""
        now = self._clock()
        if self._conn is None:
            if now >= self._next_attempt:
                self._try_connect(now)
            return
        self._check_heartbeat(now)
        if self._conn is None:
            return
        self._send_heartbeat(now)
        self._send_stream_request(now)
        self._send_timesync(now)

    def _send_timesync(self, now: float) -> None:
        period = self.settings.timesync_period_s
        if period <= 0.0 or not self.ready or now - self._last_timesync_sent < period:
            return
        self._last_timesync_sent = now
        self._write(self._conn.mav.timesync_encode(0, self.latency.request(now)))

    def _check_heartbeat(self, now: float) -> None:
        """
        Act on a missing heartbeat.

        A listening UDP socket stays open (closing it would drop the autopilot's next
        packets): the session is reset, so the target is adopted afresh. Other links
        are reopened.
        """
        last = self.last_heartbeat if self.last_heartbeat is not None else self._connected_at
        if now - last <= self.settings.heartbeat_timeout:
            return
        reason = f'no heartbeat from the autopilot for {self.settings.heartbeat_timeout:g} s'
        if not self._listens_on_udp():
            self._lose_link(reason)
            return
        if self.last_heartbeat is not None:
            self.counters['link_losses'] += 1
            self._record_error(f'link lost: {reason}')
        self._reset_session()

    def _send_heartbeat(self, now: float) -> None:
        if now - self._last_heartbeat_sent < HEARTBEAT_PERIOD_S:
            return
        if self.target is None and not self.settings.source_system:
            return  # own system id not known yet
        self._last_heartbeat_sent = now
        if self._write(encode.heartbeat_message(self._conn.mav)):
            self.counters['heartbeats_sent'] += 1

    def _current_request(self) -> Optional[StreamRequest]:
        return next((r for r in self.requests if not r.done), None)

    def _send_stream_request(self, now: float) -> None:
        request = self._current_request()
        if request is None or not self.ready:
            return
        if request.state == 'sent' and now - request.last_sent < self.settings.ack_timeout:
            return
        if request.attempts >= self.settings.request_attempts:
            request.state = 'no_ack'
            if request.spec.required:
                self._record_error(f'SET_MESSAGE_INTERVAL {request.spec.name}: no COMMAND_ACK')
            return
        command = encode.message_interval_command(
            self._conn.mav, self.target[0], self.target[1], request.spec.message_id,
            request.spec.rate_hz, confirmation=request.attempts)
        request.attempts += 1
        request.last_sent = now
        request.state = 'sent'
        self._write(command)

    # ----------------------------------------------------------- diagnostics
    def stats(self) -> Dict[str, object]:
        """Counters and state for diagnostics (cumulative over reconnects)."""
        counters = dict(self.counters)
        if self._conn is not None:
            signing = self._conn.mav.signing
            counters['signing_rejected'] += signing.reject_count
            counters['bad_signatures'] += signing.badsig_count
        counters['stream_requests'] = {r.spec.name: r.state for r in self.requests}
        counters['timesync_requests'] = self.latency.requests
        counters['timesync_replies'] = self.latency.replies
        counters['timesync_unmatched'] = self.latency.unmatched
        counters['timesync_answered'] = self.timesync_answered
        return counters
