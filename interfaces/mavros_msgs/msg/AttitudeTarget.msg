# Attitude, body-rate and thrust target for MAVLink SET_ATTITUDE_TARGET (as mavros_msgs).
# ROS frames: orientation ENU/FLU (REP 103), body_rate FLU; mavros converts to NED/FRD.

std_msgs/Header header

uint8 type_mask
uint8 IGNORE_ROLL_RATE = 1      # body_rate.x
uint8 IGNORE_PITCH_RATE = 2     # body_rate.y
uint8 IGNORE_YAW_RATE = 4       # body_rate.z
uint8 IGNORE_THRUST = 64
uint8 IGNORE_ATTITUDE = 128     # orientation

geometry_msgs/Quaternion orientation
geometry_msgs/Vector3 body_rate
float32 thrust                  # normalized collective thrust, [0, 1]
