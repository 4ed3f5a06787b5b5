# An outside project using the installed modemap (tests/test_core_ctest.py builds it).
cmake_minimum_required(VERSION 3.18)
project(modemap_consumer LANGUAGES C CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(modemap REQUIRED)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE modemap::core)
