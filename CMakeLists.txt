cmake_minimum_required(VERSION 3.18)
project(modemap VERSION 0.1.0 LANGUAGES C CXX)
# The C++ controller core (cpp/), the programs (cpp/programs/, LCM) and the Python extension.
#
# Targets:
#   modemap_core   (alias modemap::core)  static library: map loader, PWA model, condensing,
#                                         QP workspaces (OSQP, DAQP), Algorithm 1 controller
#   core                                  pybind11 module modemap.core (MODEMAP_BUILD_PYTHON)
#   modemap_*_test                        gtest binaries run by ctest (MODEMAP_BUILD_TESTS)
# The C dependencies come from tools/build_deps.sh, found under MODEMAP_DEPS_PREFIX.

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_C_FLAGS_RELEASE "-O2 -DNDEBUG")

if(DEFINED SKBUILD)
  set(_modemap_default_python ON)
  set(_modemap_default_tests OFF)
else()
  set(_modemap_default_python OFF)
  set(_modemap_default_tests ON)
endif()
option(MODEMAP_BUILD_PYTHON "Build the pybind11 module modemap.core" ${_modemap_default_python})
option(MODEMAP_BUILD_TESTS "Build the gtest tests (ctest)" ${_modemap_default_tests})
option(MODEMAP_SANITIZE "Build with -fsanitize=address,undefined" OFF)
set(MODEMAP_DEPS_PREFIX "${CMAKE_CURRENT_SOURCE_DIR}/.cache/deps/install" CACHE PATH
    "Install prefix of OSQP and DAQP built by tools/build_deps.sh")
if(DEFINED ENV{MODEMAP_DEPS_PREFIX})
  set(MODEMAP_DEPS_PREFIX "$ENV{MODEMAP_DEPS_PREFIX}" CACHE PATH "" FORCE)
endif()

if(MODEMAP_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)
# Header-only JSON parser for the map metadata (Debian nlohmann-json3-dev; tools/setup.sh).
find_package(nlohmann_json 3.2 REQUIRED)

# OSQP 0.6.3 and DAQP: static PIC libraries from tools/build_deps.sh.
find_library(MODEMAP_OSQP_LIB NAMES libosqp.a osqp PATHS "${MODEMAP_DEPS_PREFIX}/lib" NO_DEFAULT_PATH)
find_library(MODEMAP_DAQP_LIB NAMES libdaqp.a daqp PATHS "${MODEMAP_DEPS_PREFIX}/lib" NO_DEFAULT_PATH)
if(NOT MODEMAP_OSQP_LIB OR NOT MODEMAP_DAQP_LIB)
  message(FATAL_ERROR "OSQP/DAQP not found under MODEMAP_DEPS_PREFIX=${MODEMAP_DEPS_PREFIX}; "
                      "run tools/build_deps.sh first")
endif()
add_library(modemap_osqp STATIC IMPORTED)
set_target_properties(modemap_osqp PROPERTIES IMPORTED_LOCATION "${MODEMAP_OSQP_LIB}"
  INTERFACE_INCLUDE_DIRECTORIES "${MODEMAP_DEPS_PREFIX}/include/osqp"
  INTERFACE_LINK_LIBRARIES "m;${CMAKE_DL_LIBS}")
add_library(modemap_daqp STATIC IMPORTED)
set_target_properties(modemap_daqp PROPERTIES IMPORTED_LOCATION "${MODEMAP_DAQP_LIB}"
  INTERFACE_INCLUDE_DIRECTORIES "${MODEMAP_DEPS_PREFIX}/include/daqp"
  INTERFACE_LINK_LIBRARIES "m")

add_subdirectory(cpp)

# The LCM programs (issue 5) build against modemap::core.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/programs/CMakeLists.txt)
  add_subdirectory(cpp/programs)
endif()

# find_package(modemap) for outside consumers: the static core, its headers and the two static
# solver libraries it links (tests/cpp/consumer checks it). Not part of the Python wheel.
if(NOT DEFINED SKBUILD)
  include(CMakePackageConfigHelpers)
  set_target_properties(modemap_core PROPERTIES EXPORT_NAME core)
  install(TARGETS modemap_core EXPORT modemapTargets ARCHIVE DESTINATION lib)
  install(DIRECTORY cpp/include/modemap DESTINATION include)
  install(FILES "${MODEMAP_OSQP_LIB}" "${MODEMAP_DAQP_LIB}" DESTINATION lib/modemap)
  install(EXPORT modemapTargets NAMESPACE modemap:: DESTINATION lib/cmake/modemap)
  configure_package_config_file(cmake/modemapConfig.cmake.in
    "${CMAKE_CURRENT_BINARY_DIR}/modemapConfig.cmake" INSTALL_DESTINATION lib/cmake/modemap)
  write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/modemapConfigVersion.cmake"
    COMPATIBILITY SameMinorVersion)
  install(FILES "${CMAKE_CURRENT_BINARY_DIR}/modemapConfig.cmake"
                "${CMAKE_CURRENT_BINARY_DIR}/modemapConfigVersion.cmake" DESTINATION lib/cmake/modemap)
endif()

if(MODEMAP_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  add_subdirectory(tests/cpp)
endif()

if(MODEMAP_BUILD_PYTHON)
  find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(core cpp/python/core_module.cpp cpp/python/exact_miqp_module.cpp)
  target_link_libraries(core PRIVATE modemap::core)
  install(TARGETS core DESTINATION modemap)
endif()
