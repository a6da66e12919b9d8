# Attitude demand, message version 1: the layout of PX4 v1.17 (topic
# vehicle_attitude_setpoint_v1). Version 0 (PX4 v1.16) is VehicleAttitudeSetpointV0; PX4
# v1.15's unversioned layout also carried the demand's Euler angles (roll_body, pitch_body,
# yaw_body) and is not part of this package (px4_msgs of release/1.15 has it).
uint32 MESSAGE_VERSION = 1

uint64 timestamp            # [us] since PX4 boot

float32 yaw_sp_move_rate    # [rad/s] yaw rate the user commands

float32[4] q_d              # demanded attitude, body FRD -> NED, w x y z

# multicopter: x and y are 0, z is minus the collective demand
float32[3] thrust_body      # [-1, 1] body FRD

# TOPICS vehicle_attitude_setpoint mc_virtual_attitude_setpoint fw_virtual_attitude_setpoint
