#include "modemap/plan.hpp"

#include <cmath>
#include <limits>

#include "test_util.h"

namespace modemap {
namespace {

// A scalar map: x+ = 2 x + u + c_i, X_g = [-1, 1], K = -0.5, horizon 3.
ModeSequenceMap ScalarMap() {
  ModeSequenceMap map;
  map.n = 1;
  map.m = 1;
  map.horizon = 3;
  for (double c : {0.0, 0.25}) {
    Mode md;
    md.A = Eigen::MatrixXd::Constant(1, 1, 2.0);
    md.B = Eigen::MatrixXd::Constant(1, 1, 1.0);
    md.c = Eigen::VectorXd::Constant(1, c);
    map.modes.push_back(md);
  }
  map.K = Eigen::MatrixXd::Constant(1, 1, -0.5);
  map.terminal_set.A = (Eigen::MatrixXd(2, 1) << 1.0, -1.0).finished();
  map.terminal_set.b = Eigen::VectorXd::Ones(2);
  return map;
}

TEST(PlanTest, ShiftSequenceAppendsModeOneAndMayAlias) {
  const std::vector<int> z = {3, 1, 2, 4};
  std::vector<int> out(4);
  ShiftSequence(z.data(), 4, 1, out.data());
  EXPECT_EQ(out, (std::vector<int>{1, 2, 4, 0}));
  ShiftSequence(z.data(), 4, 3, out.data());
  EXPECT_EQ(out, (std::vector<int>{4, 0, 0, 0}));
  ShiftSequence(z.data(), 4, 4, out.data());
  EXPECT_EQ(out, (std::vector<int>{0, 0, 0, 0}));
  std::vector<int> same = z;
  ShiftSequence(same.data(), 4, 2, same.data());
  EXPECT_EQ(same, (std::vector<int>{2, 4, 0, 0}));
}

TEST(PlanTest, AdoptShiftAndAdvance) {
  Plan plan(3, 1);
  EXPECT_FALSE(plan.valid());
  plan.Adopt({1, 0, 1}, (Eigen::VectorXd(3) << 0.5, -0.25, 0.125).finished());
  EXPECT_TRUE(plan.valid());
  EXPECT_EQ(plan.remaining(), 2);
  std::vector<int> shifted(3);
  plan.Shifted(shifted.data());
  EXPECT_EQ(shifted, (std::vector<int>{0, 1, 0}));
  plan.Advance();
  EXPECT_EQ(plan.remaining(), 1);
  EXPECT_EQ(plan.z(), (std::vector<int>{0, 1, 0}));
  EXPECT_EQ(plan.u()[0], -0.25);
  EXPECT_EQ(plan.u()[1], 0.125);
  EXPECT_EQ(plan.u()[2], 0.0);
  // The prediction uses mode z_0 = 0 and u_0 = -0.25: 2 * 1 - 0.25 + 0.
  const ModeSequenceMap map = ScalarMap();
  Eigen::VectorXd next(1);
  plan.Predict(map, Eigen::VectorXd::Ones(1), &next);
  EXPECT_EQ(next[0], 1.75);
  plan.Predict(map, Eigen::VectorXd::Constant(1, std::numeric_limits<double>::infinity()), &next);
  EXPECT_TRUE(std::isinf(next[0]));  // not finite: the state itself
}

TEST(PlanTest, FallbacksInOrderShiftedPlanLqrSafeDefault) {
  const ModeSequenceMap map = ScalarMap();
  Plan plan(3, 1);
  plan.Adopt({1, 1, 1}, (Eigen::VectorXd(3) << 1.0, 2.0, 3.0).finished());
  const Eigen::VectorXd safe = Eigen::VectorXd::Constant(1, 9.0);
  Eigen::VectorXd u(1), inside = Eigen::VectorXd::Constant(1, 0.5),
                        outside = Eigen::VectorXd::Constant(1, 5.0);
  std::vector<int> seq;
  EXPECT_EQ(ApplyFallback(&plan, map, &inside, 1e-9, safe, &u, &seq), Fallback::kShiftedPlan);
  EXPECT_EQ(u[0], 2.0);
  EXPECT_EQ(seq, (std::vector<int>{1, 1, 0}));
  EXPECT_EQ(ApplyFallback(&plan, map, &inside, 1e-9, safe, &u, &seq), Fallback::kShiftedPlan);
  EXPECT_EQ(u[0], 3.0);
  EXPECT_EQ(plan.remaining(), 0);
  // Used up: the terminal LQR law in X_g, then the safe default (outside X_g, or refused x).
  EXPECT_EQ(ApplyFallback(&plan, map, &inside, 1e-9, safe, &u, &seq), Fallback::kLqr);
  EXPECT_FALSE(plan.valid());
  EXPECT_EQ(u[0], -0.25);
  EXPECT_EQ(ApplyFallback(&plan, map, &outside, 1e-9, safe, &u, &seq), Fallback::kSafeDefault);
  EXPECT_EQ(u[0], 9.0);
  EXPECT_EQ(ApplyFallback(&plan, map, nullptr, 1e-9, safe, &u, &seq), Fallback::kSafeDefault);
  EXPECT_STREQ(FallbackName(Fallback::kShiftedPlan), "shifted_plan");
}

}  // namespace
}  // namespace modemap
