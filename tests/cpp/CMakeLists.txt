# gtest binaries of the C++ core, run by ctest. Map files come from tests/core_maps.py through the
# environment variable MODEMAP_TEST_MAP_DIR (tests/test_core_ctest.py sets it); without it the
# tests that need a map are skipped.
function(modemap_test name)
  add_executable(${name} ${name}.cc ${ARGN})
  target_link_libraries(${name} PRIVATE modemap::core GTest::gtest GTest::gtest_main)
  # The committed maps (maps/), for tests that need overlapping regions.
  target_compile_definitions(${name} PRIVATE MODEMAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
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
modemap_test(latency_window_test)
modemap_test(plan_test)
modemap_test(sequence_qp_store_test)
modemap_test(sequence_bound_test)
modemap_test(region_index_test)
modemap_test(candidate_scan_test)
modemap_test(task_pool_test)
