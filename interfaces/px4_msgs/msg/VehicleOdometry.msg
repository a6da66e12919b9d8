# The estimator's odometry (REP 147 style); the same fields in PX4 v1.15, v1.16 and v1.17
# (message version 0: topic vehicle_odometry, no suffix).
uint32 MESSAGE_VERSION = 0

uint64 timestamp            # [us] since PX4 boot
uint64 timestamp_sample     # [us] time of the sample behind this estimate

uint8 POSE_FRAME_UNKNOWN = 0
uint8 POSE_FRAME_NED = 1    # earth-fixed NED
uint8 POSE_FRAME_FRD = 2    # earth-fixed FRD, heading arbitrary
uint8 pose_frame            # frame of position and q

float32[3] position         # [m] in pose_frame; NaN: unknown
float32[4] q                # rotation body FRD -> pose_frame, w x y z; q[0] NaN: unknown

uint8 VELOCITY_FRAME_UNKNOWN = 0
uint8 VELOCITY_FRAME_NED = 1
uint8 VELOCITY_FRAME_FRD = 2
uint8 VELOCITY_FRAME_BODY_FRD = 3
uint8 velocity_frame        # frame of velocity

float32[3] velocity         # [m/s] in velocity_frame; NaN: unknown

float32[3] angular_velocity # [rad/s] about body FRD x, y, z; NaN: unknown

float32[3] position_variance      # [m^2]
float32[3] orientation_variance   # [rad^2]
float32[3] velocity_variance      # [m^2/s^2]

uint8 reset_counter         # counts estimator resets
int8 quality

# TOPICS vehicle_odometry vehicle_mocap_odometry vehicle_visual_odometry
# TOPICS estimator_odometry
