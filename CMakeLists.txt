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
    geometry_msgs nav_msgs sensor_msgs visualization_msgs std_srvs rosgraph_msgs tf2 tf2_ros tf2_eigen
    cv_bridge diagnostic_updater diagnostic_msgs)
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
find_package(ZLIB REQUIRED)  # the .mat reader inflates compressed variables to check them
find_path(BIOSIG_INCLUDE_DIR biosig.h REQUIRED)
find_library(BIOSIG_LIBRARY biosig REQUIRED)
find_package(Bullet REQUIRED)
pkg_check_modules(URDFDOM REQUIRED IMPORTED_TARGET urdfdom)
pkg_check_modules(TINYXML2 REQUIRED IMPORTED_TARGET tinyxml2)
pkg_check_modules(PCRE2 REQUIRED IMPORTED_TARGET libpcre2-8)
pkg_check_modules(UTF8PROC REQUIRED IMPORTED_TARGET libutf8proc)
# EEG acquisition devices (eeg/acquisition.h); its plugins (eegdev-plugins-free) live in
# <libdir>/eegdev, which the acquisition names when a plugin is missing. Found by hand:
# Debian's eegdev.pc requires libusb-1.0's .pc (Requires.private) without depending on it.
find_path(EEGDEV_INCLUDE_DIR eegdev.h REQUIRED)
find_library(EEGDEV_LIBRARY eegdev REQUIRED)
get_filename_component(EEGDEV_LIBDIR ${EEGDEV_LIBRARY} DIRECTORY)

if(BLA_WITH_ROS)
  add_message_files(DIRECTORY msg FILES EegChunk.msg EegEvent.msg DroneAction.msg BrainTokens.msg
    Mapping.msg)
  add_service_files(DIRECTORY srv FILES SetMapping.srv GetMapping.srv)
  generate_messages(DEPENDENCIES std_msgs geometry_msgs)
  # Sourcing setup.bash keeps a local graph on the loopback (env-hooks/50.bla_drone_loopback.sh).
  catkin_add_env_hooks(50.bla_drone_loopback SHELLS sh DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/env-hooks)
  catkin_package(
    INCLUDE_DIRS include
    LIBRARIES bla_common bla_eeg bla_actions bla_eval bla_sim bla_io bla_lm bla_encoder bla_policy
    CATKIN_DEPENDS roscpp std_msgs message_runtime geometry_msgs nav_msgs sensor_msgs
      visualization_msgs std_srvs rosgraph_msgs tf2_ros diagnostic_updater diagnostic_msgs)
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
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> ${BIOSIG_INCLUDE_DIR}
  PRIVATE ${EEGDEV_INCLUDE_DIR})  # acquisition.h declares no eegdev type but its handle
target_link_libraries(bla_eeg PUBLIC bla_common Eigen3::Eigen PRIVATE ${BIOSIG_LIBRARY} PkgConfig::MATIO
  ZLIB::ZLIB nlohmann_json::nlohmann_json ${EEGDEV_LIBRARY})
set_property(SOURCE src/eeg/acquisition.cpp APPEND PROPERTY COMPILE_DEFINITIONS
  BLA_EEGDEV_PLUGINS_DIR="${EEGDEV_LIBDIR}/eegdev")
# The arch flags are PUBLIC: Eigen's alignment (16 vs 32 bytes with AVX) is part of the ABI,
# so a test or node compiled without them frees matrices the library allocated differently.
target_compile_options(bla_eeg PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: actions (the BLA vocabulary)
# The 7 actions and the 840 mappings, the instruction language, the prompt layouts.
file(GLOB BLA_ACTIONS_SOURCES CONFIGURE_DEPENDS src/actions/*.cpp)
add_library(bla_actions ${BLA_ACTIONS_SOURCES})
target_include_directories(bla_actions PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_actions PUBLIC bla_common)
target_compile_options(bla_actions PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: eval (honest evaluation)
# Trial splits before expansion, held-out mappings and phrasings, metrics with their floors,
# the live accuracy of decisions.
file(GLOB BLA_EVAL_SOURCES CONFIGURE_DEPENDS src/eval/*.cpp)
add_library(bla_eval ${BLA_EVAL_SOURCES})
target_include_directories(bla_eval PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_eval PUBLIC bla_actions PRIVATE nlohmann_json::nlohmann_json)
target_compile_options(bla_eval PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: sim (Bullet quadrotor)
file(GLOB BLA_SIM_SOURCES CONFIGURE_DEPENDS src/sim/*.cpp)
add_library(bla_sim ${BLA_SIM_SOURCES})
target_include_directories(bla_sim PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_include_directories(bla_sim SYSTEM PRIVATE ${BULLET_INCLUDE_DIRS})
target_link_libraries(bla_sim PUBLIC bla_common Eigen3::Eigen PRIVATE ${BULLET_LIBRARIES} PkgConfig::URDFDOM
  PkgConfig::TINYXML2)
target_compile_options(bla_sim PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: io (weight files)
# safetensors, the format the LM, the encoder and the trainers read and write.
file(GLOB BLA_IO_SOURCES CONFIGURE_DEPENDS src/io/*.cpp)
add_library(bla_io ${BLA_IO_SOURCES})
target_include_directories(bla_io PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_io PUBLIC bla_common PRIVATE nlohmann_json::nlohmann_json)
target_compile_options(bla_io PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: lm (transformer runtime)
file(GLOB BLA_LM_SOURCES CONFIGURE_DEPENDS src/lm/*.cpp)
add_library(bla_lm ${BLA_LM_SOURCES})
target_include_directories(bla_lm PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_lm PUBLIC bla_common bla_io Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json PkgConfig::PCRE2
  PkgConfig::UTF8PROC Threads::Threads)
target_compile_options(bla_lm PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: encoder (EEG-Inception inference)
file(GLOB BLA_ENCODER_SOURCES CONFIGURE_DEPENDS src/encoder/*.cpp)
add_library(bla_encoder ${BLA_ENCODER_SOURCES})
target_include_directories(bla_encoder PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_encoder PUBLIC bla_common bla_eeg bla_io Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json
  Threads::Threads)
target_compile_options(bla_encoder PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- core: policy (projector + LM + constrained decoding)
file(GLOB BLA_POLICY_SOURCES CONFIGURE_DEPENDS src/policy/*.cpp)
add_library(bla_policy ${BLA_POLICY_SOURCES})
target_include_directories(bla_policy PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(bla_policy PUBLIC bla_actions bla_eval bla_encoder bla_lm PRIVATE nlohmann_json::nlohmann_json)
target_compile_options(bla_policy PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})

# ---------------------------------------------------------------- dashboard rendering (OpenCV)
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs)
if(OpenCV_FOUND)
  file(GLOB BLA_DASHBOARD_SOURCES CONFIGURE_DEPENDS src/dashboard/*.cpp)
  add_library(bla_dashboard ${BLA_DASHBOARD_SOURCES})
  target_include_directories(bla_dashboard PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
  target_include_directories(bla_dashboard SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(bla_dashboard PUBLIC bla_eeg bla_actions bla_eval Eigen3::Eigen ${OpenCV_LIBS})
  target_compile_options(bla_dashboard PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})
elseif(BLA_WITH_ROS)
  message(FATAL_ERROR "OpenCV (libopencv-dev) is needed for the dashboard node")
endif()

# LibTorch's headers cost ~20 s of parsing in every translation unit that includes them. The
# files of a target that include <torch/...> or <ATen/...> share one precompiled
# <torch/torch.h>; the other files of the target skip it (loading it costs ~5 s). Targets
# given REUSE reuse another's (the test binaries, whose flags are the same).
function(bla_torch_precompiled_header target)
  cmake_parse_arguments(P "" "REUSE" "" ${ARGN})
  get_target_property(sources ${target} SOURCES)
  foreach(src ${sources})
    if(NOT IS_ABSOLUTE ${src})
      set(src ${CMAKE_CURRENT_SOURCE_DIR}/${src})
    endif()
    file(STRINGS ${src} torch_includes REGEX "^#include <(torch|ATen)/")
    if(NOT torch_includes)
      set_source_files_properties(${src} PROPERTIES SKIP_PRECOMPILE_HEADERS ON)
    endif()
  endforeach()
  if(P_REUSE)
    target_precompile_headers(${target} REUSE_FROM ${P_REUSE})
  else()
    target_precompile_headers(${target} PRIVATE <torch/torch.h>)
  endif()
endfunction()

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
  target_link_libraries(bla_train PUBLIC ${TORCH_LIBRARIES} bla_policy bla_encoder bla_lm bla_eeg bla_actions bla_eval
    PRIVATE nlohmann_json::nlohmann_json)
  target_compile_options(bla_train PRIVATE ${BLA_WARNINGS} PUBLIC ${BLA_ARCH})
  target_compile_definitions(bla_train PUBLIC BLA_HAVE_TORCH=1)
  bla_torch_precompiled_header(bla_train)
endif()

# ---------------------------------------------------------------- the `bla` tool
# src/tools: main.cpp, commands/ (one file per command family), bench/ (`bla bench` targets)
# and support/ (argument parser, reports, figures, the llama.cpp harness).
# The llama.cpp peer (node-llama-cpp run by `node`): bench and test support, a library of its
# own so that no inference library starts processes.
add_library(bla_llama_cpp_harness STATIC src/tools/support/llama_cpp_harness.cpp)
target_include_directories(bla_llama_cpp_harness PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src/tools)
target_link_libraries(bla_llama_cpp_harness PUBLIC bla_common)
target_compile_options(bla_llama_cpp_harness PRIVATE ${BLA_WARNINGS})
file(GLOB BLA_TOOL_SOURCES CONFIGURE_DEPENDS src/tools/*.cpp src/tools/commands/*.cpp src/tools/bench/*.cpp
  src/tools/support/*.cpp)
list(REMOVE_ITEM BLA_TOOL_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/tools/support/llama_cpp_harness.cpp)
add_executable(bla ${BLA_TOOL_SOURCES})
target_include_directories(bla PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src/tools)
target_link_libraries(bla PRIVATE bla_eeg bla_actions bla_eval bla_sim bla_lm bla_encoder bla_policy bla_llama_cpp_harness
  nlohmann_json::nlohmann_json Threads::Threads)
if(BLA_HAVE_TORCH)
  target_link_libraries(bla PRIVATE bla_train)
  bla_torch_precompiled_header(bla)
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

# ---------------------------------------------------------------- loopback-only preload
# libbla_loopback_only.so (src/loopback): preloaded by the demo and the launch files so that
# roscpp's XML-RPC servers, which bind every interface, listen on the loopback alone while
# ROS_HOSTNAME / ROS_IP name it. Found by name through LD_LIBRARY_PATH (devel/lib, lib).
add_library(bla_loopback_only SHARED src/loopback/loopback_only.cpp)
target_link_libraries(bla_loopback_only PRIVATE ${CMAKE_DL_LIBS})
target_compile_options(bla_loopback_only PRIVATE ${BLA_WARNINGS})
set_target_properties(bla_loopback_only PROPERTIES CXX_VISIBILITY_PRESET hidden)

# ---------------------------------------------------------------- ROS nodes
if(BLA_WITH_ROS)
  # The ROS boundary (src/ros/, headers in include/bla_drone/ros/): message <-> core
  # conversions (the dashboard's image through cv_bridge, poses through tf2_eigen), the rviz
  # presentation of the simulator, parameter helpers, and the six nodes as classes
  # (bla::nodes::<Name>Node, <name>_node.h), which the node executables and the rostests use.
  file(GLOB BLA_ROS_SOURCES CONFIGURE_DEPENDS src/ros/*.cpp)
  add_library(bla_ros ${BLA_ROS_SOURCES})
  target_include_directories(bla_ros PUBLIC include ${catkin_INCLUDE_DIRS})
  target_link_libraries(bla_ros PUBLIC bla_eeg bla_actions bla_sim bla_policy bla_dashboard ${catkin_LIBRARIES}
    PRIVATE nlohmann_json::nlohmann_json)
  add_dependencies(bla_ros ${PROJECT_NAME}_generate_messages_cpp)
  target_compile_options(bla_ros PRIVATE ${BLA_WARNINGS})
  # cue_presenter's optional window (~show_window); cue/image works without it. OpenCV's
  # package defines a target for each of its modules, highgui among them when installed.
  if(TARGET opencv_highgui)
    target_link_libraries(bla_ros PRIVATE opencv_highgui)
    target_compile_definitions(bla_ros PRIVATE BLA_HAVE_HIGHGUI)
  endif()

  # The node executables: bla_add_node(TARGET NAME) builds src/nodes/NAME.cpp, the main that
  # runs the node's class, into the file NAME (the interface name the launch files use).
  # Targets are named after their nodes, with one exception: the bla_policy node's target is
  # bla_policy_node, because CMake target names are unique and bla_policy is the core policy
  # library's (src/policy, bla::policy: folder = target = namespace).
  macro(bla_add_node target name)
    add_executable(${target} src/nodes/${name}.cpp)
    set_target_properties(${target} PROPERTIES OUTPUT_NAME ${name})
    target_link_libraries(${target} bla_ros)
    target_compile_options(${target} PRIVATE ${BLA_WARNINGS})
    list(APPEND BLA_NODE_TARGETS ${target})
  endmacro()
  set(BLA_NODE_TARGETS)
  foreach(node eeg_replay eeg_acquisition eeg_recorder cue_presenter eeg_encoder mapping_server quadrotor_sim dashboard
          pipeline_monitor)
    bla_add_node(${node} ${node})
  endforeach()
  bla_add_node(bla_policy_node bla_policy)
endif()

# ---------------------------------------------------------------- tests
# Unit tests: one gtest binary per file in test/unit, run with the data they need next to
# them (test/data) and a scratch folder. Each links only the libraries whose headers it
# includes (their PUBLIC dependencies come with them), so a test that reaches past its layer
# fails to link; TOOL marks the tests that run the `bla` executable. A test whose library is
# not built here (LibTorch's bla_train, OpenCV's bla_dashboard) is left out, and says so.
set(BLA_TEST_DATA_DIR ${CMAKE_CURRENT_SOURCE_DIR}/test/data)
file(GLOB BLA_UNIT_TEST_SOURCES CONFIGURE_DEPENDS test/unit/test_*.cpp)
set(BLA_DECLARED_UNIT_TESTS)
if(BLA_WITH_ROS AND NOT CATKIN_ENABLE_TESTING)
  set(BLA_BUILD_UNIT_TESTS OFF)
else()
  set(BLA_BUILD_UNIT_TESTS ON)
  if(NOT BLA_WITH_ROS)
    find_package(GTest REQUIRED)
  endif()
endif()

function(bla_unit_test name)
  cmake_parse_arguments(T "TOOL" "" "LIBS" ${ARGN})
  set(BLA_DECLARED_UNIT_TESTS ${BLA_DECLARED_UNIT_TESTS} ${name} PARENT_SCOPE)
  if(NOT BLA_BUILD_UNIT_TESTS)
    return()
  endif()
  foreach(lib ${T_LIBS})
    if(lib MATCHES "^bla_" AND NOT TARGET ${lib})
      message(STATUS "${name}: skipped (${lib} is not built here)")
      return()
    endif()
  endforeach()
  set(src ${CMAKE_CURRENT_SOURCE_DIR}/test/unit/${name}.cpp)
  if(BLA_WITH_ROS)
    catkin_add_gtest(${name} ${src} WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
    # catkin links gtest without its main(); the unit tests, as in the plain build, use it.
    target_link_libraries(${name} ${T_LIBS} GTest::gtest_main)
  else()
    add_executable(${name} ${src})
    target_link_libraries(${name} ${T_LIBS} GTest::gtest GTest::gtest_main Threads::Threads)
    add_test(NAME ${name} COMMAND ${name} WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
  endif()
  target_compile_definitions(${name} PRIVATE BLA_TEST_DATA_DIR="${BLA_TEST_DATA_DIR}"
    BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
  target_compile_options(${name} PRIVATE ${BLA_WARNINGS})
  if(T_TOOL)
    target_compile_definitions(${name} PRIVATE BLA_TOOL="$<TARGET_FILE:bla>")
    add_dependencies(${name} bla)
  endif()
  if(name MATCHES "^test_torch_")
    # One precompiled LibTorch header for all of them: the first builds it.
    get_property(pch_owner GLOBAL PROPERTY BLA_TORCH_TEST_PCH)
    if(pch_owner)
      bla_torch_precompiled_header(${name} REUSE ${pch_owner})
    else()
      set_property(GLOBAL PROPERTY BLA_TORCH_TEST_PCH ${name})
      bla_torch_precompiled_header(${name})
    endif()
  endif()
endfunction()

# common, eeg, actions, eval, sim, io, lm, encoder, policy, dashboard
bla_unit_test(test_common LIBS bla_common)
bla_unit_test(test_alignment LIBS bla_eeg)
bla_unit_test(test_bnci_mat LIBS bla_eeg PkgConfig::MATIO)  # writes .mat files with matio itself
bla_unit_test(test_csp_lda LIBS bla_eeg)
bla_unit_test(test_gdf LIBS bla_eeg ${BIOSIG_LIBRARY})       # reads back with libbiosig itself
bla_unit_test(test_gdf_stream LIBS bla_eeg)
bla_unit_test(test_excerpt_compare LIBS bla_eeg)
bla_unit_test(test_cue_paradigm LIBS bla_eeg)
bla_unit_test(test_dataset LIBS bla_eeg)
bla_unit_test(test_montage LIBS bla_eeg)
bla_unit_test(test_replay LIBS bla_eeg)
bla_unit_test(test_acquisition LIBS bla_eeg)  # on eegdev's datafile plugin
bla_unit_test(test_synthetic LIBS bla_eeg)
bla_unit_test(test_window_stream LIBS bla_eeg)
bla_unit_test(test_actions LIBS bla_actions)
bla_unit_test(test_evaluation LIBS bla_eval)
bla_unit_test(test_soak LIBS bla_eval)
bla_unit_test(test_instruction LIBS bla_actions)
bla_unit_test(test_sim LIBS bla_sim bla_actions)
bla_unit_test(test_controller LIBS bla_sim)
bla_unit_test(test_validation LIBS bla_sim)
bla_unit_test(test_safetensors LIBS bla_io bla_lm)  # and the Qwen3 config.json beside the weights
bla_unit_test(test_kernels LIBS bla_lm)
bla_unit_test(test_qwen3 LIBS bla_lm)
bla_unit_test(test_tokenizer LIBS bla_lm)
bla_unit_test(test_gguf TOOL LIBS bla_lm bla_llama_cpp_harness)
bla_unit_test(test_encoder LIBS bla_encoder)
bla_unit_test(test_policy LIBS bla_policy)
bla_unit_test(test_live_policy LIBS bla_policy)
bla_unit_test(test_dashboard LIBS bla_dashboard)
# every file reader against seeded mutants of the files the project writes (crashes, hangs,
# allocations beyond the file's size, errors that do not name the file)
bla_unit_test(test_fuzz_readers LIBS bla_eeg bla_io bla_lm bla_sim bla_policy nlohmann_json::nlohmann_json)
# the `bla` tool's commands
bla_unit_test(test_cli TOOL LIBS bla_common)
bla_unit_test(test_cli_encode TOOL LIBS bla_encoder)
bla_unit_test(test_cli_eval TOOL LIBS bla_policy)
bla_unit_test(test_cli_lm TOOL LIBS bla_lm)
bla_unit_test(test_cli_model TOOL LIBS bla_policy)  # bla attach-encoder on the bundled models
# train (LibTorch): the runtime against LibTorch, and the trainers
bla_unit_test(test_torch_bla_export LIBS bla_train)
bla_unit_test(test_torch_bla_model LIBS bla_train)
bla_unit_test(test_torch_bla_trainer TOOL LIBS bla_train)
bla_unit_test(test_torch_brain_cache TOOL LIBS bla_train)
bla_unit_test(test_torch_distributed TOOL LIBS bla_train)
bla_unit_test(test_torch_train_files TOOL LIBS bla_train)
bla_unit_test(test_torch_encoder LIBS bla_train)
bla_unit_test(test_torch_encoder_trainer LIBS bla_train)
bla_unit_test(test_torch_encoders LIBS bla_train)
bla_unit_test(test_torch_fft_conv LIBS bla_train)
bla_unit_test(test_torch_qwen3 LIBS bla_train)
bla_unit_test(test_torch_replicas LIBS bla_train)

# A new test file needs its line above: the libraries it tests are part of its definition.
foreach(src ${BLA_UNIT_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  if(NOT name IN_LIST BLA_DECLARED_UNIT_TESTS)
    message(FATAL_ERROR "test/unit/${name}.cpp has no bla_unit_test(${name} LIBS ...) line in CMakeLists.txt")
  endif()
endforeach()

# rostests and launch-file checks
if(BLA_WITH_ROS AND CATKIN_ENABLE_TESTING)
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
  # Each test/ros/<name>.test runs the gtest client <name>_rostest (test/ros/<name>.cpp,
  # the type its <test> element names) against the nodes it starts.
  file(GLOB BLA_ROS_TESTS CONFIGURE_DEPENDS test/ros/*.test)
  foreach(t ${BLA_ROS_TESTS})
    get_filename_component(name ${t} NAME_WE)
    add_rostest_gtest(${name}_rostest ${t} test/ros/${name}.cpp)
    target_link_libraries(${name}_rostest bla_ros)
    add_dependencies(${name}_rostest ${PROJECT_NAME}_generate_messages_cpp bla ${BLA_NODE_TARGETS})
    target_compile_definitions(${name}_rostest PRIVATE BLA_TOOL="$<TARGET_FILE:bla>"
      BLA_EEG_REPLAY="$<TARGET_FILE:eeg_replay>"
      BLA_EEG_ACQUISITION="$<TARGET_FILE:eeg_acquisition>" BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
  endforeach()
  # The demo's network: scripts/demo itself, run headless, must listen on the loopback alone
  # (a gtest that starts the demo, not a rostest: the demo starts its own master).
  catkin_add_gtest(demo_loopback test/ros/demo_loopback.cpp)
  target_link_libraries(demo_loopback GTest::gtest_main)
  add_dependencies(demo_loopback bla_loopback_only ${BLA_NODE_TARGETS})
  target_compile_options(demo_loopback PRIVATE ${BLA_WARNINGS})
  target_compile_definitions(demo_loopback PRIVATE BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}"
    BLA_LOOPBACK_LIBRARY="$<TARGET_FILE:bla_loopback_only>")
  # The calibration loop end to end (scripts/calibration_loop: record through eegdev, train,
  # attach, fly). Built with the tests, not run by run_tests: it waits on a real-time device for
  # minutes, and scripts/test runs it beside them. It trains an encoder: LibTorch builds only.
  if(TARGET bla_train)
    catkin_add_executable_with_gtest(calibration_loop_test test/ros/calibration_loop_test.cpp EXCLUDE_FROM_ALL)
    add_dependencies(tests calibration_loop_test)
    target_link_libraries(calibration_loop_test bla_eeg nlohmann_json::nlohmann_json GTest::gtest_main)
    add_dependencies(calibration_loop_test bla ${BLA_NODE_TARGETS})
    target_compile_options(calibration_loop_test PRIVATE ${BLA_WARNINGS})
    target_compile_definitions(calibration_loop_test PRIVATE BLA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
  endif()
endif()

if(BLA_WITH_ROS)
  # Every library, the tool and the nodes (their interface names), the headers and the
  # package's data.
  set(BLA_INSTALL_TARGETS bla_common bla_eeg bla_actions bla_eval bla_sim bla_io bla_lm bla_encoder bla_policy bla_ros bla
    bla_loopback_only)
  if(TARGET bla_dashboard)
    list(APPEND BLA_INSTALL_TARGETS bla_dashboard)
  endif()
  if(TARGET bla_train)
    list(APPEND BLA_INSTALL_TARGETS bla_train)
  endif()
  list(APPEND BLA_INSTALL_TARGETS ${BLA_NODE_TARGETS})
  install(TARGETS ${BLA_INSTALL_TARGETS} ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
    LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
  install(DIRECTORY include/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION})
  install(DIRECTORY launch config urdf models DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
endif()
