# The pinocchio translation unit (components/robot_dynamics.cpp) as a static library with
# position-independent code. It takes minutes to compile and depends on no block or robot,
# so `cosim build` compiles it once per machine into its cache and links every Plant and
# RobotModel FMU, FMI 2 and FMI 3, against the same object.
cmake_minimum_required(VERSION 3.16)
project(robocosim_dynamics CXX)

set(PINOCCHIO_INCLUDE "" CACHE PATH "pinocchio's headers (site-packages/cmeel.prefix/include)")
set(EIGEN_INCLUDE "" CACHE PATH "Eigen's headers (cmeel-eigen: .../include/eigen3)")
set(COMPONENTS "${CMAKE_CURRENT_SOURCE_DIR}/../../components" CACHE PATH "the block equations")

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

add_library(robot_dynamics STATIC ${COMPONENTS}/robot_dynamics.cpp)
target_include_directories(robot_dynamics PRIVATE ${COMPONENTS})
target_include_directories(robot_dynamics SYSTEM PRIVATE ${PINOCCHIO_INCLUDE} ${EIGEN_INCLUDE})
# the definitions pinocchio's own CMake config exports
target_compile_definitions(robot_dynamics PRIVATE BOOST_MPL_LIMIT_LIST_SIZE=30
  BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
  BOOST_FUSION_INVOKE_MAX_ARITY=12)
target_compile_options(robot_dynamics PRIVATE -Wall -Wextra -Werror -fvisibility=hidden
  -fvisibility-inlines-hidden)
