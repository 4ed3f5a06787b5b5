// The convex envelope of values at the vertices of a hull, at a point inside it:
//
//   U(x) = min_w  sum_j w_j c_j   s.t.  sum_j w_j v_j = x,  sum_j w_j = 1,  w >= 0,
//
// the tightest upper bound on f(x) that the values c_j = f(v_j) of a convex f give (f convex on
// conv(v_j) implies f(x) <= sum_j w_j f(v_j) for every such w). The controller's interval order
// uses it with f = J_z, the QP cost of a mode sequence (controller.hpp).
//
// A revised simplex on the n + 1 equality rows, started from a feasible basis: the corral of a
// NearestInHull query that found x inside (at most n + 1 affinely independent vertices whose
// convex weights give x), completed to n + 1 columns with zero weights. Every iterate is a
// feasible w, so the value after any number of pivots is an upper bound; `max_pivots` caps the
// work (partial pricing: the most negative reduced cost of the first block of 2 (n + 1) columns
// that has one, blocks taken round-robin; degenerate pivots cannot loop past the cap). Vertices
// with a non-finite value never enter; one in the starting corral is priced at a large value so
// that the simplex drives it out, and the answer is +inf if it cannot. No allocation once the
// workspace is reserved; deterministic (a function of V, c, x and the corral).
#pragma once

#include <Eigen/Dense>
#include <vector>

namespace modemap {

/// The controller's cap on the pivots of one call: this many per equality row (n + 1 rows).
constexpr int kEnvelopePivotsPerRow = 8;

class EnvelopeWorkspace {
 public:
  EnvelopeWorkspace() = default;
  EnvelopeWorkspace(int n, int max_points) { Reserve(n, max_points); }
  void Reserve(int n, int max_points);
  /// Pivots of the last call.
  int pivots = 0;

 private:
  friend double ConvexEnvelopeAt(const Eigen::Ref<const Eigen::MatrixXd>&,
                                 const Eigen::Ref<const Eigen::VectorXd>&,
                                 const Eigen::Ref<const Eigen::VectorXd>&, const int*,
                                 const double*, int, int, EnvelopeWorkspace&);
  Eigen::MatrixXd Binv_, Bmat_, Q_;
  Eigen::VectorXd wB_, cB_, pi_, alpha_, b_, col_, cost_;
  std::vector<int> basis_;
  std::vector<char> in_basis_;
  int m_ = 0, max_points_ = 0;
};

/// U(x) above for the rows of V (k x n) with values c (k), started from `count` vertices
/// (indices `corral`) whose convex `weights` combine to x: the corral of a NearestInHull query
/// that found x inside. With max_pivots = 0 the corral's own value. +inf when no combination
/// with finite values was reached; the corral's value when the vertices do not span n dimensions.
double ConvexEnvelopeAt(const Eigen::Ref<const Eigen::MatrixXd>& V,
                        const Eigen::Ref<const Eigen::VectorXd>& c,
                        const Eigen::Ref<const Eigen::VectorXd>& x, const int* corral,
                        const double* weights, int count, int max_pivots, EnvelopeWorkspace& ws);

}  // namespace modemap
