// The convex envelope of vertex values by a revised simplex: see convex_envelope.hpp.
#include "modemap/convex_envelope.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace modemap {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kIndependentTol = 1e-9;  // relative residual of a column new to the basis
constexpr double kPivotTol = 1e-12;       // smallest usable entry of the entering column
constexpr double kReducedTol = 1e-12;     // relative: a reduced cost above -this is not improving
constexpr int kRefactorEvery = 16;        // pivots between recomputations of B^-1 and w_B
constexpr int kPricingBlockPerRow = 2;    // partial pricing: 2 (n + 1) columns per block

// B^-1 by Gauss-Jordan with partial pivoting; B is destroyed. False if singular.
bool Invert(Eigen::MatrixXd& B, Eigen::MatrixXd& Binv, int m) {
  Binv.setIdentity();
  for (int c = 0; c < m; ++c) {
    int p = c;
    for (int r = c + 1; r < m; ++r)
      if (std::abs(B(r, c)) > std::abs(B(p, c))) p = r;
    if (!(std::abs(B(p, c)) > 1e-14)) return false;
    if (p != c) {
      B.row(p).swap(B.row(c));
      Binv.row(p).swap(Binv.row(c));
    }
    const double d = B(c, c);
    B.row(c) /= d;
    Binv.row(c) /= d;
    for (int r = 0; r < m; ++r) {
      if (r == c || B(r, c) == 0.0) continue;
      const double f = B(r, c);
      B.row(r) -= f * B.row(c);
      Binv.row(r) -= f * Binv.row(c);
    }
  }
  return true;
}

}  // namespace

void EnvelopeWorkspace::Reserve(int n, int max_points) {
  m_ = n + 1;
  max_points_ = std::max(max_points, 1);
  Binv_.resize(m_, m_);
  Bmat_.resize(m_, m_);
  Q_.resize(m_, m_);
  wB_.resize(m_);
  cB_.resize(m_);
  pi_.resize(m_);
  alpha_.resize(m_);
  b_.resize(m_);
  col_.resize(m_);
  cost_.resize(max_points_);
  basis_.reserve(m_);
  in_basis_.assign(max_points_, 0);
}

double ConvexEnvelopeAt(const Eigen::Ref<const Eigen::MatrixXd>& V,
                        const Eigen::Ref<const Eigen::VectorXd>& c,
                        const Eigen::Ref<const Eigen::VectorXd>& x, const int* corral,
                        const double* weights, int count, int max_pivots, EnvelopeWorkspace& ws) {
  const int k = static_cast<int>(V.rows()), n = static_cast<int>(V.cols()), m = n + 1;
  ws.pivots = 0;
  if (k == 0 || c.size() != k || x.size() != n || count <= 0) return kInf;
  for (int i = 0; i < count; ++i)
    if (corral[i] < 0 || corral[i] >= k) return kInf;
  if (ws.m_ != m || ws.max_points_ < k) ws.Reserve(n, std::max(k, ws.max_points_));

  // The corral's own value: the answer when the simplex cannot start.
  double corral_value = 0.0;
  for (int i = 0; i < count; ++i) corral_value += weights[i] * c[corral[i]];
  if (!std::isfinite(corral_value)) corral_value = kInf;
  if (max_pivots <= 0) return corral_value;

  double cmax = 0.0, scale = 1.0;
  for (int j = 0; j < k; ++j) {
    if (std::isfinite(c[j])) cmax = std::max(cmax, std::abs(c[j]));
    scale = std::max(scale, std::sqrt(V.row(j).squaredNorm() + 1.0));
  }
  const double big = 1e6 * (1.0 + cmax);  // the price of a vertex without a value
  for (int j = 0; j < k; ++j) ws.cost_[j] = std::isfinite(c[j]) ? c[j] : big;
  auto column = [&](int j) {
    for (int i = 0; i < n; ++i) ws.col_[i] = V(j, i);
    ws.col_[n] = 1.0;
  };

  // Basis: the corral, completed by the columns farthest from its span (Gram-Schmidt).
  ws.basis_.clear();
  std::fill(ws.in_basis_.begin(), ws.in_basis_.begin() + k, 0);
  int r = 0;
  // Column j minus its projection on the basis so far, left in col_; returns its norm.
  auto residual = [&](int j) {
    column(j);
    for (int pass = 0; pass < 2; ++pass)
      for (int q = 0; q < r; ++q) ws.col_ -= ws.Q_.col(q).dot(ws.col_) * ws.Q_.col(q);
    return ws.col_.norm();
  };
  // Takes column j into the basis (col_ holds its residual `res`).
  auto take = [&](int j, double res) {
    ws.Q_.col(r) = ws.col_ / res;
    ws.basis_.push_back(j);
    ws.in_basis_[j] = 1;
    ++r;
  };
  for (int i = 0; i < count && r < m; ++i) {
    const int j = corral[i];
    if (ws.in_basis_[j]) continue;
    const double res = residual(j);
    if (res > kIndependentTol * scale) take(j, res);
  }
  while (r < m) {
    int best = -1;
    double best_res = kIndependentTol * scale;
    for (int j = 0; j < k; ++j) {
      if (ws.in_basis_[j]) continue;
      const double res = residual(j);
      if (res > best_res) best_res = res, best = j;
    }
    if (best < 0) return corral_value;  // the vertices do not span n dimensions
    take(best, residual(best));
  }
  for (int i = 0; i < n; ++i) ws.b_[i] = x[i];
  ws.b_[n] = 1.0;

  // B^-1, w_B = B^-1 b (feasible: the corral's weights, zeros elsewhere), c_B.
  auto factor = [&]() {
    for (int q = 0; q < m; ++q) {
      column(ws.basis_[q]);
      ws.Bmat_.col(q) = ws.col_;
    }
    if (!Invert(ws.Bmat_, ws.Binv_, m)) return false;
    for (int i = 0; i < m; ++i) {
      double v = 0.0;
      for (int q = 0; q < m; ++q) v += ws.Binv_(i, q) * ws.b_[q];
      if (!(v >= -1e-8)) return false;
      ws.wB_[i] = std::max(v, 0.0);
    }
    return true;
  };
  if (!factor()) return corral_value;
  for (int i = 0; i < m; ++i) ws.cB_[i] = ws.cost_[ws.basis_[i]];

  int start = 0;  // where partial pricing resumes
  for (int piv = 0; piv < max_pivots; ++piv) {
    double obj = 0.0;
    for (int i = 0; i < m; ++i) obj += ws.cB_[i] * ws.wB_[i];
    for (int q = 0; q < m; ++q) {  // pi = B^-T c_B
      double v = 0.0;
      for (int i = 0; i < m; ++i) v += ws.Binv_(i, q) * ws.cB_[i];
      ws.pi_[q] = v;
    }
    // Partial pricing: blocks of columns from where the last pivot's search stopped; the most
    // negative reduced cost of the first block that has one enters. A full round without one
    // proves optimality.
    int enter = -1;
    const double threshold = -kReducedTol * (1.0 + std::abs(obj));
    double best_d = threshold;
    const int block = std::max(kPricingBlockPerRow * m, 1);
    for (int scanned = 0; scanned < k && enter < 0;) {
      const int end = std::min(scanned + block, k);
      for (; scanned < end; ++scanned) {
        const int j = (start + scanned) % k;
        if (ws.in_basis_[j] || !std::isfinite(c[j])) continue;
        double d = ws.cost_[j] - ws.pi_[n];
        for (int i = 0; i < n; ++i) d -= ws.pi_[i] * V(j, i);
        if (d < best_d) best_d = d, enter = j;
      }
    }
    if (enter < 0) break;  // optimal
    start = (enter + 1) % k;
    column(enter);
    for (int i = 0; i < m; ++i) {
      double v = 0.0;
      for (int q = 0; q < m; ++q) v += ws.Binv_(i, q) * ws.col_[q];
      ws.alpha_[i] = v;
    }
    int leave = -1;
    double tmin = kInf;
    for (int i = 0; i < m; ++i) {
      if (!(ws.alpha_[i] > kPivotTol)) continue;
      const double t = ws.wB_[i] / ws.alpha_[i];
      if (t < tmin || (t == tmin && ws.basis_[i] < ws.basis_[leave])) tmin = t, leave = i;
    }
    if (leave < 0) break;  // cannot happen on a bounded polytope; stop with what we have
    for (int i = 0; i < m; ++i) ws.wB_[i] = std::max(0.0, ws.wB_[i] - tmin * ws.alpha_[i]);
    ws.wB_[leave] = tmin;
    const double p = ws.alpha_[leave];
    ws.Binv_.row(leave) /= p;
    for (int i = 0; i < m; ++i)
      if (i != leave && ws.alpha_[i] != 0.0) ws.Binv_.row(i) -= ws.alpha_[i] * ws.Binv_.row(leave);
    ws.in_basis_[ws.basis_[leave]] = 0;
    ws.basis_[leave] = enter;
    ws.in_basis_[enter] = 1;
    ws.cB_[leave] = ws.cost_[enter];
    ++ws.pivots;
    if (ws.pivots % kRefactorEvery == 0 && !factor()) return corral_value;
  }
  double value = 0.0;
  for (int i = 0; i < m; ++i) {
    if (!std::isfinite(c[ws.basis_[i]]) && ws.wB_[i] > 1e-12) return kInf;  // still needs one
    value += ws.cB_[i] * ws.wB_[i];
  }
  return std::isfinite(value) ? std::min(value, corral_value) : corral_value;
}

}  // namespace modemap
