"""
Recorded flights as time series in the core frame, from a PX4 ULog or a rosbag2 bag.

``load_log(path)`` reads a ULog (pyulog) or a bag directory / .mcap / .db3 (rosbags) and
returns a ``FlightLog`` in the core frame (NED/FRD, Z-Y-X Euler, ``flmpc_ros.ros.frames``):

- ULog: ``vehicle_attitude`` (q, w-x-y-z NED/FRD), ``vehicle_angular_velocity`` (xyz, FRD)
  or, in older logs, the attitude's rollspeed/pitchspeed/yawspeed; where present
  ``vehicle_attitude_setpoint`` (q_d, else roll/pitch/yaw_body), ``vehicle_rates_setpoint``
  and ``vehicle_torque_setpoint`` (xyz, normalized to [-1, 1]; older logs:
  ``actuator_controls_0`` control[0..2]). Times are ``timestamp_sample`` where the topic
  has it, else ``timestamp``, from the log's start.
- bag: the state from ``state/imu`` (else ``autopilot/imu``, else ``sim/true_imu``; or a
  topic named by ``state_topic``), setpoints from ``setpoint/euler`` or
  ``setpoint/attitude``, the applied torque from ``command/torque`` (N*m, FLU); every
  topic matched by its name's end, so a namespaced bag reads as well. Times are the
  header stamps, from the first state's.

Every stream is cleaned the same way, each problem counted in ``FlightLog.issues``, never
raised: non-finite samples and non-unit quaternions are dropped, samples out of time
order sorted, duplicate timestamps dropped (the first kept), quaternion sign flips
(q and -q are one attitude) counted and made continuous, and gaps longer than
``DROPOUT_FACTOR`` median periods listed as dropouts. A log without a usable attitude
and rate stream is a ``LogError``, with a message that names what is missing.
"""

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from flmpc_ros.ros import frames
import numpy as np

US_PER_S = 1e6
NS_PER_S = 1e9
DROPOUT_FACTOR = 5.0        # a gap longer than this many median periods is a dropout
QUATERNION_NORM_TOLERANCE = frames.QUATERNION_NORM_TOLERANCE
ULOG_SUFFIXES = ('.ulg', '.ulog')


class LogError(Exception):
    """The log cannot be replayed; the message says why."""


@dataclass
class Stream:
    """One cleaned time series: ``t`` (s, increasing, unique) and ``values`` (n, k)."""

    name: str
    t: np.ndarray
    values: np.ndarray
    dropouts: list = field(default_factory=list)    # (t_start, gap_s) of each dropout

    def __len__(self):
        """Return the sample count."""
        return len(self.t)

    def median_period(self) -> float:
        """Return the median sample period (s), NaN with fewer than two samples."""
        return float(np.median(np.diff(self.t))) if len(self.t) > 1 else float('nan')

    def latest_before(self, t, strict: bool = False, max_age: float = np.inf):
        """Return the index of the last sample at (``strict``: before) each t, -1 if none."""
        index = np.searchsorted(self.t, t, side='left' if strict else 'right') - 1
        index = np.asarray(index)
        old = (index >= 0) & (np.asarray(t) - self.t[np.clip(index, 0, None)] > max_age)
        return np.where(old, -1, index)

    def interpolate(self, t, max_gap: float) -> np.ndarray:
        """Return the values linearly interpolated at each t; NaN where the samples are too far."""
        t = np.asarray(t, dtype=float)
        out = np.full((t.size, self.values.shape[1]), np.nan)
        if len(self.t) == 0:
            return out
        right = np.clip(np.searchsorted(self.t, t, side='left'), 0, len(self.t) - 1)
        left = np.clip(right - 1, 0, None)
        exact = self.t[right] == t
        bracket = (self.t[left] <= t) & (t <= self.t[right]) & \
            (self.t[right] - self.t[left] <= max_gap)
        span = np.where(self.t[right] > self.t[left], self.t[right] - self.t[left], 1.0)
        weight = ((t - self.t[left]) / span)[:, None]
        inside = (1.0 - weight) * self.values[left] + weight * self.values[right]
        out[bracket] = inside[bracket]
        out[exact] = self.values[right[exact]]
        return out


class Issues:
    """What cleaning found, per stream and problem: counts and first examples."""

    def __init__(self):
        self.counts = Counter()
        self.notes = []

    def count(self, what: str, number: int = 1):
        """Add ``number`` to the count of ``what`` (nothing for 0)."""
        if number:
            self.counts[what] += int(number)

    def note(self, text: str):
        """Keep a message for the report."""
        self.notes.append(text)

    def lines(self) -> list:
        """Return one line per count, then the notes."""
        return [f'{what}: {number}' for what, number in sorted(self.counts.items())] + \
            list(self.notes)


@dataclass
class FlightLog:
    """
    One flight in the core frame.

    ``attitude``: Euler (phi, theta, psi) rad, roll and yaw unwrapped; ``rates``: body
    FRD rad/s; ``attitude_setpoint`` (Euler, yaw unwrapped like the attitude),
    ``rate_setpoint`` (FRD) and ``torque`` (FRD; normalized to [-1, 1] if
    ``torque_normalized``, else N*m) where the log has them, else None.
    """

    source: str
    kind: str
    attitude: Stream
    rates: Stream
    attitude_setpoint: Optional[Stream]
    rate_setpoint: Optional[Stream]
    torque: Optional[Stream]
    torque_normalized: bool
    topics: dict
    issues: Issues
    duration_s: float = 0.0


def clean(name: str, t, values, issues: Issues, quaternion_w_first: Optional[bool] = None):
    """
    Return a ``Stream`` of the good samples of (t, values), counting what was dropped.

    ``quaternion_w_first``: None for plain values; True (w, x, y, z) or False (x, y, z, w)
    for a quaternion, which must also be unit (within frames' tolerance); its sign is
    made continuous (q and -q are the same attitude).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    good = np.isfinite(t) & np.all(np.isfinite(values), axis=1)
    issues.count(f'{name}: non-finite samples dropped', np.count_nonzero(~good))
    if quaternion_w_first is not None and values.size:
        norm = np.linalg.norm(values, axis=1)
        unit = np.abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE
        issues.count(f'{name}: non-unit quaternions dropped', np.count_nonzero(good & ~unit))
        good &= unit
    t, values = t[good], values[good]
    if np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        issues.count(f'{name}: samples out of time order (sorted)',
                     np.count_nonzero(order != np.arange(len(t))))
        t, values = t[order], values[order]
    if len(t) > 1:
        fresh = np.concatenate(([True], np.diff(t) > 0))
        issues.count(f'{name}: duplicate timestamps dropped', np.count_nonzero(~fresh))
        t, values = t[fresh], values[fresh]
    if quaternion_w_first is not None and len(t):
        values = values / np.linalg.norm(values, axis=1, keepdims=True)
        flips = np.sum(values[1:] * values[:-1], axis=1) < 0.0
        issues.count(f'{name}: quaternion sign flips (same attitude, made continuous)',
                     np.count_nonzero(flips))
        sign = np.concatenate(([1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)))
        values = values * sign[:, None]
    stream = Stream(name, t, values)
    if len(t) > 2:
        gaps = np.diff(t)
        limit = DROPOUT_FACTOR * np.median(gaps)
        stream.dropouts = [(float(t[i]), float(gaps[i])) for i in np.flatnonzero(gaps > limit)]
        issues.count(f'{name}: dropouts (gap > {DROPOUT_FACTOR:g} periods)',
                     len(stream.dropouts))
    return stream


def _euler_stream(stream: Stream, convert) -> Stream:
    """Convert a quaternion stream to Euler with ``convert``; roll and yaw unwrapped."""
    euler = np.array([convert(q) for q in stream.values]).reshape(-1, 3)
    if len(euler):
        euler[:, 0] = np.unwrap(euler[:, 0])
        euler[:, 2] = np.unwrap(euler[:, 2])
    return Stream(stream.name, stream.t, euler, stream.dropouts)


def _follow_yaw(setpoint: Optional[Stream], attitude: Stream):
    """Unwrap the setpoint's yaw and move it by whole turns next to the attitude's."""
    if setpoint is None or not len(setpoint) or not len(attitude):
        return
    setpoint.values[:, 2] = np.unwrap(setpoint.values[:, 2])
    index = np.clip(np.searchsorted(attitude.t, setpoint.t), 0, len(attitude) - 1)
    turns = np.round((attitude.values[index, 2] - setpoint.values[:, 2]) / (2.0 * np.pi))
    setpoint.values[:, 2] += 2.0 * np.pi * turns


def load_log(path, state_topic: Optional[str] = None) -> FlightLog:
    """Read a ULog or a bag into a ``FlightLog``; LogError if it cannot be replayed."""
    path = Path(path)
    if not path.exists():
        raise LogError(f'{path}: no such file or directory')
    if path.is_file() and path.suffix.lower() in ULOG_SUFFIXES:
        log = _load_ulog(path)
    else:
        log = _load_bag(path, state_topic)
    if len(log.attitude) < 2 or len(log.rates) < 2:
        raise LogError(f'{path}: fewer than two usable attitude and rate samples '
                       f'({len(log.attitude)} attitude, {len(log.rates)} rates) after '
                       f'cleaning: {"; ".join(log.issues.lines()) or "no samples"}')
    _follow_yaw(log.attitude_setpoint, log.attitude)
    log.duration_s = float(log.attitude.t[-1] - log.attitude.t[0])
    return log


# ----- PX4 ULog -----------------------------------------------------------------------

ULOG_TOPICS = ('vehicle_attitude', 'vehicle_angular_velocity', 'vehicle_attitude_setpoint',
               'vehicle_rates_setpoint', 'vehicle_torque_setpoint', 'actuator_controls_0')


def _ulog_topic(ulog, name):
    """Return the first instance (lowest multi_id) of a ULog topic, or None."""
    instances = [d for d in ulog.data_list if d.name == name]
    return min(instances, key=lambda d: d.multi_id) if instances else None


def _columns(data, names):
    if not all(n in data.data for n in names):
        return None
    return np.column_stack([np.asarray(data.data[n], dtype=float) for n in names])


def _times(data, start_us: int) -> np.ndarray:
    key = 'timestamp_sample' if 'timestamp_sample' in data.data else 'timestamp'
    return (np.asarray(data.data[key], dtype=float) - start_us) / US_PER_S


def _load_ulog(path: Path) -> FlightLog:
    try:
        from pyulog import ULog
        ulog = ULog(str(path), list(ULOG_TOPICS))
    except Exception as error:  # noqa: BLE001 - pyulog raises many kinds on a bad file
        raise LogError(f'{path}: not a readable ULog ({type(error).__name__}: {error})') \
            from None
    issues, used = Issues(), {}
    start = ulog.start_timestamp
    attitude_data = _ulog_topic(ulog, 'vehicle_attitude')
    if attitude_data is None:
        raise LogError(f'{path}: no vehicle_attitude topic in the log')
    q = _columns(attitude_data, [f'q[{i}]' for i in range(4)])
    if q is None:
        raise LogError(f'{path}: vehicle_attitude has no q[0..3] fields')
    attitude = _euler_stream(clean('vehicle_attitude', _times(attitude_data, start), q,
                                   issues, quaternion_w_first=True),
                             frames.mavlink_quaternion_to_core_euler)
    used['attitude'] = 'vehicle_attitude'
    rates_data = _ulog_topic(ulog, 'vehicle_angular_velocity')
    if rates_data is not None and _columns(rates_data, ['xyz[0]', 'xyz[1]', 'xyz[2]']) is not None:
        rates = clean('vehicle_angular_velocity', _times(rates_data, start),
                      _columns(rates_data, ['xyz[0]', 'xyz[1]', 'xyz[2]']), issues)
        used['rates'] = 'vehicle_angular_velocity'
    else:
        legacy = _columns(attitude_data, ['rollspeed', 'pitchspeed', 'yawspeed'])
        if legacy is None:
            raise LogError(f'{path}: no body rates (neither vehicle_angular_velocity nor '
                           'vehicle_attitude rollspeed/pitchspeed/yawspeed)')
        rates = clean('vehicle_attitude rates', _times(attitude_data, start), legacy, issues)
        used['rates'] = 'vehicle_attitude rollspeed/pitchspeed/yawspeed'
    setpoint = _ulog_attitude_setpoint(ulog, start, issues, used)
    rate_setpoint = None
    rates_sp_data = _ulog_topic(ulog, 'vehicle_rates_setpoint')
    if rates_sp_data is not None and _columns(rates_sp_data, ['roll', 'pitch', 'yaw']) is not None:
        rate_setpoint = clean('vehicle_rates_setpoint', _times(rates_sp_data, start),
                              _columns(rates_sp_data, ['roll', 'pitch', 'yaw']), issues)
        used['rate_setpoint'] = 'vehicle_rates_setpoint'
    torque = None
    for name, fields in (('vehicle_torque_setpoint', ['xyz[0]', 'xyz[1]', 'xyz[2]']),
                         ('actuator_controls_0', ['control[0]', 'control[1]', 'control[2]'])):
        data = _ulog_topic(ulog, name)
        if data is not None and _columns(data, fields) is not None:
            torque = clean(name, _times(data, start), _columns(data, fields), issues)
            used['torque'] = f'{name} (normalized)'
            break
    return FlightLog(str(path), 'ulog', attitude, rates, setpoint, rate_setpoint, torque,
                     True, used, issues)


def _ulog_attitude_setpoint(ulog, start, issues, used) -> Optional[Stream]:
    data = _ulog_topic(ulog, 'vehicle_attitude_setpoint')
    if data is None:
        return None
    q = _columns(data, [f'q_d[{i}]' for i in range(4)])
    if q is not None:
        used['attitude_setpoint'] = 'vehicle_attitude_setpoint q_d'
        return _euler_stream(clean('vehicle_attitude_setpoint', _times(data, start), q, issues,
                                   quaternion_w_first=True),
                             frames.mavlink_quaternion_to_core_euler)
    euler = _columns(data, ['roll_body', 'pitch_body', 'yaw_body'])
    if euler is None:
        return None
    used['attitude_setpoint'] = 'vehicle_attitude_setpoint roll/pitch/yaw_body'
    return clean('vehicle_attitude_setpoint', _times(data, start), euler, issues)


# ----- rosbag2 ------------------------------------------------------------------------

BAG_STATE_TOPICS = ('state/imu', 'autopilot/imu', 'sim/true_imu')


def _match(names, wanted: str) -> Optional[str]:
    """Return the topic among ``names`` whose name ends with ``/wanted``, or None."""
    hits = sorted(n for n in names if n == wanted or n.endswith('/' + wanted.lstrip('/')))
    return hits[0] if hits else None


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec / NS_PER_S


def _load_bag(path: Path, state_topic: Optional[str]) -> FlightLog:
    from flmpc_ros.ros.bag import read_messages
    try:
        from rosbags.highlevel import AnyReader
        with AnyReader([path]) as reader:
            names = {c.topic: c.msgtype for c in reader.connections}
    except Exception as error:  # noqa: BLE001 - rosbags raises many kinds on a bad bag
        raise LogError(f'{path}: neither a ULog ({"/".join(ULOG_SUFFIXES)}) nor a readable '
                       f'rosbag2 bag ({type(error).__name__}: {error})') from None
    state = _match(names, state_topic) if state_topic else next(
        (hit for hit in (_match(names, n) for n in BAG_STATE_TOPICS) if hit), None)
    if state is None or names[state] != 'sensor_msgs/msg/Imu':
        raise LogError(f'{path}: no sensor_msgs/Imu state topic '
                       f'({state_topic or " or ".join(BAG_STATE_TOPICS)}); it has '
                       f'{", ".join(sorted(names)) or "no topics"}')
    wanted = {'state': state, 'setpoint_euler': _match(names, 'setpoint/euler'),
              'setpoint_attitude': _match(names, 'setpoint/attitude'),
              'torque': _match(names, 'command/torque')}
    samples = {key: ([], []) for key in ('q', 'w', 'sp', 'spq', 'torque')}
    issues = Issues()
    for topic, _, msg in read_messages(path, {n for n in wanted.values() if n}):
        t = _stamp_s(msg)
        if topic == state:
            o, w = msg.orientation, msg.angular_velocity
            _append(samples['q'], t, (o.x, o.y, o.z, o.w))
            _append(samples['w'], t, (w.x, w.y, w.z))
        elif topic == wanted['setpoint_euler']:
            _append(samples['sp'], t, (msg.vector.x, msg.vector.y, msg.vector.z))
        elif topic == wanted['setpoint_attitude']:
            q = msg.quaternion
            _append(samples['spq'], t, (q.x, q.y, q.z, q.w))
        elif topic == wanted['torque']:
            u = msg.wrench.torque
            _append(samples['torque'], t, frames.body_flu_to_frd((u.x, u.y, u.z)))
    if not samples['q'][0]:
        raise LogError(f'{path}: {state} has no messages')
    start = min(samples['q'][0])
    used = {'attitude': state, 'rates': state}
    attitude = _euler_stream(clean(state, _rel(samples['q'][0], start), samples['q'][1],
                                   issues, quaternion_w_first=False),
                             frames.ros_quaternion_to_core_euler)
    rates = clean(f'{state} rates', _rel(samples['w'][0], start),
                  [frames.body_flu_to_frd(w) for w in samples['w'][1]], issues)
    setpoint = None
    if samples['sp'][0]:
        raw = clean(wanted['setpoint_euler'], _rel(samples['sp'][0], start), samples['sp'][1],
                    issues)
        setpoint = Stream(raw.name, raw.t, np.array(
            [frames.ros_rpy_to_core_euler(v) for v in raw.values]).reshape(-1, 3), raw.dropouts)
        used['attitude_setpoint'] = wanted['setpoint_euler']
    elif samples['spq'][0]:
        setpoint = _euler_stream(clean(wanted['setpoint_attitude'], _rel(samples['spq'][0], start),
                                       samples['spq'][1], issues, quaternion_w_first=False),
                                 frames.ros_quaternion_to_core_euler)
        used['attitude_setpoint'] = wanted['setpoint_attitude']
    torque = None
    if samples['torque'][0]:
        torque = clean(wanted['torque'], _rel(samples['torque'][0], start),
                       samples['torque'][1], issues)
        used['torque'] = f'{wanted["torque"]} (N*m)'
    return FlightLog(str(path), 'bag', attitude, rates, setpoint, None, torque, False, used,
                     issues)


def _append(columns, t, values):
    columns[0].append(t)
    columns[1].append(tuple(float(v) for v in values))


def _rel(times, start) -> np.ndarray:
    return np.asarray(times, dtype=float) - start
