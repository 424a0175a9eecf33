# tf2_msgs has no PyPI wheel: make ros2-real builds its TFMessage (msg/TFMessage.msg, as in ros2/geometry2's jazzy
# branch) with ROS's own generators into .venv-ros2, as ROS's tf2_msgs/CMakeLists.txt does for its other interfaces too.
cmake_minimum_required(VERSION 3.5)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

# The wheels' exported Python targets name the include directories of the machine that built them
# (/opt/python/cp312-cp312/...): point them at this interpreter's.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
foreach(dep builtin_interfaces std_msgs geometry_msgs service_msgs)
  if(TARGET ${dep}::${dep}__rosidl_generator_py)
    set_target_properties(${dep}::${dep}__rosidl_generator_py PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_package()
