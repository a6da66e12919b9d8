# Body-rate demand (PX4 v1.15 layout).
uint64 timestamp        # [us] since PX4 boot

# body rates, FRD
float32 roll            # [rad/s]
float32 pitch           # [rad/s]
float32 yaw             # [rad/s]

# multicopter: x and y are 0, z is minus the collective demand
float32[3] thrust_body  # [-1, 1] body FRD

bool reset_integral     # clear the rate controller's integrators
