// Shared helpers of the C++ core tests.
#pragma once

#include <gtest/gtest.h>

#include <Eigen/Dense>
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

// A committed map of maps/ (the source tree is compiled in: no environment needed).
inline std::string CommittedMapPath(const std::string& file) {
#ifdef MODEMAP_SOURCE_DIR
  return std::string(MODEMAP_SOURCE_DIR) + "/maps/" + file;
#else
  return "";
#endif
}

// Test states of a map: each region's vertex mean and the midpoints from it to its vertices
// (inside), and the points 1.5 times as far (mostly outside).
inline std::vector<Eigen::VectorXd> RegionStates(const Eigen::MatrixXd& V) {
  std::vector<Eigen::VectorXd> out;
  const Eigen::VectorXd mean = V.colwise().mean().transpose();
  out.push_back(mean);
  for (Eigen::Index v = 0; v < V.rows(); ++v) {
    out.push_back(0.5 * (mean + V.row(v).transpose()));
    out.push_back(mean + 1.5 * (V.row(v).transpose() - mean));
  }
  return out;
}

}  // namespace modemap::test
