add_library(modemap_core STATIC
  src/map_file.cpp
  src/pwa_model.cpp
  src/condensing.cpp
  src/qp_solver.cpp
  src/qp_daqp.cpp
  src/qp_osqp.cpp
  src/controller.cpp
  src/exact_miqp.cpp
  src/reachable_boxes.cpp
  src/condensed_miqp_model.cpp
  src/hull_distance.cpp
  src/convex_envelope.cpp
  src/latency_window.cpp
  src/plan.cpp
  src/sequence_bound.cpp
  src/sequence_qp_store.cpp
  src/region_index.cpp
  src/candidate_scan.cpp
  src/task_pool.cpp)
add_library(modemap::core ALIAS modemap_core)
target_include_directories(modemap_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${MODEMAP_INSTALL_INCLUDEDIR}>)
target_link_libraries(modemap_core PUBLIC Eigen3::Eigen Threads::Threads
                      PRIVATE modemap::osqp modemap::daqp)
target_compile_options(modemap_core PRIVATE -Wall -Wextra)
# Header-only: its include directory only, so the exported static core needs no JSON target.
target_include_directories(modemap_core PRIVATE
  $<TARGET_PROPERTY:nlohmann_json::nlohmann_json,INTERFACE_INCLUDE_DIRECTORIES>)
