#include "modemap/qp_solver.hpp"

#include <limits>

#include "test_util.h"

namespace modemap {
namespace {

std::shared_ptr<const CondensedQp> QpOf(const ModeSequenceMap& map, int k) {
  return std::make_shared<CondensedQp>(Condense(map, map.sequences[k].modes));
}

// Both backends solve every stored QP at every vertex and at the centroid of its region, agree on
// the cost, and return checked-feasible inputs; repeated (warm) solves equal cold ones.
TEST(QpSolverTest, BackendsAgreeOnEveryStoredQp) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  for (int k = 0; k < static_cast<int>(map.sequences.size()); ++k) {
    auto qp = QpOf(map, k);
    auto daqp = MakeQpWorkspace(QpBackend::kDaqp, qp);
    auto osqp = MakeQpWorkspace(QpBackend::kOsqp, qp);
    const Eigen::MatrixXd& V = map.sequences[k].vertices;
    // Vertices lie on the boundary of X_f^z (degenerate QPs): DAQP solves them exactly, OSQP's
    // infeasibility detection (eps_prim_inf) may not, so OSQP is compared 2% inside.
    const Eigen::VectorXd center = V.colwise().mean().transpose();
    std::vector<Eigen::VectorXd> xs;
    for (Eigen::Index v = 0; v < V.rows(); ++v) xs.push_back(V.row(v).transpose());
    for (Eigen::Index v = 0; v < V.rows(); ++v) {
      auto ws = MakeQpWorkspace(QpBackend::kDaqp, qp);
      EXPECT_EQ(ws->Solve(xs[v]), QpStatus::kSolved) << "vertex " << v << " of sequence " << k;
      xs[v] = center + 0.98 * (xs[v] - center);
    }
    xs.push_back(center);
    for (int pass = 0; pass < 2; ++pass) {
      for (const auto& x : xs) {
        ASSERT_EQ(daqp->Solve(x), QpStatus::kSolved) << "sequence " << k;
        ASSERT_EQ(osqp->Solve(x), QpStatus::kSolved) << "sequence " << k;
        EXPECT_NEAR(daqp->cost(), osqp->cost(), 1e-5 * std::max(1.0, daqp->cost()));
        EXPECT_LE(daqp->violation(), 1e-6);
        auto cold = MakeQpWorkspace(QpBackend::kDaqp, qp);
        ASSERT_EQ(cold->Solve(x), QpStatus::kSolved);
        EXPECT_NEAR(cold->cost(), daqp->cost(), 1e-9 * std::max(1.0, cold->cost()));
      }
    }
  }
}

// DAQP's multipliers give dual cuts (condensing.hpp DualCut) that are lower bounds of the QP's
// cost at every other state and exact (strong duality) at the state they were taken at; OSQP
// reports none; a negative or non-finite multiplier is refused.
TEST(QpSolverTest, DaqpMultipliersGiveDualCutsThatBoundTheCost) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  int exact = 0, bounded = 0, raised = 0;
  for (int k = 0; k < static_cast<int>(map.sequences.size()); ++k) {
    auto qp = QpOf(map, k);
    auto daqp = MakeQpWorkspace(QpBackend::kDaqp, qp);
    auto osqp = MakeQpWorkspace(QpBackend::kOsqp, qp);
    const Eigen::LLT<Eigen::MatrixXd> llt(qp->H);
    const Eigen::MatrixXd& V = map.sequences[k].vertices;
    const Eigen::VectorXd center = V.colwise().mean().transpose();
    std::vector<Eigen::VectorXd> xs;  // points of the region: the vertices pulled inside
    for (Eigen::Index v = 0; v < V.rows(); ++v)
      xs.push_back(center + 0.7 * (V.row(v).transpose() - center));
    std::vector<double> cost(xs.size());
    for (std::size_t i = 0; i < xs.size(); ++i) {
      ASSERT_EQ(daqp->Solve(xs[i]), QpStatus::kSolved);
      cost[i] = daqp->cost();
    }
    ASSERT_EQ(osqp->Solve(xs[0]), QpStatus::kSolved);
    EXPECT_EQ(osqp->multipliers(), nullptr);
    for (std::size_t i = 0; i < xs.size(); ++i) {
      ASSERT_EQ(daqp->Solve(xs[i]), QpStatus::kSolved);
      ASSERT_NE(daqp->multipliers(), nullptr);
      const Eigen::VectorXd lam = *daqp->multipliers();
      ASSERT_EQ(lam.size(), qp->G.rows());
      EXPECT_GE(lam.minCoeff(), 0.0);
      Eigen::VectorXd a(map.n);
      double b = 0.0;
      ASSERT_TRUE(DualCut(*qp, llt, lam, a, &b));
      const auto lower = [&](const Eigen::VectorXd& x) {
        return qp->MinimumCost(x) + a.dot(x) - b;
      };
      EXPECT_NEAR(lower(xs[i]), cost[i], 1e-7 * std::max(1.0, cost[i])) << "sequence " << k;
      exact += lam.maxCoeff() > 0.0;
      for (std::size_t j = 0; j < xs.size(); ++j) {
        EXPECT_LE(lower(xs[j]), cost[j] + 1e-9 * std::max(1.0, cost[j]));
        ++bounded;
        raised += lower(xs[j]) > qp->MinimumCost(xs[j]) + 1e-9;
      }
      Eigen::VectorXd bad = lam;
      bad[0] = -1.0;
      EXPECT_FALSE(DualCut(*qp, llt, bad, a, &b));
      bad[0] = std::numeric_limits<double>::quiet_NaN();
      EXPECT_FALSE(DualCut(*qp, llt, bad, a, &b));
    }
    EXPECT_NE(daqp->Solve(Eigen::VectorXd::Constant(map.n, 50.0)), QpStatus::kSolved);
    EXPECT_EQ(daqp->multipliers(), nullptr);  // none after a failed solve
  }
  EXPECT_GT(exact, 5);    // states with active constraints (a cut above J_z)
  EXPECT_GT(raised, 10);  // cuts that raise the bound above J_z elsewhere
  EXPECT_GT(bounded, 100);
}

TEST(QpSolverTest, InfeasibleStateIsReportedNotSolved) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  auto qp = QpOf(map, 0);
  Eigen::VectorXd far = Eigen::VectorXd::Constant(map.n, 50.0);
  for (QpBackend b : {QpBackend::kDaqp, QpBackend::kOsqp}) {
    auto ws = MakeQpWorkspace(b, qp);
    QpStatus st = ws->Solve(far);
    EXPECT_NE(st, QpStatus::kSolved) << QpBackendName(b);
    EXPECT_TRUE(std::isinf(ws->cost()));
    // and it recovers on a feasible state afterwards (warm start reset after failure)
    EXPECT_EQ(ws->Solve(map.sequences[0].vertices.row(0).transpose()), QpStatus::kSolved);
  }
}

TEST(QpSolverTest, SettingsAreValidated) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  QpSettings s;
  s.osqp_eps = -1;
  EXPECT_THROW(MakeQpWorkspace(QpBackend::kOsqp, QpOf(map, 0), s), std::invalid_argument);
  EXPECT_THROW(ParseQpBackend("gurobi"), std::invalid_argument);
  EXPECT_EQ(ParseQpBackend("osqp"), QpBackend::kOsqp);
  EXPECT_STREQ(QpStatusMessage(QpStatus::kInfeasible), "infeasible");
  s = QpSettings();
  s.force_failure = true;
  auto ws = MakeQpWorkspace(QpBackend::kDaqp, QpOf(map, 0), s);
  EXPECT_EQ(ws->Solve(map.sequences[0].vertices.row(0).transpose()), QpStatus::kForcedFailure);
}

}  // namespace
}  // namespace modemap
