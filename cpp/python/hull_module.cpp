// modemap.core.hull_nearest / in_hull: distance to conv(vertices) (cpp/src/hull_distance.cpp), for
// the map builder's vertex-form approximations and the Python map model.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/convex_envelope.hpp"
#include "modemap/hull_distance.hpp"

namespace py = pybind11;

namespace modemap {
namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

void CheckArgs(const Eigen::MatrixXd& V, long n, double tol) {
  if (V.rows() == 0) throw std::invalid_argument("hull: no vertices");
  if (V.cols() != n)
    throw std::invalid_argument("hull: vertices have " + std::to_string(V.cols()) +
                                " columns but the point has " + std::to_string(n));
  if (!std::isfinite(tol) || tol < 0)
    throw std::invalid_argument("hull: tol must be finite and >= 0");
  if (!V.allFinite()) throw std::invalid_argument("hull: non-finite vertex");
}

}  // namespace

void RegisterHull(py::module_& mod) {
  mod.def(
      "hull_nearest",
      [](const Eigen::MatrixXd& V, const Eigen::VectorXd& x, double tol) {
        CheckArgs(V, x.size(), tol);
        if (!x.allFinite()) throw std::invalid_argument("hull: non-finite point");
        HullWorkspace ws(static_cast<int>(x.size()), static_cast<int>(V.rows()));
        const HullDistance h = NearestInHull(V, x, tol, /*nearest=*/true, ws);
        return py::make_tuple(h.distance, Eigen::VectorXd(ws.y + x), h.converged);
      },
      py::arg("vertices"), py::arg("x"), py::arg("tol") = 0.0,
      "hull_nearest(vertices, x, tol=0) -> (distance, nearest point, converged): the Euclidean "
      "distance from point x (size n) to conv(rows of vertices) (k x n), the nearest point of the "
      "hull, and whether Wolfe's algorithm converged; tol: stop once the distance is proved <= "
      "tol (units of x). ValueError for non-finite or mismatched arguments.");
  mod.def(
      "hull_weights",
      [](const Eigen::MatrixXd& V, const Eigen::VectorXd& x, double tol) {
        CheckArgs(V, x.size(), tol);
        if (!x.allFinite()) throw std::invalid_argument("hull: non-finite point");
        HullWorkspace ws(static_cast<int>(x.size()), static_cast<int>(V.rows()));
        const HullDistance h = NearestInHull(V, x, tol, /*nearest=*/false, ws);
        const std::vector<int>& S = ws.corral();
        Eigen::VectorXd w(h.inside ? S.size() : 0);
        for (Eigen::Index i = 0; i < w.size(); ++i) w[i] = ws.weight(static_cast<int>(i));
        Eigen::VectorXi idx(w.size());
        for (Eigen::Index i = 0; i < w.size(); ++i) idx[i] = S[i];
        return py::make_tuple(h.inside, idx, w);
      },
      py::arg("vertices"), py::arg("x"), py::arg("tol") = 0.0,
      "hull_weights(vertices, x, tol=0) -> (inside, corral indices, convex weights): the "
      "membership query of point x (size n) in conv(rows of vertices) (k x n) within Euclidean "
      "distance tol: whether x is inside, and the vertices (row indices) and convex weights "
      "that combine to it, the weights the controller's 'interval' candidate order uses (empty "
      "if outside).");
  mod.def(
      "hull_upper_bound",
      [](const Eigen::MatrixXd& V, const Eigen::VectorXd& c, const Eigen::VectorXd& x, double tol,
         int max_pivots) {
        CheckArgs(V, x.size(), tol);
        if (!x.allFinite()) throw std::invalid_argument("hull: non-finite point");
        if (c.size() != V.rows())
          throw std::invalid_argument("hull: " + std::to_string(c.size()) + " values for " +
                                      std::to_string(V.rows()) + " vertices");
        if (max_pivots < 0) max_pivots = kEnvelopePivotsPerRow * static_cast<int>(x.size() + 1);
        HullWorkspace ws(static_cast<int>(x.size()), static_cast<int>(V.rows()));
        if (!NearestInHull(V, x, tol, /*nearest=*/false, ws).inside)
          return std::numeric_limits<double>::infinity();
        EnvelopeWorkspace env(static_cast<int>(x.size()), static_cast<int>(V.rows()));
        const std::vector<int>& S = ws.corral();
        std::vector<double> w(S.size());
        for (std::size_t i = 0; i < S.size(); ++i) w[i] = ws.weight(static_cast<int>(i));
        return ConvexEnvelopeAt(V, c, x, S.data(), w.data(), static_cast<int>(S.size()), max_pivots,
                                env);
      },
      py::arg("vertices"), py::arg("values"), py::arg("x"), py::arg("tol") = 0.0,
      py::arg("max_pivots") = -1,
      "hull_upper_bound(vertices, values, x, tol=0, max_pivots=-1) -> float: min sum_j w_j "
      "values_j over convex weights w with sum_j w_j v_j = x, for the rows v_j of vertices "
      "(k x n) and their values (size k), i.e. the convex envelope of the values at point x "
      "(size n; inf outside the hull within tol), from the membership query's corral by at most "
      "max_pivots simplex pivots (-1: the controller's 8 (n + 1)): the upper bound U_z(x) of the "
      "controller's 'interval' order.");
  mod.def(
      "in_hull",
      [](const Eigen::MatrixXd& V, const RowMatrix& X, double tol) {
        CheckArgs(V, X.cols(), tol);
        HullWorkspace ws(static_cast<int>(X.cols()), static_cast<int>(V.rows()));
        py::array_t<bool> out(X.rows());
        auto o = out.mutable_unchecked<1>();
        for (Eigen::Index i = 0; i < X.rows(); ++i) {
          const Eigen::VectorXd x = X.row(i).transpose();
          o(i) = x.allFinite() && NearestInHull(V, x, tol, /*nearest=*/false, ws).inside;
        }
        return out;
      },
      py::arg("vertices"), py::arg("X"), py::arg("tol") = 1e-9,
      "in_hull(vertices, X, tol=1e-9) -> bool array: for each row x of X (count x n), whether "
      "its Euclidean distance to conv(rows of vertices) (k x n) is <= tol (False for a "
      "non-finite row).");
}

}  // namespace modemap
