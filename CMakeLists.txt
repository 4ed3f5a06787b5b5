cmake_minimum_required(VERSION 3.18)
project(modemap VERSION 0.1.0 LANGUAGES C CXX)
# The C++ controller core (cpp/), the programs (cpp/programs/, LCM) and the Python extension.
#
# Targets:
#   modemap_core   (alias modemap::core)  static library: map loader, PWA model, condensing,
#                                         QP workspaces (OSQP, DAQP), Algorithm 1 controller
#   core                                  pybind11 module modemap.core (MODEMAP_BUILD_PYTHON)
#   modemap_*_test                        gtest binaries run by ctest (MODEMAP_BUILD_TESTS)
#   modemap_lcmtypes (modemap::messages)   lcm_types/: generated C++/Python bindings
# The C dependencies: cmake/modemap_deps.cmake (pinned PyPI sdists of OSQP and DAQP).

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
else()
  set(_modemap_default_python OFF)
endif()
option(MODEMAP_BUILD_PYTHON "Build the pybind11 module modemap.core" ${_modemap_default_python})
# Off by default: a user who wants the library needs no GTest. The project's own test command
# (pytest tests/test_core_ctest.py, run by tools/test.sh) turns it on.
option(MODEMAP_BUILD_TESTS "Build the gtest tests (ctest)" OFF)
option(MODEMAP_SANITIZE "Build with -fsanitize=address,undefined" OFF)

if(MODEMAP_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)
# Header-only JSON parser for the map metadata (Debian nlohmann-json3-dev; tools/setup.sh).
find_package(nlohmann_json 3.2 REQUIRED)

# OSQP 0.6 and DAQP (static, PIC) from pinned, sha256-checked PyPI sdists (cmake/modemap_deps.cmake):
# MODEMAP_DEPS_PREFIX if set (or $MODEMAP_DEPS_PREFIX), else the prefix tools/build_deps.sh made
# in this source tree when it is there and current, else built here in the build tree.
include(cmake/modemap_deps.cmake)
set(MODEMAP_DEPS_PREFIX "$ENV{MODEMAP_DEPS_PREFIX}" CACHE PATH
    "Prefix of OSQP/DAQP (built there if missing); empty: .cache/deps/install if current, else the build tree")
set(_modemap_deps_prefix "${MODEMAP_DEPS_PREFIX}")
if(NOT _modemap_deps_prefix)
  set(_src_prefix "${CMAKE_CURRENT_SOURCE_DIR}/.cache/deps/install")
  set(_have "")
  if(EXISTS "${_src_prefix}/.stamp")
    file(READ "${_src_prefix}/.stamp" _have)
    string(STRIP "${_have}" _have)
  endif()
  if(_have STREQUAL MODEMAP_DEPS_STAMP)
    set(_modemap_deps_prefix "${_src_prefix}")
  else()
    set(_modemap_deps_prefix "${CMAKE_CURRENT_BINARY_DIR}/_deps/install")
  endif()
endif()
if(NOT DEFINED MODEMAP_JOBS)
  set(MODEMAP_JOBS "$ENV{MODEMAP_JOBS}")
endif()
modemap_build_deps(PREFIX "${_modemap_deps_prefix}" WORK "${CMAKE_CURRENT_BINARY_DIR}/_deps"
  DOWNLOAD_DIRS "${CMAKE_CURRENT_BINARY_DIR}/_deps/download" "${CMAKE_CURRENT_SOURCE_DIR}/.cache/deps"
  GENERATOR "${CMAKE_GENERATOR}" C_COMPILER "${CMAKE_C_COMPILER}" JOBS "${MODEMAP_JOBS}")
set(MODEMAP_OSQP_LIB "${_modemap_deps_prefix}/lib/libosqp.a")
set(MODEMAP_DAQP_LIB "${_modemap_deps_prefix}/lib/libdaqp.a")
add_library(modemap::osqp STATIC IMPORTED)
set_target_properties(modemap::osqp PROPERTIES IMPORTED_LOCATION "${MODEMAP_OSQP_LIB}"
  INTERFACE_INCLUDE_DIRECTORIES "${_modemap_deps_prefix}/include/osqp"
  INTERFACE_LINK_LIBRARIES "m;${CMAKE_DL_LIBS}")
add_library(modemap::daqp STATIC IMPORTED)
set_target_properties(modemap::daqp PROPERTIES IMPORTED_LOCATION "${MODEMAP_DAQP_LIB}"
  INTERFACE_INCLUDE_DIRECTORIES "${_modemap_deps_prefix}/include/daqp"
  INTERFACE_LINK_LIBRARIES "m")

# Where the C++ package installs: a prefix's lib/ and include/, or, in the Python wheel, under
# the package (modemap/lib, modemap/include; relative to the wheel's root, the install prefix).
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
if(DEFINED SKBUILD)
  set(MODEMAP_INSTALL_LIBDIR modemap/lib)
  set(MODEMAP_INSTALL_INCLUDEDIR modemap/include)
else()
  set(MODEMAP_INSTALL_LIBDIR ${CMAKE_INSTALL_LIBDIR})
  set(MODEMAP_INSTALL_INCLUDEDIR ${CMAKE_INSTALL_INCLUDEDIR})
endif()

add_subdirectory(cpp)

# The message types (modemap_lcmtypes) and the LCM programs (issue 5) against modemap::core.
add_subdirectory(lcm_types)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/programs/CMakeLists.txt)
  add_subdirectory(cpp/programs)
endif()

# find_package(modemap) for outside consumers (docs/cpp-core.md; tests/cpp/consumer checks it):
#   modemap::core      component `library`: the static core, its headers, the two static solver
#                      libraries it links (as modemap::osqp, modemap::daqp), this config
#   modemap::messages  component `messages`: generated C++ headers of lcm_types/*.lcm + LCM
#   modemap-sim, modemap-controller   component `programs`
# Installed (cmake --install BUILD --prefix P [--component C]), exported from the build tree
# (-Dmodemap_DIR=BUILD), and inside the Python wheel under the package: modemap/include,
# modemap/lib, the config in modemap/lib/cmake/modemap (`modemap --cmake-dir` prints it).
set(_cmake_dir ${MODEMAP_INSTALL_LIBDIR}/cmake/modemap)
set_target_properties(modemap_core PROPERTIES EXPORT_NAME core)
install(TARGETS modemap_core EXPORT modemapTargets
        ARCHIVE DESTINATION ${MODEMAP_INSTALL_LIBDIR} COMPONENT library)
install(DIRECTORY cpp/include/modemap DESTINATION ${MODEMAP_INSTALL_INCLUDEDIR} COMPONENT library)
install(FILES "${MODEMAP_OSQP_LIB}" "${MODEMAP_DAQP_LIB}"
        DESTINATION ${MODEMAP_INSTALL_LIBDIR}/modemap COMPONENT library)
if(NOT DEFINED SKBUILD)  # the wheel has them in modemap/licenses (below)
  install(FILES "${_modemap_deps_prefix}/include/osqp/LICENSE" DESTINATION ${CMAKE_INSTALL_DOCDIR}/osqp
          COMPONENT library)
  install(FILES "${_modemap_deps_prefix}/include/daqp/LICENSE" DESTINATION ${CMAKE_INSTALL_DOCDIR}/daqp
          COMPONENT library)
endif()
install(EXPORT modemapTargets NAMESPACE modemap:: DESTINATION ${_cmake_dir} COMPONENT library)
export(TARGETS modemap_core NAMESPACE modemap:: FILE ${PROJECT_BINARY_DIR}/modemapTargets.cmake)
write_basic_package_version_file("${PROJECT_BINARY_DIR}/modemapConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion)
# One template, two configs: the installed one finds the solver libraries beside itself, the
# build tree's where they were built. PACKAGE_PREFIX_DIR is the install prefix (the wheel's
# root: site-packages), computed from the config's own place.
set(MODEMAP_CONFIG_SOLVER_DIR "\${PACKAGE_PREFIX_DIR}/${MODEMAP_INSTALL_LIBDIR}/modemap")
configure_package_config_file(cmake/modemapConfig.cmake.in
  "${PROJECT_BINARY_DIR}/install-config/modemapConfig.cmake" INSTALL_DESTINATION ${_cmake_dir})
install(FILES "${PROJECT_BINARY_DIR}/install-config/modemapConfig.cmake"
              "${PROJECT_BINARY_DIR}/modemapConfigVersion.cmake"
        DESTINATION ${_cmake_dir} COMPONENT library)
set(MODEMAP_CONFIG_SOLVER_DIR "${_modemap_deps_prefix}/lib")
configure_package_config_file(cmake/modemapConfig.cmake.in
  "${PROJECT_BINARY_DIR}/modemapConfig.cmake" INSTALL_DESTINATION "${PROJECT_BINARY_DIR}"
  INSTALL_PREFIX "${PROJECT_BINARY_DIR}")

if(MODEMAP_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  add_subdirectory(tests/cpp)
endif()

if(MODEMAP_BUILD_PYTHON)
  find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(core cpp/python/core_module.cpp cpp/python/exact_miqp_module.cpp
                    cpp/python/hull_module.cpp)
  target_link_libraries(core PRIVATE modemap::core)
  install(TARGETS core DESTINATION modemap)
endif()

# The wheel's package data besides lcm_types/ (lcm_types/CMakeLists.txt): the committed maps,
# which `modemap demo` uses (python/modemap/resources.py finds them).
if(DEFINED SKBUILD)
  install(DIRECTORY maps/ DESTINATION modemap/maps FILES_MATCHING PATTERN "*.modemap" PATTERN "*.md")
  # OSQP and DAQP are linked into the module and the programs: their licences go along.
  install(FILES "${_modemap_deps_prefix}/include/osqp/LICENSE" DESTINATION modemap/licenses/osqp)
  install(FILES "${_modemap_deps_prefix}/include/daqp/LICENSE" DESTINATION modemap/licenses/daqp)
endif()
