cmake_minimum_required(VERSION 3.16)
project(bla_drone CXX C)

# The core libraries build and test without ROS (-DBLA_WITH_ROS=OFF, plain CMake); under
# catkin the messages, nodes and rostests are added.
option(BLA_WITH_ROS "Build the ROS messages, nodes and rostests (needs catkin)" ON)
option(BLA_WITH_TORCH "Build the LibTorch training layer and the reference tests (when libtorch is found)" ON)
option(BLA_NATIVE "Tune for this machine's CPU (-march=native) instead of x86-64-v3" OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(BLA_WARNINGS -Wall -Wextra -Werror)
if(BLA_NATIVE)
  set(BLA_ARCH -march=native)
else()
  set(BLA_ARCH -march=x86-64-v3)
endif()

if(BLA_WITH_ROS)
  find_package(catkin QUIET COMPONENTS roscpp std_msgs message_generation rosbag rostest
    geometry_msgs nav_msgs sensor_msgs visualization_msgs std_srvs rosgraph_msgs tf2 tf2_ros)
  if(NOT catkin_FOUND)
    message(STATUS "catkin not found: building the core libraries only")
    set(BLA_WITH_ROS OFF)
  endif()
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(MATIO REQUIRED IMPORTED_TARGET matio)
find_path(BIOSIG_INCLUDE_DIR biosig.h REQUIRED)
find_library(BIOSIG_LIBRARY biosig REQUIRED)
find_package(Bullet REQUIRED)
pkg_check_modules(URDFDOM REQUIRED IMPORTED_TARGET urdfdom)
pkg_check_modules(TINYXML2 REQUIRED IMPORTED_TARGET tinyxml2)
pkg_check_modules(PCRE2 REQUIRED IMPORTED_TARGET libpcre2-8)
pkg_check_modules(UTF8PROC REQUIRED IMPORTED_TARGET libutf8proc)

if(BLA_WITH_ROS)
  add_message_files(DIRECTORY msg FILES EegChunk.msg EegEvent.msg DroneAction.msg BrainTokens.msg
    Mapping.msg)
  add_service_files(DIRECTORY srv FILES SetMapping.srv GetMapping.srv)
  generate_messages(DEPENDENCIES std_msgs geometry_msgs)
  catkin_package(
    INCLUDE_DIRS include
    LIBRARIES bla_common bla_eeg bla_actions bla_sim bla_lm bla_encoder bla_policy
    CATKIN_DEPENDS roscpp std_msgs message_runtime geometry_msgs nav_msgs sensor_msgs
      visualization_msgs std_srvs rosgraph_msgs tf2_ros)
  set(BLA_RUNTIME_DIR ${CATKIN_DEVEL_PREFIX}/${CATKIN_PACKAGE_BIN_DESTINATION})
else()
  set(BLA_RUNTIME_DIR ${CMAKE_BINARY_DIR}/bin)
  enable_testing()
endif()

# ---------------------------------------------------------------- core: common (every core library's base)
# Clock and pacer, seeded generator, file and string helpers, the error base, the thread pool.
file(GLOB BLA_COMMON_SOURCES CONFIGURE_DEPENDS src/common/*.cpp)
add_library(bla_common ${BLA_COMMON_SOURCES})
target_include_directories(bla_common PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_common PRIVATE Threads::Threads ${CMAKE_DL_LIBS})
target_compile_options(bla_common PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})
# The source tree's data (models/, urdf/): the last place bla::common::package_share_dir()
# looks, after $BLA_DRONE_SHARE and the install space beside the loaded library, so that the
# devel space runs from the checkout and an installed package never needs it.
target_compile_definitions(bla_common PRIVATE BLA_SOURCE_SHARE="${CMAKE_CURRENT_SOURCE_DIR}")

# ---------------------------------------------------------------- core: eeg
file(GLOB BLA_EEG_SOURCES CONFIGURE_DEPENDS src/eeg/*.cpp)
add_library(bla_eeg ${BLA_EEG_SOURCES})
target_include_directories(bla_eeg PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> ${BIOSIG_INCLUDE_DIR})
target_link_libraries(bla_eeg PUBLIC bla_common Eigen3::Eigen PRIVATE ${BIOSIG_LIBRARY} PkgConfig::MATIO
  nlohmann_json::nlohmann_json)
# The arch flags are PUBLIC: Eigen's alignment (16 vs 32 bytes with AVX) is part of the ABI,
# so a test or node compiled without them frees matrices the library allocated differently.
target_compile_options(bla_eeg PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: actions (the BLA vocabulary)
add_library(bla_actions src/bla/actions.cpp src/bla/instruction.cpp src/bla/prompt.cpp src/bla/live_score.cpp
  src/bla/evaluation.cpp)
target_include_directories(bla_actions PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_actions PUBLIC bla_common)
target_compile_options(bla_actions PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: sim (Bullet quadrotor)
file(GLOB BLA_SIM_SOURCES CONFIGURE_DEPENDS src/sim/*.cpp)
add_library(bla_sim ${BLA_SIM_SOURCES})
target_include_directories(bla_sim PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_include_directories(bla_sim SYSTEM PRIVATE ${BULLET_INCLUDE_DIRS})
target_link_libraries(bla_sim PUBLIC bla_common Eigen3::Eigen PRIVATE ${BULLET_LIBRARIES} PkgConfig::URDFDOM
  PkgConfig::TINYXML2)
target_compile_options(bla_sim PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: lm (transformer runtime)
file(GLOB BLA_LM_SOURCES CONFIGURE_DEPENDS src/lm/*.cpp)
add_library(bla_lm ${BLA_LM_SOURCES})
target_include_directories(bla_lm PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_lm PUBLIC bla_common Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json PkgConfig::PCRE2
  PkgConfig::UTF8PROC Threads::Threads)
target_compile_options(bla_lm PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: encoder (EEG-Inception inference)
file(GLOB BLA_ENCODER_SOURCES CONFIGURE_DEPENDS src/encoder/*.cpp)
add_library(bla_encoder ${BLA_ENCODER_SOURCES})
target_include_directories(bla_encoder PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_encoder PUBLIC bla_common bla_eeg bla_lm Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json
  Threads::Threads)
target_compile_options(bla_encoder PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: policy (projector + LM + constrained decoding)
add_library(bla_policy src/bla/policy.cpp src/bla/policy_eval.cpp src/bla/live_policy.cpp)
target_include_directories(bla_policy PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_policy PUBLIC bla_actions bla_encoder bla_lm PRIVATE nlohmann_json::nlohmann_json)
target_compile_options(bla_policy PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- dashboard rendering (OpenCV)
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs)
if(OpenCV_FOUND)
  file(GLOB BLA_DASHBOARD_SOURCES CONFIGURE_DEPENDS src/dashboard/*.cpp)
  add_library(bla_dashboard ${BLA_DASHBOARD_SOURCES})
  target_include_directories(bla_dashboard PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
  target_include_directories(bla_dashboard SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(bla_dashboard PUBLIC bla_actions Eigen3::Eigen ${OpenCV_LIBS})
  target_compile_options(bla_dashboard PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})
elseif(BLA_WITH_ROS)
  message(FATAL_ERROR "OpenCV (libopencv-dev) is needed for the dashboard node")
endif()

# ---------------------------------------------------------------- training (LibTorch, optional)
# Models for training and the independent reference implementations the runtime is tested
# against. Inference never links it.
set(BLA_HAVE_TORCH OFF)
if(BLA_WITH_TORCH)
  find_package(Torch QUIET)
  if(Torch_FOUND)
    set(BLA_HAVE_TORCH ON)
  else()
    message(STATUS "LibTorch not found: training tools and reference tests are not built")
  endif()
endif()
if(BLA_HAVE_TORCH)
  file(GLOB BLA_TRAIN_SOURCES CONFIGURE_DEPENDS src/train/*.cpp)
  add_library(bla_train ${BLA_TRAIN_SOURCES})
  target_include_directories(bla_train PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
  target_include_directories(bla_train SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
  target_link_libraries(bla_train PUBLIC ${TORCH_LIBRARIES} bla_policy bla_encoder bla_lm bla_eeg bla_actions
    PRIVATE nlohmann_json::nlohmann_json)
  target_compile_options(bla_train PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})
  target_compile_definitions(bla_train PUBLIC BLA_HAVE_TORCH=1)
endif()

# ---------------------------------------------------------------- the `bla` tool
file(GLOB BLA_TOOL_SOURCES CONFIGURE_DEPENDS src/tools/*.cpp)
add_executable(bla ${BLA_TOOL_SOURCES})
target_link_libraries(bla PRIVATE bla_eeg bla_actions bla_sim bla_lm bla_encoder bla_policy nlohmann_json::nlohmann_json Threads::Threads)
if(BLA_HAVE_TORCH)
  target_link_libraries(bla PRIVATE bla_train)
endif()
# Figures of the training reports (PNG); without OpenCV the tool says so instead.
if(OpenCV_FOUND)
  target_include_directories(bla SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(bla PRIVATE ${OpenCV_LIBS})
  target_compile_definitions(bla PRIVATE BLA_HAVE_OPENCV=1)
endif()
find_package(benchmark QUIET)
if(benchmark_FOUND)
  target_link_libraries(bla PRIVATE benchmark::benchmark)
  target_compile_definitions(bla PRIVATE BLA_HAVE_BENCHMARK=1)
endif()
target_compile_options(bla PRIVATE ${BLA_WARNINGS} ${BLA_ARCH})
set_target_properties(bla PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${BLA_RUNTIME_DIR})

# ---------------------------------------------------------------- ROS nodes
if(BLA_WITH_ROS)
  # Message <-> core conversions and parameter helpers (src/nodes/ros_*.cpp).
  file(GLOB BLA_ROS_SOURCES CONFIGURE_DEPENDS src/nodes/ros_*.cpp)
  add_library(bla_ros ${BLA_ROS_SOURCES})
  target_include_directories(bla_ros PUBLIC include ${catkin_INCLUDE_DIRS})
  target_link_libraries(bla_ros PUBLIC bla_eeg bla_actions bla_sim bla_policy ${catkin_LIBRARIES})
  add_dependencies(bla_ros ${PROJECT_NAME}_generate_messages_cpp)
  target_compile_options(bla_ros PRIVATE ${BLA_WARNINGS})

  # Targets are node_<name> (the library bla_policy and the node bla_policy share a name);
  # the executables keep the interface names.
  set(BLA_NODES eeg_replay quadrotor_sim eeg_encoder mapping_server bla_policy dashboard)
  foreach(node ${BLA_NODES})
    add_executable(node_${node} src/nodes/${node}.cpp)
    set_target_properties(node_${node} PROPERTIES OUTPUT_NAME ${node})
    target_link_libraries(node_${node} bla_ros bla_policy)
    target_compile_options(node_${node} PRIVATE ${BLA_WARNINGS})
    add_dependencies(node_${node} ${PROJECT_NAME}_generate_messages_cpp)
  endforeach()
  target_link_libraries(node_dashboard bla_dashboard)
endif()

# ---------------------------------------------------------------- tests
# Unit tests: one gtest binary per file in test/unit, run with the data they need next to
# them (test/data) and a scratch folder.
set(BLA_TEST_DATA_DIR ${CMAKE_CURRENT_SOURCE_DIR}/test/data)
file(GLOB BLA_UNIT_TESTS CONFIGURE_DEPENDS test/unit/test_*.cpp)
# test_torch_*.cpp compare the runtime with LibTorch; they exist only where LibTorch does.
set(BLA_UNIT_TEST_LIBS bla_common bla_eeg bla_actions bla_sim bla_lm bla_encoder bla_policy)
if(OpenCV_FOUND)
  list(APPEND BLA_UNIT_TEST_LIBS bla_dashboard)
else()
  list(FILTER BLA_UNIT_TESTS EXCLUDE REGEX "/test_dashboard[^/]*\\.cpp$")
endif()
if(BLA_HAVE_TORCH)
  list(APPEND BLA_UNIT_TEST_LIBS bla_train)
else()
  list(FILTER BLA_UNIT_TESTS EXCLUDE REGEX "/test_torch_[^/]*\\.cpp$")
endif()
if(BLA_WITH_ROS)
  if(CATKIN_ENABLE_TESTING)
    foreach(src ${BLA_UNIT_TESTS})
      get_filename_component(name ${src} NAME_WE)
      catkin_add_gtest(${name} ${src} WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
      # catkin links gtest without its main(); the unit tests, as in the plain build, use it.
      target_link_libraries(${name} ${BLA_UNIT_TEST_LIBS} nlohmann_json::nlohmann_json
        PkgConfig::MATIO ${BIOSIG_LIBRARY} GTest::gtest_main)
      target_compile_definitions(${name} PRIVATE BLA_TEST_DATA_DIR="${BLA_TEST_DATA_DIR}"
        BLA_TOOL="$<TARGET_FILE:bla>" BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
      target_compile_options(${name} PRIVATE ${BLA_WARNINGS})
      add_dependencies(${name} bla)
    endforeach()
    # Every launch file parses, its arguments resolve and the nodes it names exist.
    find_package(roslaunch REQUIRED)
    file(GLOB BLA_LAUNCH_FILES RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} CONFIGURE_DEPENDS launch/*.launch)
    foreach(launch_file ${BLA_LAUNCH_FILES})
      if(launch_file STREQUAL "launch/replay.launch")
        roslaunch_add_file_check(${launch_file} bag:=recording.bag)  # its one required argument
      else()
        roslaunch_add_file_check(${launch_file})
      endif()
    endforeach()
    file(GLOB BLA_ROS_TESTS CONFIGURE_DEPENDS test/ros/*.test)
    foreach(t ${BLA_ROS_TESTS})
      get_filename_component(name ${t} NAME_WE)
      add_rostest_gtest(${name}_node ${t} test/ros/${name}.cpp)
      target_link_libraries(${name}_node bla_ros)
      add_dependencies(${name}_node ${PROJECT_NAME}_generate_messages_cpp bla)
      foreach(node ${BLA_NODES})
        add_dependencies(${name}_node node_${node})
      endforeach()
      target_compile_definitions(${name}_node PRIVATE BLA_TOOL="$<TARGET_FILE:bla>"
        BLA_EEG_REPLAY="$<TARGET_FILE:node_eeg_replay>" BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
    endforeach()
  endif()
else()
  find_package(GTest REQUIRED)
  foreach(src ${BLA_UNIT_TESTS})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_link_libraries(${name} ${BLA_UNIT_TEST_LIBS} nlohmann_json::nlohmann_json
      PkgConfig::MATIO ${BIOSIG_LIBRARY} GTest::gtest GTest::gtest_main Threads::Threads)
    target_compile_definitions(${name} PRIVATE BLA_TEST_DATA_DIR="${BLA_TEST_DATA_DIR}"
      BLA_TOOL="$<TARGET_FILE:bla>" BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
    target_compile_options(${name} PRIVATE ${BLA_WARNINGS})
    add_dependencies(${name} bla)
    add_test(NAME ${name} COMMAND ${name} WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
  endforeach()
endif()

if(BLA_WITH_ROS)
  # Every library, the tool and the nodes (their interface names), the headers and the
  # package's data.
  set(BLA_INSTALL_TARGETS bla_common bla_eeg bla_actions bla_sim bla_lm bla_encoder bla_policy bla_ros bla)
  if(TARGET bla_dashboard)
    list(APPEND BLA_INSTALL_TARGETS bla_dashboard)
  endif()
  if(TARGET bla_train)
    list(APPEND BLA_INSTALL_TARGETS bla_train)
  endif()
  foreach(node ${BLA_NODES})
    list(APPEND BLA_INSTALL_TARGETS node_${node})
  endforeach()
  install(TARGETS ${BLA_INSTALL_TARGETS} ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
    LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
  install(DIRECTORY include/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION})
  install(DIRECTORY launch config urdf models DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
endif()
