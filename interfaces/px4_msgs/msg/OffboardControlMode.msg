# Which offboard setpoint kinds the external controller is streaming (PX4 v1.15 layout).
uint64 timestamp        # [us] since PX4 boot

bool position
bool velocity
bool acceleration
bool attitude
bool body_rate
bool thrust_and_torque
bool direct_actuator
