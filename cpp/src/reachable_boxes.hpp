// The reachable boxes of the exact MIQP (exact_miqp.hpp): interval images of the dynamics and
// bound tightening on the domains, forward and backward. Private to cpp/src (exact_miqp.cpp and
// reachable_boxes.cpp).
#pragma once

#include <Eigen/Dense>
#include <vector>

#include "modemap/exact_miqp.hpp"

namespace modemap::reachable_boxes {

constexpr double kBoxTol = 1e-9;  // feasibility tolerance of the interval tests (unit rows)
constexpr int kReachPasses = 8;   // most forward-backward passes of Reach (until no change)

// Per step and mode: is the mode possible, and its box on (x_t, u_t).
struct Boxes {
  std::vector<std::vector<char>> alive;
  std::vector<std::vector<Eigen::VectorXd>> lo, hi;
};

// max of A v over the box [lo, hi], row by row.
Eigen::VectorXd BoxMax(const Eigen::MatrixXd& A, const Eigen::VectorXd& lo,
                       const Eigen::VectorXd& hi);

// Boxes containing every (x_t, u_t) of every feasible solution from x0 whose first modes are
// `prefix` (none: any modes); false if some step (or x_N against X_g) meets no domain
// (reachable_boxes.cpp says how).
bool Reach(const CondensedMiqpModel& M, const Eigen::VectorXd& x0, const std::vector<int>& prefix,
           Boxes* B, int passes = kReachPasses);

// The state-independent boxes: each domain's box at every step, every mode possible.
void GlobalBoxes(const CondensedMiqpModel& M, Boxes* B);

}  // namespace modemap::reachable_boxes
