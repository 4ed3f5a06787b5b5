// Exact hybrid MPC (2) at one state: the condensed big-M MIQP tightened at the state and solved by
// DAQP's branch and bound (the default oracle of the offline toolchain; see
// python/modemap/condensed_miqp.py for the model and why each tightening is exact).
//
// The state-independent model (condensed mode-1 dynamics plus low-rank mode differences, row
// blocks, cost) is built once in Python (CondensedMiqp.export()) and handed over;
// SolveExactMiqp() is the per-state path: reachable boxes (interval images and bound tightening,
// forward and backward passes until no change), the tightened instance (mode pruning, multiple
// big-M constants from the boxes, repeated rows once), the root relaxation, incumbents (the
// caller's, two roundings and a local search whose sequence QPs share one DAQP workspace), then
// DAQP's branch and bound with the best incumbent as its objective bound.
//
// Statuses: MiqpStatus (kOptimal, kInfeasible, kTimeLimit with the best incumbent if any and the
// root relaxation's value as the lower bound, kError), named by MiqpStatusName.
#pragma once

#include <Eigen/Dense>
#include <string>
#include <vector>

namespace modemap {

// Rows  Gz zeta <= g0 - Gx x0  (or == for equality blocks).
struct RowBlock {
  Eigen::MatrixXd Gz;
  Eigen::VectorXd g0;
  Eigen::MatrixXd Gx;
};

struct CondensedMiqpModel {
  int n = 0, m = 0, N = 0, s = 0, r = 0, nz = 0;
  Eigen::MatrixXd box_lo, box_hi;      // s x (n+m): bounding box of each domain
  std::vector<Eigen::MatrixXd> dom_A;  // each domain's rows, normalized
  std::vector<Eigen::VectorXd> dom_b;
  std::vector<Eigen::MatrixXd> AB;           // [A_i B_i], n x (n+m)
  Eigen::MatrixXd c;                         // s x n
  Eigen::VectorXd x_lo, x_hi, xg_lo, xg_hi;  // union of the domains' state boxes; box of X_g
  Eigen::MatrixXd common_A;                  // rows shared by every domain
  Eigen::VectorXd common_b;
  std::vector<Eigen::MatrixXd> spec_A;  // the other rows of each domain
  std::vector<Eigen::VectorXd> spec_b;
  std::vector<RowBlock> common_rows;             // [t]
  std::vector<std::vector<RowBlock>> spec_rows;  // [t][i]
  std::vector<std::vector<RowBlock>> w_rows;     // [t][i]: w_t - Phi_i (v_t, 1) = 0
  RowBlock xg_rows;                              // X_g on x_N
  std::vector<Eigen::MatrixXd> Phi;              // r x (n+m+1)
  Eigen::MatrixXd Hz, Fz, Y;                     // cost zeta'Hz zeta + 2 zeta'(Fz x0 + fz) + ...
  Eigen::VectorXd fz, y;
  double y0 = 0, eps = 0;               // eps: regularization of the binaries
  std::vector<Eigen::MatrixXd> Ax, Bz;  // x_t = Ax[t] x0 + Bz[t] zeta + cx.row(t)
  Eigen::MatrixXd cx;                   // (N+1) x n

  // Throws std::invalid_argument naming the first inconsistent field.
  void Validate() const;
};

struct ExactMiqpOptions {
  double time_limit_s = 0;  // 0: none
  bool tighten = true;      // false: the plain big-M model (domain boxes, every mode every step)
  bool heuristics = true;   // root relaxation, its roundings and the integral-root shortcut
};

/// What SolveExactMiqp found (names: MiqpStatusName).
enum class MiqpStatus {
  kOptimal = 0,  // gap closed to DAQP's tolerances
  kInfeasible,   // proven
  kTimeLimit,    // with the best incumbent if any; bound = the root relaxation's value
  kError,        // DAQP failed; the message says how (an incumbent, if any, is feasible)
};
/// "optimal", "infeasible", "time_limit", "error" (the Python binding's status strings).
const char* MiqpStatusName(MiqpStatus status);

struct ExactMiqpResult {
  MiqpStatus status = MiqpStatus::kError;
  std::vector<int> z;  // 0-based; empty when there is no solution
  double cost = 0;     // objective (2a) of z (inf when none)
  double bound = 0;    // proven lower bound on the optimal cost
  int nodes = 0;
  double solve_time_s = 0;
  std::string message;
  int n_binaries = 0, n_rows = 0;
};

// The reachable boxes of the oracle (exposed for tests): per step t and mode i, whether the mode
// is possible and a box containing (x_t, u_t) of every feasible solution from x0 whose first
// modes are `prefix`; feasible = false proves that no such solution exists. `passes`: at most
// this many forward passes, alternating with backward passes (1: forward only).
struct ReachableBoxes {
  bool feasible = false;
  std::vector<std::vector<char>> alive;              // [t][i]
  std::vector<std::vector<Eigen::VectorXd>> lo, hi;  // [t][i], n + m each (alive only)
};
ReachableBoxes ComputeReachableBoxes(const CondensedMiqpModel& model, const Eigen::VectorXd& x0,
                                     const std::vector<int>& prefix, int passes);

ExactMiqpResult SolveExactMiqp(const CondensedMiqpModel& model, const Eigen::VectorXd& x0,
                               const std::vector<std::vector<int>>& incumbents,
                               const ExactMiqpOptions& options);

}  // namespace modemap
