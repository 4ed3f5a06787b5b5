// Condensing a fixed mode sequence, eqs. (3)-(4) of the paper; the same convention as
// python/modemap/condensing.py (row for row).
#pragma once

#include <Eigen/Dense>
#include <cstddef>
#include <vector>

#include "modemap/map_file.hpp"

namespace modemap {

/// The QP (4) of a mode sequence z:
///   q_z(u, x) = u'H u + 2 u'(F x + f) + x'Y x + 2 y'x + y0   (the full cost (2a))
///   subject to G u <= w + E x,
/// rows of (G, w, E): the domain rows of D_{z_0}, ..., D_{z_{N-1}} in stored order, then X_g.
struct CondensedQp {
  /// Row-major, so that the DAQP backend uses G in place (no copy per workspace).
  using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

  std::vector<int> z;
  Eigen::MatrixXd H;  // Nm x Nm, symmetric positive definite
  Eigen::MatrixXd F;  // Nm x n
  Eigen::VectorXd f;  // Nm
  Eigen::MatrixXd Y;  // n x n
  Eigen::VectorXd y;  // n
  double y0 = 0.0;
  RowMatrix G;        // rows x Nm
  Eigen::VectorXd w;  // rows
  Eigen::MatrixXd E;  // rows x n

  /// The unconstrained minimum (filled by AddUnconstrainedMinimum; Condense does): the minimizer
  /// u*(x) = -(K x + k) (K = H^-1 F, k = H^-1 f), the minimum J(x) = x'S x + 2 s'x + r
  /// (S = Y - F'K, s = y - F'k, r = y0 - f'k: a lower bound of the QP's cost), and the
  /// constraints around it: with u = u*(x) + d, q_z(u, x) = J(x) + d'H d and G u <= w + E x
  /// iff G d <= t - T x (T = -(G K + E), t = w + G k), so u*(x) is feasible iff T x <= t.
  Eigen::MatrixXd K;  // Nm x n
  Eigen::VectorXd k;  // Nm
  Eigen::MatrixXd S;  // n x n, symmetric
  Eigen::VectorXd s;  // n
  double r = 0.0;
  RowMatrix T;        // rows x n
  Eigen::VectorXd t;  // rows

  /// Bytes held by the matrices and vectors (and the struct).
  std::size_t bytes() const {
    return sizeof(*this) + 4 * z.size() +
           8 * (H.size() + F.size() + f.size() + Y.size() + y.size() + G.size() + w.size() +
                E.size() + K.size() + k.size() + S.size() + s.size() + T.size() + t.size());
  }

  bool HasUnconstrainedMinimum() const { return K.rows() == H.rows() && T.rows() == G.rows(); }

  /// J(x) = x'S x + 2 s'x + r, the unconstrained minimum. Precondition: HasUnconstrainedMinimum().
  double MinimumCost(const Eigen::Ref<const Eigen::VectorXd>& x) const {
    double v = r + 2.0 * s.dot(x);
    for (Eigen::Index i = 0; i < x.size(); ++i) v += x[i] * S.row(i).dot(x);
    return v;
  }

  /// q_z(u, x). Preconditions: u.size() == H.rows(), x.size() == F.cols().
  double Cost(const Eigen::Ref<const Eigen::VectorXd>& u,
              const Eigen::Ref<const Eigen::VectorXd>& x) const;
};

/// Condenses problem (2) of `map` for the 0-based mode sequence z.
/// @throws std::invalid_argument if z.size() != horizon or an entry is not a mode index.
/// With AddUnconstrainedMinimum applied.
CondensedQp Condense(const ModeSequenceMap& map, const std::vector<int>& z);

/// A lower bound of the QP's minimum from multipliers lam >= 0 of its rows G u <= w + E x (weak
/// duality: for every such lam and every state x),
///   min_u {q_z(u, x) : G u <= w + E x} >= J(x) - lam'(t - T x) - lam'G H^-1 G'lam / 4
///                                        = J(x) + a'x - b,
/// a = T'lam, b = lam't + |L^-1 G'lam|^2 / 4 (`llt`: the Cholesky factorization H = L L').
/// Equality at a state whose QP has the multipliers lam (strong duality), so the multipliers of
/// the QPs at some states give a lower bound that is exact there. Returns false, with a and b
/// unspecified, when lam has an entry that is not finite and >= 0 or a, b are not finite.
/// Preconditions: HasUnconstrainedMinimum(), lam.size() == G.rows(), a.size() == F.cols().
bool DualCut(const CondensedQp& qp, const Eigen::LLT<Eigen::MatrixXd>& llt,
             const Eigen::Ref<const Eigen::VectorXd>& lam, Eigen::Ref<Eigen::VectorXd> a,
             double* b);

/// Fills K, k, S, s, r, T, t of `qp` from H, F, f, Y, y, y0, G, w, E.
/// @throws std::invalid_argument if H is not positive definite.
void AddUnconstrainedMinimum(CondensedQp* qp);

}  // namespace modemap
