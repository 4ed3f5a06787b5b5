# An outside project using modemap: installed (CMAKE_PREFIX_PATH=P) or from a build tree
# (-Dmodemap_DIR=BUILD). tests/test_core_ctest.py builds it in both cases, and with a library-only
# install (no messages: the second program is skipped).
cmake_minimum_required(VERSION 3.18)
project(modemap_consumer LANGUAGES C CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(modemap 0.1 REQUIRED OPTIONAL_COMPONENTS messages)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE modemap::core)
if(TARGET modemap::messages)
  add_executable(messages_consumer messages.cc)
  target_link_libraries(messages_consumer PRIVATE modemap::messages)
endif()
message(STATUS "modemap ${modemap_VERSION}: messages ${modemap_messages_FOUND}")
