cmake_minimum_required(VERSION 3.8)
project(quad_stability_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The PyPI ROS wheels (the pip-only venv) export their Python targets with the include
# directory of the machine that built them; point them at this interpreter's headers.
# On a full ROS install the condition is false and nothing changes.
if(QUAD_STABILITY_FIX_WHEEL_PYTHON_INCLUDES)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
  foreach(dep std_msgs builtin_interfaces)
    if(TARGET ${dep}::${dep}__rosidl_generator_py)
      set_target_properties(${dep}::${dep}__rosidl_generator_py PROPERTIES
        INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS}")
    endif()
  endforeach()
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/JointCommand.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
