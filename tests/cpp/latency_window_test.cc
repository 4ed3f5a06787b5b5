#include "modemap/latency_window.hpp"

#include <stdexcept>

#include "test_util.h"

namespace modemap {
namespace {

TEST(LatencyWindowTest, NearestRankPercentilesOfTheWindow) {
  LatencyWindow w(100);
  EXPECT_EQ(w.Percentile(0.5), 0.0);        // empty
  for (int i = 100; i >= 1; --i) w.Add(i);  // 1 .. 100 in reverse order
  EXPECT_EQ(w.count(), 100u);
  EXPECT_EQ(w.Percentile(0.5), 50.0);
  EXPECT_EQ(w.Percentile(0.99), 99.0);
  EXPECT_EQ(w.Percentile(1.0), 100.0);
  EXPECT_EQ(w.Percentile(0.0), 1.0);
  EXPECT_EQ(w.Max(), 100.0);
}

TEST(LatencyWindowTest, OldSamplesLeaveTheWindowButNotTheMaximum) {
  LatencyWindow w(4);
  w.Add(1000.0);
  for (int i = 1; i <= 4; ++i) w.Add(i);
  EXPECT_EQ(w.count(), 4u);
  EXPECT_EQ(w.Percentile(1.0), 4.0);  // 1000 left the window
  EXPECT_EQ(w.Percentile(0.5), 2.0);
  EXPECT_EQ(w.Max(), 1000.0);  // since construction
  w.Clear();
  EXPECT_EQ(w.count(), 0u);
  EXPECT_EQ(w.Max(), 0.0);
  w.Add(7.0);
  EXPECT_EQ(w.Percentile(0.99), 7.0);
  EXPECT_THROW(LatencyWindow(0), std::invalid_argument);
}

}  // namespace
}  // namespace modemap
