# Estimated body rates (PX4 v1.15 layout).
uint64 timestamp          # [us] since PX4 boot
uint64 timestamp_sample   # [us] time of the gyro sample behind these rates

float32[3] xyz            # [rad/s] bias-corrected, about body FRD x, y, z

float32[3] xyz_derivative # [rad/s^2] angular acceleration, body FRD

# TOPICS vehicle_angular_velocity vehicle_angular_velocity_groundtruth
