#include "modemap/sequence_bound.hpp"

#include <algorithm>
#include <cmath>

#include "test_util.h"

namespace modemap {
namespace {

// The lower bound L_z(x) is at most the QP's cost everywhere, at least J_z(x), equal to the cost
// where the unconstrained minimizer is feasible (Tight) and, with cuts, exact at the anchors.
TEST(SequenceBoundTest, LowerBoundBelowTheCostExactAtTheAnchorsAndWhereTight) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  int checked = 0, tight = 0, raised = 0, exact_anchor = 0;
  for (std::size_t k = 0; k < map.sequences.size(); k += 3) {
    const StoredSequence& sq = map.sequences[k];
    auto qp = std::make_shared<CondensedQp>(Condense(map, sq.modes));
    SequenceBound bound;
    std::vector<Eigen::VectorXd> costs;
    BuildSequenceBound(qp, {&sq.vertices}, QpSettings(), &bound, &costs);
    ASSERT_EQ(costs.size(), 1u);
    ASSERT_EQ(costs[0].size(), sq.vertices.rows());
    auto ws = MakeQpWorkspace(QpBackend::kDaqp, qp);
    const Eigen::VectorXd mean = sq.vertices.colwise().mean().transpose();
    for (Eigen::Index v = 0; v < sq.vertices.rows(); ++v) {
      const Eigen::VectorXd vertex = sq.vertices.row(v).transpose();
      if (ws->Solve(vertex) == QpStatus::kSolved)
        EXPECT_NEAR(costs[0][v], ws->cost(), 1e-9 * (1 + ws->cost()));
      const Eigen::VectorXd anchor = vertex + kDualCutAnchor * (mean - vertex);
      for (const Eigen::VectorXd& x : test::RegionStates(sq.vertices)) {
        if (ws->Solve(x) != QpStatus::kSolved) continue;
        const double c = ws->cost(), lo = bound.Evaluate(*qp, x), j = qp->MinimumCost(x);
        EXPECT_LE(lo, c + 1e-9 * (1 + std::abs(c)));
        EXPECT_GE(lo, j);
        // `below` saves work only: the same answer to "below it?"
        for (double below : {j, 0.5 * (j + c), c, 2 * c})
          EXPECT_EQ(bound.Evaluate(*qp, x, below) < below, lo < below);
        if (bound.Tight(*qp, x, 1e-9)) {
          EXPECT_NEAR(j, c, 1e-7 * (1 + c));
          ++tight;
        }
        raised += lo > j + 1e-9 * (1 + std::abs(j));
        ++checked;
      }
      if (ws->Solve(anchor) == QpStatus::kSolved && bound.cuts() > 0)
        exact_anchor +=
            std::abs(bound.Evaluate(*qp, anchor) - ws->cost()) <= 1e-6 * (1 + ws->cost());
    }
  }
  EXPECT_GE(checked, 200);
  EXPECT_GT(tight, 10);
  EXPECT_GT(raised, 10);        // the cuts raise J_z where the constraints bind
  EXPECT_GT(exact_anchor, 10);  // and are exact at their anchors
}

TEST(SequenceBoundTest, IntervalMidpointAndCorralUpperBound) {
  EXPECT_DOUBLE_EQ(IntervalMidpoint(4.0, 9.0), 6.0);
  EXPECT_DOUBLE_EQ(IntervalMidpoint(4.0, 1.0), 4.0);  // hi below lo: lo
  EXPECT_EQ(IntervalMidpoint(0.0, 9.0), 0.0);
  EXPECT_EQ(IntervalMidpoint(-1.0, 9.0), 0.0);
  const Eigen::Vector3d costs(1.0, 2.0, 4.0);
  const int idx[] = {2, 0};
  const double w[] = {0.25, 0.75};
  EXPECT_DOUBLE_EQ(UpperFromWeights(costs, idx, w, 2), 1.75);
  const Eigen::Vector3d inf(1.0, std::numeric_limits<double>::infinity(), 4.0);
  const int idx_inf[] = {1};
  const double w1[] = {1.0};
  EXPECT_TRUE(std::isinf(UpperFromWeights(inf, idx_inf, w1, 1)));
}

// The load's work is linear in a region's vertices: V vertex costs and at most
// kMaxDualCutsPerRegion anchors (issue 26: a nearest-neighbour chain and a cut per vertex), with
// the cuts at CutVertices (evenly along the stored order) and the solve order a permutation.
TEST(SequenceBoundTest, LoadWorkIsLinearInTheVertices) {
  EXPECT_EQ(CutVertices(3), (std::vector<Eigen::Index>{0, 1, 2}));
  const Eigen::Index big = 3 * kMaxDualCutsPerRegion + 7;
  const std::vector<Eigen::Index> cuts = CutVertices(big);
  ASSERT_EQ(cuts.size(), static_cast<std::size_t>(kMaxDualCutsPerRegion));
  EXPECT_EQ(cuts.front(), 0);
  for (std::size_t i = 1; i < cuts.size(); ++i) EXPECT_GT(cuts[i], cuts[i - 1]);
  EXPECT_LT(cuts.back(), big);
  EXPECT_EQ(CutVertices(kMaxDualCutsPerRegion).size(),
            static_cast<std::size_t>(kMaxDualCutsPerRegion));  // all of them up to the cap
  // Points on a line in 3-D, shuffled: the principal-axis order sorts them along it.
  Eigen::MatrixXd line(6, 3);
  const double at[] = {3.0, -1.0, 4.0, 1.0, -5.0, 9.0};
  for (int i = 0; i < 6; ++i) line.row(i) = at[i] * Eigen::RowVector3d(1.0, 2.0, -0.5);
  std::vector<Eigen::Index> order = PrincipalAxisOrder(line);
  if (at[order.front()] > at[order.back()]) std::reverse(order.begin(), order.end());
  EXPECT_EQ(order, (std::vector<Eigen::Index>{4, 1, 3, 0, 2, 5}));

  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  const StoredSequence& sq = map.sequences[0];
  auto qp = std::make_shared<CondensedQp>(Condense(map, sq.modes));
  for (int copies : {1, 10, 400}) {  // a region of copies x its vertices (mixed: convex weights)
    const Eigen::Index V = sq.vertices.rows() * copies;
    Eigen::MatrixXd many(V, sq.vertices.cols());
    for (Eigen::Index i = 0; i < V; ++i) {
      const Eigen::Index a = i % sq.vertices.rows(),
                         b = (i / sq.vertices.rows()) % sq.vertices.rows();
      const double t = static_cast<double>(i) / static_cast<double>(V);
      many.row(i) = (1.0 - t) * sq.vertices.row(a) + t * sq.vertices.row(b);
    }
    SequenceBound bound;
    std::vector<Eigen::VectorXd> costs;
    SequenceBoundWork work;
    BuildSequenceBound(qp, {&many}, QpSettings(), &bound, &costs, &work);
    const std::int64_t anchors = std::min<Eigen::Index>(V, kMaxDualCutsPerRegion);
    EXPECT_EQ(work.qp_solves, V + anchors);
    EXPECT_LE(work.cuts, anchors);
    EXPECT_EQ(bound.cuts(), work.cuts);
    ASSERT_EQ(costs[0].size(), V);
    SequenceBoundWork cuts_only;
    BuildSequenceBound(qp, {&many}, QpSettings(), &bound, nullptr, &cuts_only);
    EXPECT_EQ(cuts_only.qp_solves, anchors);
  }
}

}  // namespace
}  // namespace modemap
