# A command to the vehicle, after MAVLink's COMMAND_LONG (PX4 v1.15 field layout).
# Only the constants this package uses are listed; the fields are PX4's, in PX4's order.
uint64 timestamp                # [us] since PX4 boot

uint16 VEHICLE_CMD_DO_SET_MODE = 176          # param1: base mode, param2: custom main mode
uint16 VEHICLE_CMD_COMPONENT_ARM_DISARM = 400 # param1: 1 arm, 0 disarm

# PX4 commands beyond MAVLink's 16-bit range
uint32 VEHICLE_CMD_SET_NAV_STATE = 100001     # param1: nav_state

# param1 of COMPONENT_ARM_DISARM
int8 ARMING_ACTION_DISARM = 0
int8 ARMING_ACTION_ARM = 1

uint8 ORB_QUEUE_LENGTH = 8

float32 param1
float32 param2
float32 param3
float32 param4
float64 param5
float64 param6
float32 param7
uint32 command                  # command id
uint8 target_system             # system that executes it
uint8 target_component          # component that executes it; 0: all
uint8 source_system             # system that sent it
uint16 source_component         # component (or mode executor) that sent it
uint8 confirmation              # 0: first transmission; 1-255: confirmations
bool from_external

uint16 COMPONENT_MODE_EXECUTOR_START = 1000

# TOPICS vehicle_command gimbal_v1_command vehicle_command_mode_executor
