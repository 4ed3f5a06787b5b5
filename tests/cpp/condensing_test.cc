#include "modemap/condensing.hpp"

#include "test_util.h"

namespace modemap {
namespace {

// The Python comparison (1e-9) is tests/test_core_condensing.py; here the structural facts.
TEST(CondensingTest, PredictsTheTrajectoryCost) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  const auto& z = map.sequences.back().modes;
  CondensedQp qp = Condense(map, z);
  const int n = map.n, m = map.m, N = map.horizon;
  ASSERT_EQ(qp.H.rows(), N * m);
  EXPECT_LT((qp.H - qp.H.transpose()).norm(), 1e-12);
  Eigen::VectorXd x = map.sequences.back().vertices.row(0).transpose();
  Eigen::VectorXd u = Eigen::VectorXd::LinSpaced(N * m, -0.5, 0.5);
  // Roll the dynamics forward and sum (2a) directly.
  double cost = 0.0;
  Eigen::VectorXd xt = x;
  for (int t = 0; t < N; ++t) {
    const Mode& md = map.modes[z[t]];
    Eigen::VectorXd ut = u.segment(t * m, m);
    cost += xt.dot(map.Q * xt) + ut.dot(map.R * ut);
    xt = md.A * xt + md.B * ut + md.c;
  }
  cost += xt.dot(map.P * xt);
  EXPECT_NEAR(qp.Cost(u, x), cost, 1e-9 * std::max(1.0, cost));
  EXPECT_EQ(qp.G.rows(), [&] {
    int rows = map.terminal_set.rows();
    for (int t = 0; t < N; ++t) rows += map.modes[z[t]].domain.rows();
    return rows;
  }());
  (void)n;
}

TEST(CondensingTest, RefusesBadSequences) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  EXPECT_THROW(Condense(map, {0, 0}), std::invalid_argument);
  std::vector<int> z(map.horizon, 0);
  z[3] = map.n_modes();
  EXPECT_THROW(Condense(map, z), std::invalid_argument);
}

}  // namespace
}  // namespace modemap
