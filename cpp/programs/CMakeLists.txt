# modemap-sim and modemap-controller (issue 5): the two LCM programs, and the C++ bindings of the
# message types in lcm_types/, generated here at build time (never committed).
#
# LCM: the Debian packages (liblcm-dev through pkg-config, lcm-gen from liblcm-bin) first; else an
# LCM CMake config (e.g. the PyPI `lcm` wheel's, CMAKE_PREFIX_PATH=<site-packages>/lib/lcm/cmake).
# Without LCM the programs are skipped with a message (the library and the module still build).

set(_lcm_types state_t command_t controller_status_t push_t)
set(_lcm_dir ${PROJECT_SOURCE_DIR}/lcm_types)
set(_gen_dir ${CMAKE_CURRENT_BINARY_DIR}/lcmtypes)

find_package(PkgConfig QUIET)
if(PkgConfig_FOUND)
  pkg_check_modules(LCM QUIET IMPORTED_TARGET lcm)
endif()
find_program(MODEMAP_LCM_GEN lcm-gen)

set(_lcm_target "")
if(LCM_FOUND AND MODEMAP_LCM_GEN)
  set(_lcm_target PkgConfig::LCM)
else()
  find_package(lcm CONFIG QUIET)
  if(lcm_FOUND)
    # The wheel's config exports the targets `lcm` and `lcm-gen` (no namespace).
    if(TARGET lcm::lcm)
      set(_lcm_target lcm::lcm)
    elseif(TARGET lcm)
      set(_lcm_target lcm)
    endif()
    if(NOT MODEMAP_LCM_GEN AND TARGET lcm-gen)
      set(MODEMAP_LCM_GEN $<TARGET_FILE:lcm-gen>)
    endif()
  endif()
endif()
if(NOT _lcm_target OR NOT MODEMAP_LCM_GEN)
  message(WARNING "LCM (liblcm-dev + lcm-gen) not found: modemap-sim and modemap-controller are "
                  "not built. Install liblcm-dev liblcm-bin libglib2.0-dev (tools/setup.sh does).")
  return()
endif()

# lcm-gen --cpp for each type: one header per type under lcmtypes/modemap_lcm/.
set(_headers "")
set(_sources "")
foreach(t ${_lcm_types})
  list(APPEND _headers ${_gen_dir}/modemap_lcm/${t}.hpp)
  list(APPEND _sources ${_lcm_dir}/${t}.lcm)
endforeach()
add_custom_command(
  OUTPUT ${_headers}
  COMMAND ${CMAKE_COMMAND} -E make_directory ${_gen_dir}
  COMMAND ${MODEMAP_LCM_GEN} --cpp --cpp-hpath ${_gen_dir} ${_sources}
  DEPENDS ${_sources}
  COMMENT "lcm-gen: C++ bindings of lcm_types/*.lcm"
  VERBATIM)
add_custom_target(modemap_lcm_cpp DEPENDS ${_headers})
add_library(modemap_lcmtypes INTERFACE)
add_dependencies(modemap_lcmtypes modemap_lcm_cpp)
target_include_directories(modemap_lcmtypes INTERFACE ${_gen_dir})
target_link_libraries(modemap_lcmtypes INTERFACE ${_lcm_target})

foreach(prog modemap-sim modemap-controller)
  string(REPLACE "-" "_" src ${prog})
  add_executable(${prog} ${src}.cpp)
  target_link_libraries(${prog} PRIVATE modemap::core modemap_lcmtypes)
  target_compile_options(${prog} PRIVATE -Wall -Wextra)
  if(MODEMAP_SANITIZE)
    # UBSan's vptr check breaks LCM 1.3's C++ subscription dispatch (even a 10-line program
    # crashes in LCMMHUntypedSubscription::cb_func); ASan and the other UBSan checks stay on.
    target_compile_options(${prog} PRIVATE -fno-sanitize=vptr)
  endif()
endforeach()

# Installed next to the Python entry point (.venv/bin) by scikit-build-core, else into bin/.
if(DEFINED SKBUILD_SCRIPTS_DIR)
  install(TARGETS modemap-sim modemap-controller RUNTIME DESTINATION ${SKBUILD_SCRIPTS_DIR})
else()
  install(TARGETS modemap-sim modemap-controller RUNTIME DESTINATION bin)
endif()

# Strict decoding and its fuzzing (ctest).
if(MODEMAP_BUILD_TESTS)
  enable_testing()  # the top level enables it only after this directory is added
  add_executable(modemap_lcm_decode_test decode_fuzz_test.cpp)
  target_link_libraries(modemap_lcm_decode_test PRIVATE modemap_lcmtypes)
  target_compile_options(modemap_lcm_decode_test PRIVATE -Wall -Wextra)
  add_test(NAME lcm_decode COMMAND modemap_lcm_decode_test)
endif()
