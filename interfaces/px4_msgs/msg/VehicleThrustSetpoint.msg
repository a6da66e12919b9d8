# Body thrust demand, normalized (PX4 v1.15 layout).
uint64 timestamp        # [us] since PX4 boot
uint64 timestamp_sample # [us] time of the sample this demand was computed from

float32[3] xyz          # [-1, 1] along body FRD x, y, z (a multicopter: z < 0 lifts)

# TOPICS vehicle_thrust_setpoint
# TOPICS vehicle_thrust_setpoint_virtual_fw vehicle_thrust_setpoint_virtual_mc
