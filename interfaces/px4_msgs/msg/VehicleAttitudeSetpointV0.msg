# Attitude demand, message version 0: the layout of PX4 v1.16 (topic
# vehicle_attitude_setpoint, no suffix), named as PX4's px4_msgs_old names it.
uint32 MESSAGE_VERSION = 0

uint64 timestamp            # [us] since PX4 boot

float32 yaw_sp_move_rate    # [rad/s] yaw rate the user commands

float32[4] q_d              # demanded attitude, body FRD -> NED, w x y z

# multicopter: x and y are 0, z is minus the collective demand
float32[3] thrust_body      # [-1, 1] body FRD

bool reset_integral         # clear the attitude/rate integrators

bool fw_control_yaw_wheel   # fixed wing: steer the heading with the wheel

# TOPICS vehicle_attitude_setpoint mc_virtual_attitude_setpoint fw_virtual_attitude_setpoint
