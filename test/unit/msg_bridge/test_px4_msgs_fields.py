"""
interfaces/px4_msgs against PX4's public message definitions, field for field.

The table below was written from PX4's uORB message reference (docs.px4.io/<release>/en/
msg_docs/<Message>) of each release; a DDS reader and writer only match, and decode each
other, when names, types and order agree, so the test compares the full ordered field
list of every .msg (constants are not part of the wire type). Where a release's own page
was not available, the row says which page it was taken from.

It parses the .msg files themselves, and, where the package is built, also checks the
generated Python classes against the same table.
"""

from pathlib import Path
import re

import pytest

MSG_DIR = Path(__file__).resolve().parents[3] / 'interfaces' / 'px4_msgs' / 'msg'

VEHICLE_STATUS_V0 = [  # msg_docs v1.15 VehicleStatus; v1.16 VehicleStatusV0
    ('uint64', 'timestamp'), ('uint64', 'armed_time'), ('uint64', 'takeoff_time'),
    ('uint8', 'arming_state'), ('uint8', 'latest_arming_reason'),
    ('uint8', 'latest_disarming_reason'), ('uint64', 'nav_state_timestamp'),
    ('uint8', 'nav_state_user_intention'), ('uint8', 'nav_state'),
    ('uint8', 'executor_in_charge'), ('uint32', 'valid_nav_states_mask'),
    ('uint32', 'can_set_nav_states_mask'), ('uint16', 'failure_detector_status'),
    ('uint8', 'hil_state'), ('uint8', 'vehicle_type'), ('bool', 'failsafe'),
    ('bool', 'failsafe_and_user_took_over'), ('uint8', 'failsafe_defer_state'),
    ('bool', 'gcs_connection_lost'), ('uint8', 'gcs_connection_lost_counter'),
    ('bool', 'high_latency_data_link_lost'), ('bool', 'is_vtol'),
    ('bool', 'is_vtol_tailsitter'), ('bool', 'in_transition_mode'),
    ('bool', 'in_transition_to_fw'), ('uint8', 'system_type'), ('uint8', 'system_id'),
    ('uint8', 'component_id'), ('bool', 'safety_button_available'), ('bool', 'safety_off'),
    ('bool', 'power_input_valid'), ('bool', 'usb_connected'),
    ('bool', 'open_drone_id_system_present'), ('bool', 'open_drone_id_system_healthy'),
    ('bool', 'parachute_system_present'), ('bool', 'parachute_system_healthy'),
    ('bool', 'avoidance_system_required'), ('bool', 'avoidance_system_valid'),
    ('bool', 'rc_calibration_in_progress'), ('bool', 'calibration_enabled'),
    ('bool', 'pre_flight_checks_pass'),
]
# msg_docs v1.16 VehicleStatus (MESSAGE_VERSION 1; the same as v1.18's VehicleStatusV1):
# version 0 without the two avoidance-system flags
VEHICLE_STATUS_V1 = [field for field in VEHICLE_STATUS_V0
                     if field[1] not in ('avoidance_system_required', 'avoidance_system_valid')]

ATTITUDE_SETPOINT_V1_15 = [  # msg_docs v1.15 VehicleAttitudeSetpoint (unversioned)
    ('uint64', 'timestamp'), ('float32', 'roll_body'), ('float32', 'pitch_body'),
    ('float32', 'yaw_body'), ('float32', 'yaw_sp_move_rate'), ('float32[4]', 'q_d'),
    ('float32[3]', 'thrust_body'), ('bool', 'reset_integral'),
    ('bool', 'fw_control_yaw_wheel'),
]
ATTITUDE_SETPOINT_V0 = [  # msg_docs v1.16 VehicleAttitudeSetpoint (MESSAGE_VERSION 0)
    ('uint64', 'timestamp'), ('float32', 'yaw_sp_move_rate'), ('float32[4]', 'q_d'),
    ('float32[3]', 'thrust_body'), ('bool', 'reset_integral'),
    ('bool', 'fw_control_yaw_wheel'),
]
# MESSAGE_VERSION 1 (v1.17): msg_docs main VehicleAttitudeSetpoint and px4_msgs 1.17's
# definition on docs.ros.org (the v1.17 msg_docs page was not available)
ATTITUDE_SETPOINT_V1 = [
    ('uint64', 'timestamp'), ('float32', 'yaw_sp_move_rate'), ('float32[4]', 'q_d'),
    ('float32[3]', 'thrust_body'),
]
VEHICLE_ODOMETRY = [  # msg_docs v1.15 and v1.16 (MESSAGE_VERSION 0); v1.18 lists the same
    ('uint64', 'timestamp'), ('uint64', 'timestamp_sample'), ('uint8', 'pose_frame'),
    ('float32[3]', 'position'), ('float32[4]', 'q'), ('uint8', 'velocity_frame'),
    ('float32[3]', 'velocity'), ('float32[3]', 'angular_velocity'),
    ('float32[3]', 'position_variance'), ('float32[3]', 'orientation_variance'),
    ('float32[3]', 'velocity_variance'), ('uint8', 'reset_counter'), ('int8', 'quality'),
]
SENSOR_COMBINED = [  # msg_docs v1.15 SensorCombined; main lists the same
    ('uint64', 'timestamp'), ('float32[3]', 'gyro_rad'), ('uint32', 'gyro_integral_dt'),
    ('int32', 'accelerometer_timestamp_relative'), ('float32[3]', 'accelerometer_m_s2'),
    ('uint32', 'accelerometer_integral_dt'), ('uint8', 'accelerometer_clipping'),
    ('uint8', 'gyro_clipping'), ('uint8', 'accel_calibration_count'),
    ('uint8', 'gyro_calibration_count'),
]
# msg_docs v1.15 pages (the release this package first carried)
OFFBOARD_CONTROL_MODE = [
    ('uint64', 'timestamp'), ('bool', 'position'), ('bool', 'velocity'),
    ('bool', 'acceleration'), ('bool', 'attitude'), ('bool', 'body_rate'),
    ('bool', 'thrust_and_torque'), ('bool', 'direct_actuator'),
]
VEHICLE_COMMAND = [
    ('uint64', 'timestamp'), ('float32', 'param1'), ('float32', 'param2'),
    ('float32', 'param3'), ('float32', 'param4'), ('float64', 'param5'),
    ('float64', 'param6'), ('float32', 'param7'), ('uint32', 'command'),
    ('uint8', 'target_system'), ('uint8', 'target_component'), ('uint8', 'source_system'),
    ('uint16', 'source_component'), ('uint8', 'confirmation'), ('bool', 'from_external'),
]
SAMPLED_XYZ = [('uint64', 'timestamp'), ('uint64', 'timestamp_sample'),
               ('float32[3]', 'xyz')]
VEHICLE_ATTITUDE = [
    ('uint64', 'timestamp'), ('uint64', 'timestamp_sample'), ('float32[4]', 'q'),
    ('float32[4]', 'delta_q_reset'), ('uint8', 'quat_reset_counter'),
]
VEHICLE_ANGULAR_VELOCITY = SAMPLED_XYZ + [('float32[3]', 'xyz_derivative')]
VEHICLE_RATES_SETPOINT = [
    ('uint64', 'timestamp'), ('float32', 'roll'), ('float32', 'pitch'), ('float32', 'yaw'),
    ('float32[3]', 'thrust_body'), ('bool', 'reset_integral'),
]

# .msg of this package -> (release whose layout it is, the reference above)
EXPECTED = {
    'VehicleStatus': ('v1.16, v1.17', VEHICLE_STATUS_V1),
    'VehicleStatusV0': ('v1.15', VEHICLE_STATUS_V0),
    'VehicleAttitudeSetpoint': ('v1.17', ATTITUDE_SETPOINT_V1),
    'VehicleAttitudeSetpointV0': ('v1.16', ATTITUDE_SETPOINT_V0),
    'VehicleOdometry': ('v1.15, v1.16', VEHICLE_ODOMETRY),
    'SensorCombined': ('v1.15', SENSOR_COMBINED),
    'OffboardControlMode': ('v1.15', OFFBOARD_CONTROL_MODE),
    'VehicleCommand': ('v1.15', VEHICLE_COMMAND),
    'VehicleTorqueSetpoint': ('v1.15', SAMPLED_XYZ),
    'VehicleThrustSetpoint': ('v1.15', SAMPLED_XYZ),
    'VehicleAttitude': ('v1.15', VEHICLE_ATTITUDE),
    'VehicleAngularVelocity': ('v1.15', VEHICLE_ANGULAR_VELOCITY),
    'VehicleRatesSetpoint': ('v1.15', VEHICLE_RATES_SETPOINT),
}
FIELD_LINE = re.compile(r'^\s*([A-Za-z0-9_]+(?:\[\d*\])?)\s+([a-z][a-z0-9_]*)\s*(?:#.*)?$')


def msg_fields(name: str) -> list:
    """Return the ordered (type, name) fields of interfaces/px4_msgs/msg/NAME.msg."""
    fields = []
    for line in (MSG_DIR / f'{name}.msg').read_text().splitlines():
        match = FIELD_LINE.match(line)
        if match and '=' not in line.split('#', 1)[0]:
            fields.append((match.group(1), match.group(2)))
    return fields


def test_every_message_of_the_package_has_a_reference():
    assert sorted(path.stem for path in MSG_DIR.glob('*.msg')) == sorted(EXPECTED)


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_msg_matches_px4_definition_field_for_field(name):
    release, reference = EXPECTED[name]
    assert msg_fields(name) == reference, f'{name} differs from PX4 {release}'


def test_v1_15_attitude_setpoint_is_left_to_a_v1_15_px4_msgs():
    # the unversioned v1.15 layout has the Euler fields that later releases dropped; it has
    # no name of its own beside the v1.17 one, so this package does not carry it
    assert {'roll_body', 'pitch_body', 'yaw_body'} <= {f[1] for f in ATTITUDE_SETPOINT_V1_15}
    assert not {'roll_body', 'pitch_body', 'yaw_body'} & {
        f[1] for name in ('VehicleAttitudeSetpoint', 'VehicleAttitudeSetpointV0')
        for f in msg_fields(name)}


ROSIDL_TYPES = {'uint64': 'uint64', 'uint32': 'uint32', 'uint16': 'uint16', 'uint8': 'uint8',
                'int32': 'int32', 'int8': 'int8', 'float32': 'float', 'float64': 'double',
                'bool': 'boolean'}


def rosidl_type(msg_type: str) -> str:
    """Return the type string rosidl's Python classes report for a .msg field type."""
    base, _, size = msg_type.partition('[')
    return f'{ROSIDL_TYPES[base]}[{size}' if size else ROSIDL_TYPES[base]


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_built_classes_match_the_reference(name):
    msg = pytest.importorskip('px4_msgs.msg')
    if not all(hasattr(msg, other) for other in EXPECTED):
        pytest.skip('the installed px4_msgs is not this stand-in (a real one, or an older build)')
    built = getattr(msg, name).get_fields_and_field_types()
    expected = {field: rosidl_type(kind) for kind, field in EXPECTED[name][1]}
    assert list(built.items()) == list(expected.items())
