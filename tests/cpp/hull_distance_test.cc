#include "modemap/hull_distance.hpp"

#include <cmath>

#include "test_util.h"

namespace modemap {
namespace {

// The standard simplex conv(0, e_1, ..., e_n): rows are the vertices.
Eigen::MatrixXd Simplex(int n) {
  Eigen::MatrixXd V = Eigen::MatrixXd::Zero(n + 1, n);
  V.bottomRows(n).setIdentity();
  return V;
}

// Points a known distance outside every facet of the simplex, along the facet's outer normal
// from the facet's centroid (whose nearest point in the simplex is that centroid).
std::vector<Eigen::VectorXd> OutsideFacets(int n, double distance) {
  std::vector<Eigen::VectorXd> out;
  for (int i = 0; i < n; ++i) {  // facet x_i = 0, outer normal -e_i
    Eigen::VectorXd c = Eigen::VectorXd::Constant(n, 1.0 / n);
    c[i] = 0.0;
    c[i] -= distance;
    out.push_back(c);
  }
  // facet sum x = 1, outer normal (1, ..., 1) / sqrt(n)
  out.push_back(Eigen::VectorXd::Constant(n, 1.0 / n) +
                Eigen::VectorXd::Constant(n, distance / std::sqrt(static_cast<double>(n))));
  return out;
}

// The inside test is |y| <= tol, not a looser multiple of it: points between tol and 100 tol
// outside are outside (a mutation run found nothing probing this band).
TEST(HullDistanceTest, PointsJustOutsideTheToleranceAreOutside) {
  for (int n : {2, 3, 8}) {
    const Eigen::MatrixXd V = Simplex(n);
    HullWorkspace ws(n, n + 1);
    for (const Eigen::VectorXd& x : OutsideFacets(n, 1e-8)) {
      const HullDistance member = NearestInHull(V, x, 1e-9, /*nearest=*/false, ws);
      EXPECT_FALSE(member.inside) << "n = " << n << ", distance " << member.distance;
      EXPECT_GT(member.distance, 1e-9);
      const HullDistance near = NearestInHull(V, x, 1e-9, /*nearest=*/true, ws);
      EXPECT_FALSE(near.inside);
      EXPECT_NEAR(near.distance, 1e-8, 1e-12) << "n = " << n;
      // The same points are inside at a tolerance above their distance.
      EXPECT_TRUE(NearestInHull(V, x, 2e-8, /*nearest=*/false, ws).inside) << "n = " << n;
    }
  }
}

TEST(HullDistanceTest, PointsJustInsideTheToleranceAreInside) {
  for (int n : {2, 3, 8}) {
    const Eigen::MatrixXd V = Simplex(n);
    HullWorkspace ws(n, n + 1);
    for (const Eigen::VectorXd& x : OutsideFacets(n, 0.5e-9)) {
      const HullDistance h = NearestInHull(V, x, 1e-9, /*nearest=*/false, ws);
      EXPECT_TRUE(h.inside) << "n = " << n;
      EXPECT_LE(h.distance, 1e-9);
    }
  }
}

}  // namespace
}  // namespace modemap
