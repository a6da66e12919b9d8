"""
msg_bridge.px4_topics: PX4's topic names per release and auto detection from a graph.

The graphs here are what ``get_topic_names_and_types()`` lists for a stock PX4 of each
release (its default dds_topics.yaml: vehicle_status, vehicle_attitude, vehicle_odometry,
sensor_combined out; the offboard setpoints and vehicle_command in), written out by hand
from PX4's documented names rather than from the module's table.
"""

import math

from msg_bridge import px4_encode, px4_topics
import numpy as np
import pytest

PX4_TYPE = 'px4_msgs/msg/{}'.format


def stock_graph(status: str, attitude_setpoint: str, namespace: str = ''):
    """Return the graph of a stock PX4 with these two names (the rest are unversioned)."""
    prefix = f'/{namespace}' if namespace else ''
    out = [('vehicle_attitude', 'VehicleAttitude'), ('vehicle_odometry', 'VehicleOdometry'),
           ('sensor_combined', 'SensorCombined'), (status, 'VehicleStatus')]
    into = [('offboard_control_mode', 'OffboardControlMode'),
            ('vehicle_torque_setpoint', 'VehicleTorqueSetpoint'),
            ('vehicle_thrust_setpoint', 'VehicleThrustSetpoint'),
            ('vehicle_rates_setpoint', 'VehicleRatesSetpoint'),
            (attitude_setpoint, 'VehicleAttitudeSetpoint'),
            ('vehicle_command', 'VehicleCommand')]
    graph = [(f'{prefix}/fmu/out/{name}', [PX4_TYPE(kind)]) for name, kind in out]
    graph += [(f'{prefix}/fmu/in/{name}', [PX4_TYPE(kind)]) for name, kind in into]
    return graph + [('/rosout', ['rcl_interfaces/msg/Log']),
                    ('/diagnostics', ['diagnostic_msgs/msg/DiagnosticArray'])]


STOCK = {
    '1.15': ('vehicle_status', 'vehicle_attitude_setpoint'),
    '1.16': ('vehicle_status_v1', 'vehicle_attitude_setpoint'),
    '1.17': ('vehicle_status_v1', 'vehicle_attitude_setpoint_v1'),
}


@pytest.mark.parametrize('release', px4_topics.RELEASES)
def test_names_per_release(release):
    status, attitude_setpoint = STOCK[release]
    assert px4_topics.topic_name('fmu/out/vehicle_status', release) == \
        f'/fmu/out/{status}'
    assert px4_topics.topic_name('fmu/in/vehicle_attitude_setpoint', release, 'px4_1') == \
        f'/px4_1/fmu/in/{attitude_setpoint}'
    for name in ('vehicle_odometry', 'sensor_combined', 'vehicle_attitude'):
        assert px4_topics.topic_name(f'fmu/out/{name}', release) == f'/fmu/out/{name}'


@pytest.mark.parametrize('release', px4_topics.RELEASES)
@pytest.mark.parametrize('mode', ('thrust_and_torque', 'body_rate', 'attitude'))
def test_auto_finds_each_stock_release(release, mode):
    graph = stock_graph(*STOCK[release])
    assert px4_topics.release_candidates(graph) == [release]
    chosen = px4_topics.detect_release(graph, mode, 'odometry')
    assert chosen == release
    # the names the bridge then uses are exactly the graph's
    names = {name for name, _ in graph}
    for topic in px4_topics.needed_topics(mode, 'odometry'):
        assert px4_topics.topic_name(topic, chosen) in names


def test_auto_in_a_namespace_only_sees_that_vehicle():
    graph = stock_graph(*STOCK['1.16'], namespace='px4_1') + stock_graph(*STOCK['1.15'])
    assert px4_topics.release_candidates(graph, 'px4_1') == ['1.16']
    assert px4_topics.release_candidates(graph) == ['1.15']
    assert px4_topics.release_candidates(graph, 'px4_2') == []


def test_no_px4_or_a_wrong_type_is_no_release():
    assert px4_topics.detect_release([], 'thrust_and_torque', 'odometry') is None
    other = [('/fmu/out/vehicle_status', ['std_msgs/msg/String'])]
    assert px4_topics.detect_release(other, 'thrust_and_torque', 'odometry') is None


def test_both_status_names_is_not_settled():
    # e.g. PX4's translation node republishing the other version: never a guess
    graph = stock_graph(*STOCK['1.16']) + [('/fmu/out/vehicle_status',
                                            [PX4_TYPE('VehicleStatus')])]
    assert px4_topics.detect_release(graph, 'thrust_and_torque', 'odometry') is None


def test_undecided_attitude_setpoint_name_blocks_only_the_attitude_mode():
    # a v1.16+ graph in which PX4's attitude setpoint reader is not (yet) seen
    graph = [item for item in stock_graph(*STOCK['1.17'])
             if 'vehicle_attitude_setpoint' not in item[0]]
    assert px4_topics.release_candidates(graph) == ['1.16', '1.17']
    assert px4_topics.detect_release(graph, 'thrust_and_torque', 'odometry') == '1.17'
    assert px4_topics.detect_release(graph, 'attitude', 'odometry') is None


def test_needed_topics_follow_mode_and_state_source():
    needed = px4_topics.needed_topics('thrust_and_torque', 'attitude_sensor_combined')
    assert 'fmu/out/sensor_combined' in needed and 'fmu/out/vehicle_attitude' in needed
    assert 'fmu/out/vehicle_angular_velocity' not in needed
    assert 'fmu/in/vehicle_attitude_setpoint' not in needed
    with pytest.raises(ValueError):
        px4_topics.needed_topics('thrust_and_torque', 'gps')
    with pytest.raises(ValueError):
        px4_topics.topic_name('fmu/out/vehicle_status', '1.14')


def test_present_fields_fills_what_the_layout_has():
    values = {'timestamp': 5, 'q_d': [1.0, 0, 0, 0], 'thrust_body': [0, 0, -0.5],
              'roll_body': 0.1, 'pitch_body': 0.2, 'yaw_body': 0.3}
    v1_17 = ('timestamp', 'yaw_sp_move_rate', 'q_d', 'thrust_body')
    v1_15 = v1_17 + ('roll_body', 'pitch_body', 'yaw_body', 'reset_integral')
    required = ('timestamp', 'q_d', 'thrust_body')
    assert set(px4_topics.present_fields(v1_17, values, required)) == set(required)
    assert px4_topics.present_fields(v1_15, values, required) == values
    with pytest.raises(ValueError, match='q_d'):
        px4_topics.present_fields(('timestamp', 'thrust_body'), values, required)


def test_offboard_active_in_each_status_layout():
    msg = pytest.importorskip('px4_msgs.msg')
    for name in ('VehicleStatus', 'VehicleStatusV0'):
        status_type = getattr(msg, name, None)
        if status_type is None:
            continue
        assert px4_topics.status_offboard_active(status_type(nav_state=14))
        assert not px4_topics.status_offboard_active(status_type(nav_state=2))


def test_odometry_state_is_the_attitude_conversion():
    q = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])   # 0.4 rad roll, NED/FRD
    from_odometry = px4_encode.odometry_state(q, (0.1, -0.2, 0.3), pose_frame=1)
    from_attitude = px4_encode.ros_state(q, (0.1, -0.2, 0.3))
    np.testing.assert_allclose(from_odometry.orientation_xyzw, from_attitude.orientation_xyzw)
    # FRD -> FLU flips y and z
    np.testing.assert_allclose(from_odometry.angular_velocity_flu, (0.1, 0.2, -0.3))


@pytest.mark.parametrize('q, rates, frame', [
    ((math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1),   # PX4's "attitude unknown"
    ((1.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0), 1),   # "rates unknown"
    ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0),        # POSE_FRAME_UNKNOWN
])
def test_odometry_state_refuses_unknowns(q, rates, frame):
    with pytest.raises(ValueError):
        px4_encode.odometry_state(q, rates, frame)
