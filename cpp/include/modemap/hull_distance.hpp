// Distance from a point to the convex hull of a finite point set (the vertex form of an inner
// approximation: the region is conv(vertices), with no halfspace description stored).
//
// Wolfe's minimum-norm-point algorithm (P. Wolfe, "Finding the nearest point in a polytope",
// Math. Programming 11, 1976) on the translated points p_j = v_j - x: it keeps a corral S of at
// most n + 1 affinely independent points and convex weights on them, alternately adding the point
// that most decreases <y, p_j> (y = the current point of the hull nearest to the origin) and
// projecting on the affine hull of S, stepping back toward the previous weights whenever the
// projection leaves the simplex. Finite; each step costs O(k n) for k points plus an O(n |S|^2)
// least-squares solve (Gram-Schmidt, no allocation once the workspace is sized).
//
// Certificates, both exact up to rounding: x is inside when |y| <= tol (y is a convex combination
// of the points minus x); x is outside when min_j <y, p_j> / |y| > tol (the hyperplane normal to
// y separates x from every point by more than tol). A membership query stops at the first one.
#pragma once

#include <Eigen/Dense>
#include <vector>

namespace modemap {

struct HullDistance {
  bool inside = false;    // distance <= tol
  double distance = 0;    // |x - nearest| (exact when converged; with `nearest == false` a lower
                          // bound > tol once outside is certified)
  int iterations = 0;     // major iterations (points added to the corral)
  bool converged = true;  // false: the iteration cap was reached (the answer is then `outside`)
};

// Buffers of one query; size it once (Reserve) and reuse it: queries then do not allocate.
class HullWorkspace {
 public:
  HullWorkspace() = default;
  HullWorkspace(int n, int max_points) { Reserve(n, max_points); }
  void Reserve(int n, int max_points);

  Eigen::VectorXd y;  // current nearest point minus x
  Eigen::VectorXd g;  // <y, p_j> for all points
  /// After a query: the corral, at most n + 1 point indices whose hull holds the nearest point
  /// found (after an "inside" answer, x is within tol of their hull: a smaller certificate).
  const std::vector<int>& corral() const { return S_; }
  /// After an "inside" answer: the convex weights of the corral's points (entry i for
  /// corral()[i]; they sum to 1 and their combination is within tol of x). Undefined otherwise.
  double weight(int i) const { return w_(i); }

 private:
  friend HullDistance NearestInHull(const Eigen::Ref<const Eigen::MatrixXd>&,
                                    const Eigen::Ref<const Eigen::VectorXd>&, double, bool,
                                    HullWorkspace&);
  std::vector<int> S_;  // corral: point indices
  Eigen::VectorXd w_, alpha_, beta_, rhs_;
  Eigen::MatrixXd Q_, R_, D_;  // Gram-Schmidt of the corral's edge vectors
  std::vector<int> cols_;      // corral positions kept by the least-squares solve
  int n_ = 0, max_points_ = 0;
};

// Rows of V are the points (k x n), x has n entries, tol >= 0 (absolute, Euclidean).
// nearest == false: a membership query (stops at the first certificate);
// nearest == true: runs to the nearest point, left in ws.y + x (for the builder's growth steps).
HullDistance NearestInHull(const Eigen::Ref<const Eigen::MatrixXd>& V,
                           const Eigen::Ref<const Eigen::VectorXd>& x, double tol, bool nearest,
                           HullWorkspace& ws);

}  // namespace modemap
