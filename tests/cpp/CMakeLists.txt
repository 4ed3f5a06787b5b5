# gtest binaries of the C++ core, run by ctest. Map files come from tests/core_maps.py through the
# environment variable MODEMAP_TEST_MAP_DIR (tests/test_core_ctest.py sets it); without it the
# tests that need a map are skipped.
function(modemap_test name)
  add_executable(${name} ${name}.cc ${ARGN})
  target_link_libraries(${name} PRIVATE modemap::core GTest::gtest GTest::gtest_main)
  if(MODEMAP_SANITIZE)
    target_compile_definitions(${name} PRIVATE MODEMAP_SANITIZE=1)
  endif()
  add_test(NAME ${name} COMMAND ${name})
endfunction()

modemap_test(map_file_test)
modemap_test(condensing_test)
modemap_test(qp_solver_test)
modemap_test(controller_test)
modemap_test(pwa_model_test)
modemap_test(hull_distance_test)
