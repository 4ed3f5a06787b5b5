// Wolfe's minimum-norm-point algorithm: see hull_distance.hpp.
#include "modemap/hull_distance.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace modemap {
namespace {

// Every tolerance is relative to the corral (the points that hold the nearest point), never to
// the farthest point of the set: one vertex far away (a legal, ill-conditioned region: 1e5 from
// the others) must not make the nearest point "optimal" or an edge "dependent" at a distance
// that is large next to the region itself.
constexpr double kWeightTol = 1e-12;      // a corral weight at or below this leaves the corral
constexpr double kOptimalityTol = 1e-12;  // |y|^2 - min <y, p_j> <= this * |y| max_S |p_j|: optimal
// an edge whose residual is below kDependentTol (relative to the edge) is dependent
constexpr double kDependentTol = 1e-10;
// Rounding, relative to the points' own magnitude: y = sum w_i p_i and <y, p_j> carry an error of
// a few eps |p|. Inside is |y| <= tol or within this of the corral's scale (a map scaled by 1e11
// stays answerable); outside needs <y, p_j> > (tol + this max_j |p_j|) |y| for every j.
constexpr double kRoundingTol = 1e-14;

}  // namespace

void HullWorkspace::Reserve(int n, int max_points) {
  n_ = n;
  max_points_ = std::max(max_points, 1);
  y.resize(n);
  g.resize(max_points_);
  S_.reserve(n + 2);
  cols_.reserve(n + 2);
  w_.resize(n + 2);
  alpha_.resize(n + 2);
  beta_.resize(n + 2);
  rhs_.resize(n + 2);
  Q_.resize(n, n + 1);
  R_.resize(n + 1, n + 1);
  D_.resize(n, n + 1);
}

HullDistance NearestInHull(const Eigen::Ref<const Eigen::MatrixXd>& V,
                           const Eigen::Ref<const Eigen::VectorXd>& x, double tol, bool nearest,
                           HullWorkspace& ws) {
  HullDistance out;
  const int k = static_cast<int>(V.rows()), n = static_cast<int>(V.cols());
  if (k == 0 || n == 0 || x.size() != n) {
    out.distance = std::numeric_limits<double>::infinity();
    return out;
  }
  if (ws.n_ != n || ws.max_points_ < k) ws.Reserve(n, std::max(k, ws.max_points_));
  auto P = [&](int j) { return V.row(j).transpose() - x; };

  // the point nearest to x starts the corral
  double best = std::numeric_limits<double>::infinity(), far2 = 0;
  int j0 = 0;
  for (int j = 0; j < k; ++j) {
    const double d2 = (V.row(j).transpose() - x).squaredNorm();
    far2 = std::max(far2, d2);
    if (d2 < best) best = d2, j0 = j;
  }
  // the separation certificate must beat the rounding of every <y, p_j>
  const double separation_tol = tol + kRoundingTol * std::sqrt(far2);
  std::vector<int>& S = ws.S_;
  S.assign(1, j0);
  ws.w_(0) = 1.0;
  ws.y = P(j0);
  // max over the corral of |p_j|^2: the scale of the optimality and dependence tests
  auto corral_scale2 = [&]() {
    double m = 0;
    for (int i : S) m = std::max(m, P(i).squaredNorm());
    return std::max(m, 1e-300);
  };
  const int max_major = 10 * (k + n) + 100;

  // Affine minimum-norm point of the corral: alpha (sum 1) minimizing |sum alpha_i p_Si|.
  // False when the newest point is affinely dependent on the others (no progress possible).
  auto affine = [&](int s) -> bool {
    const auto p0 = P(S[0]);
    int r = 0;
    for (int i = 1; i < s; ++i) {
      ws.D_.col(i - 1) = P(S[i]) - p0;
      auto q = ws.Q_.col(r);
      q = ws.D_.col(i - 1);
      const double dnorm = q.norm();
      for (int pass = 0; pass < 2; ++pass)  // modified Gram-Schmidt, reorthogonalized once
        for (int c = 0; c < r; ++c) {
          const double h = ws.Q_.col(c).dot(q);
          q -= h * ws.Q_.col(c);
          if (pass == 0)
            ws.R_(c, r) = h;
          else
            ws.R_(c, r) += h;
        }
      const double res = q.norm();
      if (res <= kDependentTol * dnorm) return false;
      q /= res;
      ws.R_(r, r) = res;
      ++r;
    }
    // beta = -R^-1 Q' p0, alpha = (1 - sum beta, beta)
    for (int c = 0; c < r; ++c) ws.rhs_(c) = -ws.Q_.col(c).dot(p0);
    for (int c = r - 1; c >= 0; --c) {
      double v = ws.rhs_(c);
      for (int e = c + 1; e < r; ++e) v -= ws.R_(c, e) * ws.beta_(e);
      ws.beta_(c) = v / ws.R_(c, c);
    }
    double sum = 0;
    for (int c = 0; c < r; ++c) sum += ws.beta_(c), ws.alpha_(c + 1) = ws.beta_(c);
    ws.alpha_(0) = 1.0 - sum;
    return true;
  };

  for (int it = 0; it < max_major; ++it) {
    const double ynorm = ws.y.norm();
    if (ynorm <= tol || ynorm <= kRoundingTol * std::sqrt(corral_scale2())) {
      out.inside = true;
      out.distance = ynorm;
      return out;
    }
    ws.g.head(k).noalias() = V * ws.y;
    ws.g.head(k).array() -= x.dot(ws.y);
    int jmin = 0;
    const double gmin = ws.g.head(k).minCoeff(&jmin);
    if (!nearest && gmin > separation_tol * ynorm) {  // separated by more than tol
      out.distance = gmin / ynorm;
      return out;
    }
    // the rounding of <y, p_j> is about eps |y| |p_j|: the optimality gap is measured against
    // |y| max_S |p_j| (against max |p_j|^2 a far corral point would stop it early, far from x)
    if (ynorm * ynorm - gmin <= kOptimalityTol * ynorm * std::sqrt(corral_scale2()) ||
        std::find(S.begin(), S.end(), jmin) != S.end() || static_cast<int>(S.size()) > n) {
      out.distance = ynorm;  // y is the nearest point (up to rounding)
      return out;
    }
    ++out.iterations;
    S.push_back(jmin);
    int s = static_cast<int>(S.size());
    ws.w_(s - 1) = 0.0;
    for (bool first = true;; first = false) {  // minor cycle
      if (!affine(s)) {                        // the new point adds no direction: stop here
        S.pop_back();
        out.distance = ynorm;
        return out;
      }
      bool interior = true;
      for (int i = 0; i < s; ++i) interior &= ws.alpha_(i) > kWeightTol;
      if (interior) {
        ws.w_.head(s) = ws.alpha_.head(s);
        break;
      }
      double theta = 1.0;
      for (int i = 0; i < s; ++i)
        if (ws.alpha_(i) <= kWeightTol) {
          const double den = ws.w_(i) - ws.alpha_(i);
          if (den > 0) theta = std::min(theta, ws.w_(i) / den);
        }
      theta = std::clamp(theta, 0.0, 1.0);
      ws.w_.head(s) = theta * ws.alpha_.head(s) + (1.0 - theta) * ws.w_.head(s);
      int keep = 0;
      for (int i = 0; i < s; ++i)
        if (ws.w_(i) > kWeightTol) S[keep] = S[i], ws.w_(keep++) = ws.w_(i);
      if (keep == 0) {  // rounding: restart the corral at the best point
        S[0] = jmin, ws.w_(0) = 1.0, keep = 1;
      }
      const bool dropped_new =
          first && std::find(S.begin(), S.begin() + keep, jmin) == S.begin() + keep;
      S.resize(keep);
      s = keep;
      ws.w_.head(s) /= ws.w_.head(s).sum();
      if (dropped_new) {  // the new point left at once: no progress
        out.distance = ynorm;
        return out;
      }
    }
    ws.y.setZero();
    for (int i = 0; i < s; ++i) ws.y += ws.w_(i) * P(S[i]);
  }
  out.converged = false;
  out.distance = ws.y.norm();
  return out;
}

}  // namespace modemap
