// Bounds of a mode sequence's QP cost at a state, for the candidate orders and bound pruning of
// the controller (controller.hpp, docs/cpp-core.md):
//   lower  L_z(x) = J_z(x) + max(0, max_j a_j'x - b_j): the unconstrained minimum J_z
//          (CondensedQp::MinimumCost) raised by the sequence's dual cuts (DualCut, condensing.hpp:
//          weak duality with the multipliers of its QP at anchors inside its regions);
//   upper  U_z(x) = sum_i w_i J_z(v_i) for convex weights with x = sum_i w_i v_i over a region's
//          stored vertices (J_z is convex on X_f^z, and the vertices lie in X_f^z), or the
//          tightest such bound, the convex envelope of the vertex costs at x (convex_envelope.hpp).
// The cuts and vertex costs are computed at load (BuildSequenceBound); evaluating a bound does
// not allocate.
#pragma once

#include <Eigen/Dense>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#include "modemap/condensing.hpp"
#include "modemap/qp_solver.hpp"

namespace modemap {

/// Where the dual cuts are anchored: each stored vertex moved this share of the way to the mean
/// of its region's vertices (any share in [0, 1) gives valid lower bounds; this one gave the
/// tightest on held-out humanoid states, docs/reproduction.md). At a vertex itself (on the
/// boundary of X_f^z) the multipliers are not unique and those a solver returns bound the
/// interior poorly.
constexpr double kDualCutAnchor = 0.3;

/// The lower bound L_z(x) of one sequence's QP and its tightness test.
class SequenceBound {
 public:
  using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  /// The dual cuts a_j'x - b_j (rows of a: cuts x n).
  void SetCuts(RowMatrix a, Eigen::VectorXd b) {
    cut_a_ = std::move(a);
    cut_b_ = std::move(b);
  }
  int cuts() const { return static_cast<int>(cut_b_.size()); }
  std::size_t bytes() const { return 8 * (cut_a_.size() + cut_b_.size()); }

  /// L_z(x) for the QP `qp` (J_z(x) without cuts). `below` only saves work: when
  /// J_z(x) >= below the cuts (which only raise it) are not evaluated, so
  /// Evaluate(qp, x, below) < below exactly when Evaluate(qp, x) < below.
  double Evaluate(const CondensedQp& qp, const Eigen::VectorXd& x,
                  double below = std::numeric_limits<double>::infinity()) const {
    const double j = qp.MinimumCost(x);
    if (cut_b_.size() == 0 || !(j < below)) return j;
    const Eigen::Index n = x.size();
    double gain = 0.0;
    const double* a = cut_a_.data();
    for (Eigen::Index r = 0; r < cut_b_.size(); ++r, a += n) {
      double v = -cut_b_[r];
      for (Eigen::Index i = 0; i < n; ++i) v += a[i] * x[i];
      if (v > gain) gain = v;  // (a NaN never raises it)
    }
    return j + gain;
  }

  /// Whether the unconstrained minimizer is feasible at x (T x <= t + tol, CondensedQp): then
  /// J_z(x) is the QP's cost. Tests the row that failed last time first (states of a closed loop
  /// move little, so it usually fails again: an O(n) answer "loose"); the answer never depends
  /// on that row, only the work.
  bool Tight(const CondensedQp& qp, const Eigen::VectorXd& x, double tol) {
    const Eigen::Index n = x.size();
    const CondensedQp::RowMatrix& T = qp.T;
    const Eigen::VectorXd& t = qp.t;
    auto row_holds = [&](Eigen::Index row) {
      const double* a = T.data() + row * n;
      double v = 0.0;
      for (Eigen::Index i = 0; i < n; ++i) v += a[i] * x[i];
      return v <= t[row] + tol;
    };
    if (last_failed_ >= 0 && !row_holds(last_failed_)) return false;
    for (Eigen::Index row = 0; row < T.rows(); ++row) {
      if (row != last_failed_ && !row_holds(row)) {
        last_failed_ = row;
        return false;
      }
    }
    return true;
  }

 private:
  RowMatrix cut_a_;
  Eigen::VectorXd cut_b_;
  Eigen::Index last_failed_ = -1;  // see Tight
};

/// The most dual cuts one region gives (its anchors at CutVertices): a cut per vertex made
/// L_z(x) cost O(vertices) per evaluation at run time; 1024 keeps every cut of every region of
/// the humanoid map (at most 623 vertices; a cap of 64 cut the cuts of 86 of its 360 regions
/// and the 10-QP steps then solved 2.6 QPs instead of 1.9, p50 0.6x) and bounds a sequence's
/// cuts by 1024 x its regions (an evaluation of 1024 cuts in 8-D: ~9 000 flops). Mirrored by
/// python/modemap/controller.py MAX_CUTS_PER_REGION.
constexpr int kMaxDualCutsPerRegion = 1024;

/// The vertices (indices into a region's `count` stored vertices, in map order) whose anchors
/// give the region's dual cuts: all when count <= kMaxDualCutsPerRegion, else
/// floor(i count / kMaxDualCutsPerRegion) for i < kMaxDualCutsPerRegion (evenly along the
/// stored order).
std::vector<Eigen::Index> CutVertices(Eigen::Index count);

/// The rows of V sorted by their projection on the principal axis of V (the eigenvector of the
/// largest eigenvalue of its scatter matrix; stable: ties in index order): the order the load
/// solves a region's vertices in, so that each QP warm-starts from a nearby one's active set.
/// O(V n^2 + V log V), deterministic.
std::vector<Eigen::Index> PrincipalAxisOrder(const Eigen::MatrixXd& V);

/// The work of BuildSequenceBound, added up over calls (ControllerStatistics::load_qp_solves,
/// load_dual_cuts).
struct SequenceBoundWork {
  std::int64_t qp_solves = 0;
  std::int64_t cuts = 0;
};

/// At load, for one sequence whose QP the DAQP workspace `ws` solves: its dual cuts, from the
/// multipliers of the QP at the anchors (kDualCutAnchor) of the CutVertices of each of its
/// regions (`vertices`, in map order), into *bound; and, when `vertex_costs` is not null, the
/// QP's cost at each vertex (+inf where it is not solved) into (*vertex_costs)[r] for region r
/// of `vertices`. Each region's vertices are solved in PrincipalAxisOrder (the order changes only
/// the work, up to the solver's rounding): per region at most V + kMaxDualCutsPerRegion QP
/// solves (V with vertex costs), O(V log V) besides. The workspace's warm start is reset at the
/// end. A function of the map and the QP settings only. `work`, when not null, is added to.
void BuildSequenceBound(QpWorkspace* ws, const std::vector<const Eigen::MatrixXd*>& vertices,
                        SequenceBound* bound, std::vector<Eigen::VectorXd>* vertex_costs,
                        SequenceBoundWork* work = nullptr);

/// The same with a DAQP workspace of its own for `qp`.
/// @throws std::runtime_error if the solver's setup fails.
void BuildSequenceBound(const std::shared_ptr<const CondensedQp>& qp,
                        const std::vector<const Eigen::MatrixXd*>& vertices,
                        const QpSettings& settings, SequenceBound* bound,
                        std::vector<Eigen::VectorXd>* vertex_costs,
                        SequenceBoundWork* work = nullptr);

/// The kInterval key of a cost known to lie in [lo, hi] (0 <= lo: the costs are sums of
/// squares): the geometric mean sqrt(lo hi), the midpoint on the log scale: the upper bounds
/// are often an order of magnitude above the costs, and the arithmetic midpoint then ranks by
/// them alone (docs/reproduction.md measures both). At least lo; 0 when lo <= 0.
inline double IntervalMidpoint(double lo, double hi) {
  if (!(lo > 0.0)) return std::max(lo, 0.0);
  return std::sqrt(lo) * std::sqrt(std::max(hi, lo));  // (no overflow of lo hi)
}

/// U_z(x) = sum_i w[i] costs[idx[i]] over `count` corral points (+inf when not finite).
inline double UpperFromWeights(const Eigen::VectorXd& costs, const int* idx, const double* w,
                               int count) {
  double u = 0.0;
  for (int i = 0; i < count; ++i) u += w[i] * costs[idx[i]];
  return std::isfinite(u) ? u : std::numeric_limits<double>::infinity();
}

}  // namespace modemap
