# Estimated attitude (PX4 v1.15 layout). Hamilton quaternion, ordered w, x, y, z.
uint64 timestamp                # [us] since PX4 boot

uint64 timestamp_sample         # [us] time of the raw sample behind this estimate

float32[4] q                    # rotation body FRD -> world NED
float32[4] delta_q_reset        # change of q at the last estimator reset
uint8 quat_reset_counter        # counts estimator resets of q

# TOPICS vehicle_attitude vehicle_attitude_groundtruth external_ins_attitude
# TOPICS estimator_attitude
