# tf2_msgs for the pip-only venv, where no wheel provides it: only msg/TFMessage, defined as in
# ROS 2's own tf2_msgs, so the type hash (RIHS01) is the same and a full install interoperates.
# bootstrap.sh builds it only when no tf2_msgs is importable; a full ROS install uses its own
# (COLCON_IGNORE keeps colcon from building this one over it).
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# The PyPI ROS wheels export their Python targets with the include directory of the machine
# that built them; point them at this interpreter's headers (as quad_stability_msgs does).
if(QUAD_STABILITY_FIX_WHEEL_PYTHON_INCLUDES)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
  foreach(dep geometry_msgs std_msgs builtin_interfaces)
    if(TARGET ${dep}::${dep}__rosidl_generator_py)
      set_target_properties(${dep}::${dep}__rosidl_generator_py PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS}")
    endif()
  endforeach()
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
