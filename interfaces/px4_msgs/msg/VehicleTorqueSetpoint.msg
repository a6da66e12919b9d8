# Body torque demand, normalized (PX4 v1.15 layout).
uint64 timestamp        # [us] since PX4 boot
uint64 timestamp_sample # [us] time of the sample this demand was computed from

float32[3] xyz          # [-1, 1] about body FRD x, y, z

# TOPICS vehicle_torque_setpoint
# TOPICS vehicle_torque_setpoint_virtual_fw vehicle_torque_setpoint_virtual_mc
