# The interface generators for the packages in interfaces/ (included by each CMakeLists).
#
# FLMPC_PYTHON_ONLY=ON (scripts/build_interfaces.sh sets it for the project's venv, where
# every user of these messages is Python): the C interfaces, their type supports and the
# Python module only; the C++ ones are a quarter of the build's time (docs/history.md) and
# nothing there loads them. The wire format is the IDL's either way. OFF, the default (a
# colcon build): every generator installed, C++ included, as PX4's and MAVROS's own
# packages build.
option(FLMPC_PYTHON_ONLY "generate the C and Python interfaces only" OFF)
if(FLMPC_PYTHON_ONLY)
  foreach(_generator rosidl_cmake rosidl_generator_type_description rosidl_generator_c
                     rosidl_typesupport_introspection_c rosidl_typesupport_fastrtps_c
                     rosidl_typesupport_c rosidl_generator_py)
    find_package(${_generator} REQUIRED)
  endforeach()
else()
  find_package(rosidl_default_generators REQUIRED)
endif()
