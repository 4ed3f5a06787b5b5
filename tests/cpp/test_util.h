// Shared helpers of the C++ core tests.
#pragma once

#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

namespace modemap::test {

// Path of a test map written by tests/core_maps.py, or "" when MODEMAP_TEST_MAP_DIR is unset.
inline std::string TestMapPath(const std::string& file = "pendulum_test.modemap") {
  const char* dir = std::getenv("MODEMAP_TEST_MAP_DIR");
  if (!dir || !*dir) return "";
  return std::string(dir) + "/" + file;
}

inline std::vector<std::uint8_t> ReadBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<std::uint8_t>((std::istreambuf_iterator<char>(in)),
                                   std::istreambuf_iterator<char>());
}

#define MODEMAP_REQUIRE_MAP(path)                          \
  const std::string path = ::modemap::test::TestMapPath(); \
  if (path.empty()) GTEST_SKIP() << "MODEMAP_TEST_MAP_DIR not set (run via pytest)";

}  // namespace modemap::test
