"""
flmpc-replay: reading PX4 ULogs and bags, cleaning them, and replaying a controller.

The ULogs are written here byte by byte from the format's specification (a header,
'F' formats, 'A' subscriptions, 'D' data; docs.px4.io "ULog File Format"), so pyulog
reads a file this test did not build with pyulog. The flight in them is the rigid body
integrated by scipy's solve_ivp in quaternions (I w' = tau - w x I w, q' = q (0, w) / 2),
independent of the package's Euler-angle model: the model's one-step prediction from
each logged state with the logged torque must land on the next logged state.
"""

import math
from pathlib import Path
import struct

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.replay import cli, engine
from flmpc_ros.replay.logs import load_log, LogError
from flmpc_ros.ros import bag, frames
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

SHARED_LOG = Path(__file__).resolve().parents[3] / '..' / 'shared' / 'data' / \
    'px4_sitl_torque_setpoints.ulg'
START_US = 1_000_000
INERTIA = load_quadrotor_params().inertia
TORQUE_SCALE = 1.0          # N*m per unit of normalized torque in these logs


# ----- a ULog writer, from the format's specification ------------------------------------

FORMATS = {'uint64_t': 'Q', 'float': 'f', 'uint8_t': 'B'}


def _message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack('<HB', len(payload), kind[0]) + payload


def write_ulog(path: Path, topics: dict):
    """
    Write a ULog file of the given topics.

    ``topics`` maps a name to (fields, rows); fields are (type, name) pairs, arrays
    (type, name, count); rows are tuples of the flattened values.
    """
    out = bytearray(b'ULog\x01\x12\x35' + bytes([1]) + struct.pack('<Q', START_US))
    out += _message(b'B', bytes(16) + bytes(24))     # flag bits: no flags, no appendix
    layouts = {}
    for name, (fields, _) in topics.items():
        parts, layout = [], '<'
        for field in fields:
            kind, field_name = field[0], field[1]
            count = field[2] if len(field) > 2 else 0
            parts.append(f'{kind}[{count}] {field_name}' if count else f'{kind} {field_name}')
            layout += FORMATS[kind] * (count or 1)
        layouts[name] = layout
        out += _message(b'F', f'{name}:{";".join(parts)};'.encode())
    for msg_id, name in enumerate(topics):
        out += _message(b'A', struct.pack('<BH', 0, msg_id) + name.encode())
    for msg_id, (name, (_, rows)) in enumerate(topics.items()):
        for row in rows:
            out += _message(b'D', struct.pack('<H', msg_id) + struct.pack(layouts[name], *row))
    path.write_bytes(bytes(out))
    return path


# ----- a flight, integrated independently --------------------------------------------------

def normalized_torque(t):
    """Return the logged (normalized) torque setpoint: a smooth excitation on every axis."""
    return 0.01 * np.array([math.sin(4.0 * t), math.cos(3.0 * t) - 0.5, math.sin(2.0 * t + 1.0)])


def rigid_body(_, y, torque):
    q, w = y[:4], y[4:]          # q = (w, x, y, z) body FRD -> NED; w body rates FRD
    qw, qx, qy, qz = q
    p, r_q, r = w
    q_dot = 0.5 * np.array([-qx * p - qy * r_q - qz * r, qw * p + qy * r - qz * r_q,
                            qw * r_q - qx * r + qz * p, qw * r + qx * r_q - qy * p])
    w_dot = (torque - np.cross(w, INERTIA * w)) / INERTIA
    return np.concatenate((q_dot, w_dot))


def fly(duration=3.0, torque_period=0.005):
    """Return (times, quaternions w-x-y-z, rates FRD, normalized torque) every torque_period."""
    y = np.concatenate((Rotation.from_euler('ZYX', [0.3, 0.1, -0.05]).as_quat()[[3, 0, 1, 2]],
                        [0.2, -0.1, 0.05]))
    times = np.arange(0.0, duration + 1e-9, torque_period)
    states, torques = [y], []
    for t0, t1 in zip(times[:-1], times[1:]):
        torque = normalized_torque(t0)
        torques.append(torque)
        y = solve_ivp(rigid_body, (t0, t1), y, args=(torque * TORQUE_SCALE,), rtol=1e-11,
                      atol=1e-12, method='DOP853').y[:, -1]
        states.append(y)
    torques.append(normalized_torque(times[-1]))
    states = np.array(states)
    return times, states[:, :4], states[:, 4:], np.array(torques)


def px4_topics(times, quaternions, rates, torques, attitude_every=2):
    """Return the four PX4 topics of a flight: attitude at half the rate of the others."""
    stamp = [int(round(t * 1e6)) + START_US for t in times]
    attitude_rows = [(stamp[i], *quaternions[i]) for i in range(0, len(times), attitude_every)]
    setpoint_rows = [(stamp[i], *quaternions[i]) for i in range(0, len(times), 4)]
    return {
        'vehicle_attitude': ([('uint64_t', 'timestamp'), ('float', 'q', 4)], attitude_rows),
        'vehicle_angular_velocity': ([('uint64_t', 'timestamp'), ('float', 'xyz', 3)],
                                     [(stamp[i], *rates[i]) for i in range(len(times))]),
        'vehicle_torque_setpoint': ([('uint64_t', 'timestamp'), ('float', 'xyz', 3)],
                                    [(stamp[i], *torques[i]) for i in range(len(times))]),
        'vehicle_attitude_setpoint': ([('uint64_t', 'timestamp'), ('float', 'q_d', 4)],
                                      setpoint_rows),
    }


@pytest.fixture(scope='module')
def flight():
    return fly()


@pytest.fixture(scope='module')
def settings():
    return load_controller_settings()


# ----- frames: PX4 quaternion <-> core Euler -----------------------------------------------

def test_mavlink_quaternion_to_core_euler_both_ways():
    rng = np.random.default_rng(5)
    for _ in range(25):
        euler = np.array([rng.uniform(-3.0, 3.0), rng.uniform(-1.4, 1.4), rng.uniform(-3.0, 3.0)])
        q = frames.core_euler_to_mavlink_quaternion(euler)
        np.testing.assert_allclose(frames.mavlink_quaternion_to_core_euler(q), euler, atol=1e-12)
        np.testing.assert_allclose(frames.mavlink_quaternion_to_core_euler(-q), euler, atol=1e-12)
        # the rotation matrix of (w, x, y, z), written out, is Rz(psi) Ry(theta) Rx(phi)
        w, x, y, z = q
        matrix = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                           [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                           [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        phi, theta, psi = euler
        rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                       [0, 0, 1]])
        ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0],
                       [-math.sin(theta), 0, math.cos(theta)]])
        rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)],
                       [0, math.sin(phi), math.cos(phi)]])
        np.testing.assert_allclose(matrix, rz @ ry @ rx, atol=1e-12)
    with pytest.raises(ValueError, match='norm'):
        frames.mavlink_quaternion_to_core_euler([0.0, 0.0, 0.0, 0.0])


# ----- reading a ULog ----------------------------------------------------------------------

def test_ulog_reads_in_the_core_frame_at_the_log_times(tmp_path, flight):
    times, quaternions, rates, torques = flight
    log = load_log(write_ulog(tmp_path / 'flight.ulg', px4_topics(*flight)))
    assert log.kind == 'ulog' and log.torque_normalized
    assert dict(log.issues.counts) == {}
    np.testing.assert_allclose(log.attitude.t, times[::2], atol=1e-9)
    expected = Rotation.from_quat(quaternions[::2][:, [1, 2, 3, 0]]).as_euler('ZYX')[:, ::-1]
    np.testing.assert_allclose(log.attitude.values, expected, atol=1e-6)   # float32 in the log
    np.testing.assert_allclose(log.rates.values, rates, atol=1e-6)
    np.testing.assert_allclose(log.torque.values, torques, atol=1e-8)
    assert len(log.attitude_setpoint) == len(times[::4])


def test_one_step_prediction_of_the_model_lands_on_the_next_logged_state(tmp_path, flight):
    path = write_ulog(tmp_path / 'flight.ulg', px4_topics(*flight))
    log = load_log(path)
    prediction = engine.one_step_prediction(log, load_quadrotor_params(),
                                            np.full(3, TORQUE_SCALE))
    assert prediction['available'] and len(prediction['errors']) == len(log.attitude) - 1
    # float32 storage and RK4 at 1 ms are all that separate the two
    assert np.max(np.abs(prediction['errors'][:, :3])) < 2e-6
    assert np.max(np.abs(prediction['errors'][:, 3:])) < 2e-5


def test_replay_seeds_with_the_applied_torque_and_reports(tmp_path, flight, capsys):
    path = write_ulog(tmp_path / 'flight.ulg', px4_topics(*flight))
    out = tmp_path / 'out'
    assert cli.main([str(path), '--out', str(out), '--torque-max-nm', str(TORQUE_SCALE)]) == 0
    text = capsys.readouterr().out
    assert 'memory: seeded with the applied torque' in text
    assert 'one-step prediction error (' in text
    for name in ('replay.png', 'prediction_error.png', 'metrics.json', 'replay.csv',
                 'report.txt'):
        assert (out / name).is_file(), name
    import json
    (figures,) = json.loads((out / 'metrics.json').read_text())['flight'].values()
    assert figures['steps_run'] == figures['steps'] == len(flight[0][::2])
    assert set(figures['step_time_ms']) == {'mean', 'median', 'p99', 'max'}
    assert figures['torque_vs_logged']['steps'] == figures['steps']


def test_no_torque_in_the_log_resets_the_memory_before_every_step(tmp_path, flight, capsys):
    topics = px4_topics(*flight)
    del topics['vehicle_torque_setpoint']
    path = write_ulog(tmp_path / 'flight.ulg', topics)
    assert cli.main([str(path), '--out', str(tmp_path / 'out'), '--no-plots']) == 0
    text = capsys.readouterr().out
    assert 'memory: reset before every step (no applied torque in the log)' in text
    assert 'one-step prediction error: not computed (the log has no applied torque)' in text
    assert cli.main([str(path), '--out', str(tmp_path / 'o2'), '--memory', 'seed']) == 2


def test_older_logs_rates_in_the_attitude_and_actuator_controls(tmp_path, flight):
    times, quaternions, rates, torques = flight
    stamp = [int(round(t * 1e6)) + START_US for t in times]
    topics = {
        'vehicle_attitude': ([('uint64_t', 'timestamp'), ('float', 'rollspeed'),
                              ('float', 'pitchspeed'), ('float', 'yawspeed'), ('float', 'q', 4)],
                             [(stamp[i], *rates[i], *quaternions[i]) for i in range(len(times))]),
        'actuator_controls_0': ([('uint64_t', 'timestamp'), ('float', 'control', 8)],
                                [(stamp[i], *torques[i], 0.5, 0, 0, 0, 0)
                                 for i in range(len(times))]),
    }
    log = load_log(write_ulog(tmp_path / 'old.ulg', topics))
    assert log.topics['rates'] == 'vehicle_attitude rollspeed/pitchspeed/yawspeed'
    assert log.topics['torque'] == 'actuator_controls_0 (normalized)'
    np.testing.assert_allclose(log.rates.values, rates, atol=1e-6)
    np.testing.assert_allclose(log.torque.values, torques, atol=1e-8)


# ----- malformed logs: a counted skip or a clear message, never a crash ----------------------

def _damaged(flight, damage):
    topics = px4_topics(*flight)
    fields, rows = topics['vehicle_attitude']
    topics['vehicle_attitude'] = (fields, damage(list(rows)))
    return topics


def test_nan_samples_are_dropped_and_counted(tmp_path, flight):
    def damage(rows):
        rows[10] = (rows[10][0], math.nan, *rows[10][2:])
        return rows
    log = load_log(write_ulog(tmp_path / 'nan.ulg', _damaged(flight, damage)))
    assert log.issues.counts['vehicle_attitude: non-finite samples dropped'] == 1
    assert len(log.attitude) == len(flight[0][::2]) - 1


def test_duplicate_timestamps_keep_the_first(tmp_path, flight):
    def damage(rows):
        rows.insert(21, (rows[20][0], *rows[30][1:]))
        return rows
    log = load_log(write_ulog(tmp_path / 'dup.ulg', _damaged(flight, damage)))
    assert log.issues.counts['vehicle_attitude: duplicate timestamps dropped'] == 1
    expected = frames.mavlink_quaternion_to_core_euler(flight[1][40])
    np.testing.assert_allclose(log.attitude.values[20], expected, atol=1e-6)


def test_quaternion_sign_flips_are_the_same_attitude(tmp_path, flight):
    def damage(rows):
        for i in (50, 51, 52):
            rows[i] = (rows[i][0], *(-np.array(rows[i][1:])))
        return rows
    clean = load_log(write_ulog(tmp_path / 'clean.ulg', px4_topics(*flight)))
    log = load_log(write_ulog(tmp_path / 'flip.ulg', _damaged(flight, damage)))
    assert log.issues.counts[
        'vehicle_attitude: quaternion sign flips (same attitude, made continuous)'] == 2
    np.testing.assert_allclose(log.attitude.values, clean.attitude.values, atol=1e-12)


def test_samples_out_of_order_are_sorted(tmp_path, flight):
    def damage(rows):
        rows[5], rows[6] = rows[6], rows[5]
        return rows
    clean = load_log(write_ulog(tmp_path / 'clean.ulg', px4_topics(*flight)))
    log = load_log(write_ulog(tmp_path / 'order.ulg', _damaged(flight, damage)))
    assert log.issues.counts['vehicle_attitude: samples out of time order (sorted)'] == 2
    np.testing.assert_allclose(log.attitude.values, clean.attitude.values, atol=1e-12)


def test_a_dropout_is_listed_resets_the_controller_and_is_left_out_of_the_prediction(
        tmp_path, flight, settings):
    def damage(rows):
        return rows[:100] + rows[150:]          # 0.5 s of attitude missing
    log = load_log(write_ulog(tmp_path / 'gap.ulg', _damaged(flight, damage)))
    assert log.issues.counts['vehicle_attitude: dropouts (gap > 5 periods)'] == 1
    assert log.attitude.dropouts[0][1] == pytest.approx(0.51, abs=1e-6)
    result = engine.replay_open_loop(log, make_controller('flmpc', settings,
                                                          load_quadrotor_params()),
                                     settings, load_quadrotor_params(), np.ones(3))
    assert result.skips['steps after a dropout (memory reset)'] == 1
    assert result.prediction['skipped']['intervals across a dropout'] == 1
    assert np.all(np.isfinite(result.torque[result.ok]))


def test_rates_missing_at_an_attitude_sample_are_a_counted_skip(tmp_path, flight, settings):
    topics = px4_topics(*flight)
    fields, rows = topics['vehicle_angular_velocity']
    topics['vehicle_angular_velocity'] = (fields, rows[:200] + rows[260:])
    log = load_log(write_ulog(tmp_path / 'rates.ulg', topics))
    result = engine.replay_open_loop(log, make_controller('flmpc', settings,
                                                          load_quadrotor_params()),
                                     settings, load_quadrotor_params(), np.ones(3))
    # the attitude samples strictly inside the gap between the rates at 0.995 s and 1.3 s
    last_before, first_after = (rows[199][0] - START_US) / 1e6, (rows[260][0] - START_US) / 1e6
    inside = np.count_nonzero((log.attitude.t > last_before) & (log.attitude.t < first_after))
    assert inside == 30
    assert result.skips['no body rates within reach of the attitude sample'] == inside


def test_zero_setpoint_quaternions_are_dropped_as_non_unit(tmp_path, flight):
    topics = px4_topics(*flight)
    fields, rows = topics['vehicle_attitude_setpoint']
    topics['vehicle_attitude_setpoint'] = (fields, [(rows[0][0], 0.0, 0.0, 0.0, 0.0)] + rows[1:])
    log = load_log(write_ulog(tmp_path / 'zero.ulg', topics))
    assert log.issues.counts['vehicle_attitude_setpoint: non-unit quaternions dropped'] == 1


def test_unreadable_logs_give_a_clear_message(tmp_path, flight, capsys):
    garbage = tmp_path / 'garbage.ulg'
    garbage.write_bytes(b'not a log at all')
    with pytest.raises(LogError, match='not a readable ULog'):
        load_log(garbage)
    with pytest.raises(LogError, match='no such file'):
        load_log(tmp_path / 'missing.ulg')
    topics = px4_topics(*flight)
    del topics['vehicle_attitude']
    with pytest.raises(LogError, match='no vehicle_attitude'):
        load_log(write_ulog(tmp_path / 'noatt.ulg', topics))
    with pytest.raises(LogError, match='rosbag2'):
        load_log(tmp_path)          # a directory that is no bag
    assert cli.main([str(garbage)]) == 2
    assert 'flmpc-replay: error:' in capsys.readouterr().err


def test_a_log_of_nothing_but_nan_is_refused_with_the_counts(tmp_path, flight):
    def damage(rows):
        return [(row[0], math.nan, math.nan, math.nan, math.nan) for row in rows]
    with pytest.raises(LogError, match='non-finite samples dropped'):
        load_log(write_ulog(tmp_path / 'allnan.ulg', _damaged(flight, damage)))


# ----- bags --------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory, settings):
    """Write an in-process closed loop (case 2, 1.5 s) as a bag, as flmpc-reproduce --bag."""
    from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
    from flmpc_ros.sim.simulation import run_closed_loop
    quad = load_quadrotor_params()
    scenario = load_scenario(builtin_scenario_path(2))
    scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': 1.5})
    trace = run_closed_loop(scenario, make_controller('flmpc', settings, quad), quad,
                            settings['ts'])
    path = tmp_path_factory.mktemp('bags') / 'case2'
    bag.write_trace_bag(trace, path)
    return path, trace


def test_bag_of_a_simulated_run_reads_back_and_the_model_predicts_it_exactly(sim_bag):
    path, trace = sim_bag
    log = load_log(path)
    assert log.kind == 'bag' and not log.torque_normalized
    np.testing.assert_allclose(log.torque.values, trace.torque_command, atol=1e-15)
    np.testing.assert_allclose(log.rates.values, trace.measured[:, 3:], atol=1e-12)
    prediction = engine.one_step_prediction(log, load_quadrotor_params(), np.ones(3))
    # the plant of the run, its torque and its sampling: only rounding is left
    assert np.max(np.abs(prediction['errors'])) < 1e-9


def test_seeded_replay_of_a_controller_on_its_own_run_reproduces_its_torque(sim_bag, settings):
    """Seeded, the controller builds on the input it really applied; reset, it cannot."""
    path, trace = sim_bag
    log = load_log(path)
    quad = load_quadrotor_params()
    seeded = engine.replay_open_loop(log, make_controller('flmpc', settings, quad), settings,
                                     quad, np.ones(3), seed=True)
    reset = engine.replay_open_loop(log, make_controller('flmpc', settings, quad), settings,
                                    quad, np.ones(3), seed=False)
    assert seeded.memory.startswith('seeded') and reset.memory.startswith('reset')

    def rms(result):
        ok = result.ok[1:]    # the first step has no torque before it to seed with
        return np.sqrt(np.mean((result.torque[1:][ok] - trace.torque_command[1:][ok]) ** 2,
                               axis=0))
    assert np.all(rms(seeded) < rms(reset))


def test_malformed_bag_samples_are_counted(tmp_path):
    path = tmp_path / 'bad'
    with bag.BagWriter(path) as writer:
        for k, q in enumerate([(0, 0, 0, 1), (0, 0, 0, 1), (math.nan, 0, 0, 1), (0, 0, 0, -1),
                               (0, 0, 0, 1), (0, 0, 0, 1)]):
            stamp = k * 10_000_000 if k != 1 else 0      # sample 1 repeats sample 0's stamp
            imu = bag._imu(stamp, np.zeros(6))
            imu.orientation = bag._quaternion(q)
            writer.write_message('/state/imu', stamp, imu)
    log = load_log(path)
    counts = log.issues.counts
    assert counts['/state/imu: non-finite samples dropped'] == 1
    assert counts['/state/imu: duplicate timestamps dropped'] == 1
    assert counts['/state/imu: quaternion sign flips (same attitude, made continuous)'] == 2
    with pytest.raises(LogError, match='no sensor_msgs/Imu state topic'):
        load_log(path, state_topic='autopilot/imu')


# ----- the shared PX4 SITL log -------------------------------------------------------------

@pytest.mark.skipif(not SHARED_LOG.is_file(), reason='../shared/data is absent')
def test_shared_px4_sitl_log_replays_with_report_and_plots(tmp_path, capsys):
    out = tmp_path / 'sitl'
    assert cli.main([str(SHARED_LOG), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'memory: seeded with the applied torque (PX4 torque setpoint x torque_max_nm)' in text
    assert (out / 'replay.png').stat().st_size > 0
    assert (out / 'prediction_error.png').stat().st_size > 0
    log = load_log(SHARED_LOG)
    from pyulog import ULog
    data = next(d for d in ULog(str(SHARED_LOG), ['vehicle_attitude']).data_list)
    q = np.column_stack([data.data[f'q[{i}]'] for i in range(4)])
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler('ZYX')[:, ::-1]
    error = np.angle(np.exp(1j * (log.attitude.values - expected)))
    assert np.max(np.abs(error)) < 1e-6


def test_seed_sets_the_memory_to_the_applied_input(settings):
    """Seed the memory with the applied input: LMPC the torque, FLMPC v = N(z) + M(z) U / I."""
    quad = load_quadrotor_params()
    state = np.array([0.1, -0.2, 0.3, 0.4, -0.1, 0.2])
    torque = np.array([0.05, -0.02, 0.01])
    lmpc = make_controller('lmpc', settings, quad)
    lmpc.seed(state, torque)
    np.testing.assert_array_equal(lmpc.prev_input, torque)
    flmpc = make_controller('flmpc', settings, quad)
    flmpc.seed(state, torque)
    z = flmpc.fl.to_z(state)
    n, m = flmpc.fl.n_and_m(z)
    np.testing.assert_allclose(flmpc.prev_input, n + m @ (torque / quad.inertia), atol=1e-12)
    assert not hasattr(make_controller('cascaded', settings, quad), 'seed')
