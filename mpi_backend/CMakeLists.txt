# Shearwater MPI back end: serial shear-warp library, partition geometry, rank pool.
cmake_minimum_required(VERSION 3.20)
project(shearwater CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# -march=native: the hot loops are built for the machine that runs them
# (AVX2/AVX-512 here); SW_PORTABLE=ON drops it for redistributable binaries.
option(SW_PORTABLE "Build without -march=native" OFF)
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
if(NOT SW_PORTABLE)
  add_compile_options(-march=native)
endif()
# Every binary lands in <build>/bin (documented in README.md).
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
add_compile_options(-Wall -Wextra -Wno-unused-parameter)

find_package(PkgConfig REQUIRED)
find_package(ZLIB REQUIRED)
find_package(nlohmann_json 3.2 REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO)
# Frame encoders (io/image_encoders.h): PNG IDAT deflate, libspng (the PNG comparison and the
# tests' decoder), TurboJPEG, WebP.
pkg_check_modules(DEFLATE REQUIRED IMPORTED_TARGET libdeflate)
pkg_check_modules(SPNG REQUIRED IMPORTED_TARGET spng)
pkg_check_modules(TURBOJPEG REQUIRED IMPORTED_TARGET libturbojpeg)
pkg_check_modules(WEBP REQUIRED IMPORTED_TARGET libwebp)
find_package(GTest REQUIRED)

# One library per layer; swcore never includes MPI or ZeroMQ (comm/mpi_comm.cpp and pool/zmq_*.cpp are the edge).
# Sources are picked up by directory; *_test.cpp files are the unit tests beside them.
function(sw_sources out)
  set(files)
  foreach(dir ${ARGN})
    file(GLOB found CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${dir}/*.cpp)
    list(FILTER found EXCLUDE REGEX "_test\\.cpp$")
    list(APPEND files ${found})
  endforeach()
  set(${out} ${files} PARENT_SCOPE)
endfunction()

# Source folders of swcore (a plain variable: every build compiles all of them).
set(SW_CORE_DIRS view transfer render io reference partition composite comm protocol distribution engine pool)
sw_sources(CORE_SOURCES ${SW_CORE_DIRS})
list(FILTER CORE_SOURCES EXCLUDE REGEX "/comm/mpi_comm\\.cpp$")  # MPI code lives in swmpi only
list(FILTER CORE_SOURCES EXCLUDE REGEX "/pool/zmq_[^/]*\\.cpp$")  # ZeroMQ code lives in swpool only
add_library(swcore STATIC ${CORE_SOURCES})
target_include_directories(swcore PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(swcore PUBLIC nlohmann_json::nlohmann_json ZLIB::ZLIB PkgConfig::OIIO
  PkgConfig::DEFLATE PkgConfig::SPNG PkgConfig::TURBOJPEG PkgConfig::WEBP)
# proto/schema/request.json states the request limits once: it is embedded in swcore (protocol/request_schema.cpp
# reads it) and the server reads the same file. Editing the schema re-runs this configure step.
set(SW_REQUEST_SCHEMA ${CMAKE_CURRENT_SOURCE_DIR}/../proto/schema/request.json)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${SW_REQUEST_SCHEMA})
file(READ ${SW_REQUEST_SCHEMA} SW_REQUEST_SCHEMA_TEXT)
configure_file(src/protocol/request_schema_text.h.in ${CMAKE_CURRENT_BINARY_DIR}/generated/protocol/request_schema_text.h
  @ONLY)
target_include_directories(swcore PUBLIC ${CMAKE_CURRENT_BINARY_DIR}/generated)

add_executable(swrender src/cmd/swrender.cpp)
target_link_libraries(swrender PRIVATE swcore CLI11::CLI11)

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/src/cmd/swpartition.cpp)
  add_executable(swpartition src/cmd/swpartition.cpp)
  target_link_libraries(swpartition PRIVATE swcore CLI11::CLI11)
endif()

# Unit tests: every *_test.cpp under src/ in one GoogleTest binary.
set(TEST_SOURCES)
foreach(dir ${SW_CORE_DIRS})
  file(GLOB found CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${dir}/*_test.cpp)
  list(APPEND TEST_SOURCES ${found})
endforeach()
list(FILTER TEST_SOURCES EXCLUDE REGEX "/pool/zmq_[^/]*_test\\.cpp$")  # in swpool_tests (ZeroMQ)
enable_testing()
add_executable(swcore_tests ${TEST_SOURCES} tests/test_main.cpp)
target_link_libraries(swcore_tests PRIVATE swcore GTest::gtest)
target_include_directories(swcore_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/tests)
target_compile_definitions(swcore_tests PRIVATE
  SW_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/.."
  SW_SHARED_DATA="${CMAKE_CURRENT_SOURCE_DIR}/../../shared/data")
include(GoogleTest)
gtest_discover_tests(swcore_tests DISCOVERY_TIMEOUT 60)

# MPI at the edge: comm/mpi_comm.cpp is the only MPI code, in its own library; swcore has no MPI.
option(SW_WITH_MPI "Build swmpi (the MPI communicator) and its mpirun tests" ON)
if(SW_WITH_MPI)
  find_package(MPI REQUIRED COMPONENTS CXX)
  add_library(swmpi STATIC src/comm/mpi_comm.cpp)
  target_link_libraries(swmpi PUBLIC swcore MPI::MPI_CXX)
  add_subdirectory(tests/mpi)
endif()

# Benchmarks (not tests): ours against Lacroute's VolPack, when it is installed.
find_library(VOLPACK_LIB volpack)
if(VOLPACK_LIB AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_volpack.cpp)
  file(GLOB BENCH_VOLPACK_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/volpack_*.cpp)
  add_executable(bench_volpack bench/bench_volpack.cpp ${BENCH_VOLPACK_SOURCES})
  target_link_libraries(bench_volpack PRIVATE swcore CLI11::CLI11 ${VOLPACK_LIB})
endif()

# The rank pool: the engine and the serve loop (in swcore, Communicator only) behind the
# MPI + ZeroMQ edge (pool/zmq_*.cpp: the client socket; the idle ranks sleep on pool/futex_wake_signal).
find_package(cppzmq QUIET)
if(TARGET swmpi AND cppzmq_FOUND)
  file(GLOB POOL_ZMQ_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/pool/zmq_*.cpp)
  list(FILTER POOL_ZMQ_SOURCES EXCLUDE REGEX "_test\\.cpp$")
  add_executable(swpool src/cmd/swpool.cpp ${POOL_ZMQ_SOURCES})
  target_link_libraries(swpool PRIVATE swcore swmpi cppzmq CLI11::CLI11)
  # The ZeroMQ edge's unit tests (src/pool/zmq_*_test.cpp).
  file(GLOB POOL_ZMQ_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/pool/zmq_*_test.cpp)
  add_executable(swpool_tests ${POOL_ZMQ_TESTS} ${POOL_ZMQ_SOURCES} tests/test_main.cpp)
  target_link_libraries(swpool_tests PRIVATE swcore cppzmq GTest::gtest)
  gtest_discover_tests(swpool_tests DISCOVERY_TIMEOUT 60)
endif()
# swrender --method renders through the engine under mpirun.
if(TARGET swmpi)
  target_link_libraries(swrender PRIVATE swmpi)
  target_compile_definitions(swrender PRIVATE SW_HAVE_MPI)
endif()

# Image error against the reference ray caster versus frame time, per method and quality setting
# (docs/quality.md); writes results/error_vs_time.json.
add_executable(bench_error_vs_time bench/bench_error_vs_time.cpp)
target_link_libraries(bench_error_vs_time PRIVATE swcore CLI11::CLI11)

# The per-frame error estimate against the measured error on held-out views (docs/estimate.md);
# writes results/estimate.json.
add_executable(bench_estimate bench/bench_estimate.cpp)
target_link_libraries(bench_estimate PRIVATE swcore CLI11::CLI11)

# Frame encoders side by side (today's OpenImageIO PNG / JPEG, libdeflate PNG, libspng, TurboJPEG,
# WebP) on rendered frames; writes results/bench/encode.{json,md}.
add_executable(bench_encode bench/bench_encode.cpp)
target_link_libraries(bench_encode PRIVATE swcore CLI11::CLI11)

# The final 2D warp alone on real intermediate images (ms per frame, ns per pixel, hashes for A/B
# equality); writes results/bench/warp.json.
add_executable(bench_warp bench/bench_warp.cpp)
target_link_libraries(bench_warp PRIVATE swcore CLI11::CLI11)
target_include_directories(bench_warp PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/tests)

# What placed classes, gradient opacity, crop and clip changes cost (issue 12); writes
# results/bench/classification.json.
add_executable(bench_classification bench/bench_classification.cpp)
target_link_libraries(bench_classification PRIVATE swcore CLI11::CLI11)

# The paper's scaling, measured plus modelled (docs/scaling.md): per-rank work and exact compositing traffic
# per method, P and view (loopback ranks, traced), and the MPI ping-pong that calibrates the network model.
add_executable(bench_scaling bench/bench_scaling.cpp bench/bench_scaling_trace.cpp)
target_link_libraries(bench_scaling PRIVATE swcore CLI11::CLI11)
target_include_directories(bench_scaling PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/tests)
if(TARGET swmpi)
  add_executable(pingpong bench/pingpong.cpp)
  target_link_libraries(pingpong PRIVATE swmpi CLI11::CLI11)
endif()

# What each skip saves, measured with it and without it (issue 13; render/leave_out.h, EngineSettings::leave_out):
# serial rows and engine rows on loopback ranks; writes results/leave_out.json (scripts/leave_out_report.py: .md).
add_executable(bench_leave_out bench/bench_leave_out.cpp)
target_link_libraries(bench_leave_out PRIVATE swcore CLI11::CLI11)
