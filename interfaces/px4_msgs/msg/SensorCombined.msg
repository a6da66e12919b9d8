# Gyro and accelerometer, scaled to SI units and compensated; the same fields in PX4 v1.15,
# v1.16 and v1.17 (unversioned: topic sensor_combined).
uint64 timestamp                        # [us] since PX4 boot; also the gyro sample's time

int32 RELATIVE_TIMESTAMP_INVALID = 2147483647  # a relative timestamp of this: no data

float32[3] gyro_rad                     # [rad/s] mean rate over the gyro period, body FRD
uint32 gyro_integral_dt                 # [us] the gyro period

int32 accelerometer_timestamp_relative  # [us] accelerometer time minus timestamp
float32[3] accelerometer_m_s2           # [m/s^2] mean over the accelerometer period, FRD
uint32 accelerometer_integral_dt        # [us] the accelerometer period

uint8 CLIPPING_X = 1
uint8 CLIPPING_Y = 2
uint8 CLIPPING_Z = 4

uint8 accelerometer_clipping            # CLIPPING_* bits set during the period
uint8 gyro_clipping                     # CLIPPING_* bits set during the period

uint8 accel_calibration_count           # grows whenever the calibration changes
uint8 gyro_calibration_count            # grows whenever the calibration changes
