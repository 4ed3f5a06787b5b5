# modemap-sim and modemap-controller (issue 5): the two LCM programs.
#
# The message bindings (target modemap_lcmtypes) come from lcm_types/CMakeLists.txt; without
# LCM there are none and the programs are skipped (that file says so).
if(NOT TARGET modemap_lcmtypes)
  return()
endif()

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
  install(TARGETS modemap-sim modemap-controller RUNTIME DESTINATION ${SKBUILD_SCRIPTS_DIR}
          COMPONENT programs)
else()
  install(TARGETS modemap-sim modemap-controller RUNTIME DESTINATION bin COMPONENT programs)
endif()

# Strict decoding and its fuzzing (ctest).
if(MODEMAP_BUILD_TESTS)
  enable_testing()  # the top level enables it only after this directory is added
  add_executable(modemap_lcm_decode_test decode_fuzz_test.cpp)
  target_link_libraries(modemap_lcm_decode_test PRIVATE modemap::core modemap_lcmtypes)
  target_compile_options(modemap_lcm_decode_test PRIVATE -Wall -Wextra)
  add_test(NAME lcm_decode COMMAND modemap_lcm_decode_test)
  # The state input rule (state_filter.hpp) as properties over random message sequences.
  add_executable(modemap_state_filter_test state_filter_test.cpp)
  target_compile_options(modemap_state_filter_test PRIVATE -Wall -Wextra)
  add_test(NAME state_filter COMMAND modemap_state_filter_test)
endif()
