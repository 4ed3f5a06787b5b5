// Condensing, eqs. (3)-(4); mirrors python/modemap/condensing.py operation for operation so the
// two agree to rounding (tests/test_core_condensing.py checks 1e-9).
#include "modemap/condensing.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

namespace modemap {

double CondensedQp::Cost(const Eigen::Ref<const Eigen::VectorXd>& u,
                         const Eigen::Ref<const Eigen::VectorXd>& x) const {
  return u.dot(H * u) + 2.0 * u.dot(F * x + f) + x.dot(Y * x) + 2.0 * y.dot(x) + y0;
}

CondensedQp Condense(const ModeSequenceMap& map, const std::vector<int>& z) {
  const int n = map.n, m = map.m, N = map.horizon;
  if (static_cast<int>(z.size()) != N) {
    throw std::invalid_argument("mode sequence has length " + std::to_string(z.size()) +
                                ", the horizon is " + std::to_string(N));
  }
  for (int t = 0; t < N; ++t) {
    if (z[t] < 0 || z[t] >= map.n_modes()) {
      throw std::invalid_argument("mode sequence entry " + std::to_string(t) + " is mode " +
                                  std::to_string(z[t] + 1) + "; the system has " +
                                  std::to_string(map.n_modes()) + " modes");
    }
  }
  const int nu = N * m;
  std::vector<Eigen::MatrixXd> Abar(N + 1), Bbar(N + 1);
  std::vector<Eigen::VectorXd> cbar(N + 1);
  Abar[0] = Eigen::MatrixXd::Identity(n, n);
  Bbar[0] = Eigen::MatrixXd::Zero(n, nu);
  cbar[0] = Eigen::VectorXd::Zero(n);
  for (int t = 0; t < N; ++t) {
    const Mode& md = map.modes[z[t]];
    Abar[t + 1] = md.A * Abar[t];
    Bbar[t + 1] = md.A * Bbar[t];
    Bbar[t + 1].middleCols(t * m, m) += md.B;
    cbar[t + 1] = md.A * cbar[t] + md.c;
  }
  CondensedQp qp;
  qp.z = z;
  qp.H = Eigen::MatrixXd::Zero(nu, nu);
  qp.F = Eigen::MatrixXd::Zero(nu, n);
  qp.f = Eigen::VectorXd::Zero(nu);
  qp.Y = Eigen::MatrixXd::Zero(n, n);
  qp.y = Eigen::VectorXd::Zero(n);
  qp.y0 = 0.0;
  for (int t = 0; t <= N; ++t) {
    const Eigen::MatrixXd& W = t < N ? map.Q : map.P;
    Eigen::MatrixXd BW = Bbar[t].transpose() * W;
    qp.H += BW * Bbar[t];
    qp.F += BW * Abar[t];
    qp.f += BW * cbar[t];
    qp.Y += Abar[t].transpose() * W * Abar[t];
    qp.y += Abar[t].transpose() * W * cbar[t];
    qp.y0 += cbar[t].dot(W * cbar[t]);
  }
  for (int t = 0; t < N; ++t) qp.H.block(t * m, t * m, m, m) += map.R;
  qp.H = (0.5 * (qp.H + qp.H.transpose())).eval();

  int rows = map.terminal_set.rows();
  for (int t = 0; t < N; ++t) rows += map.modes[z[t]].domain.rows();
  qp.G.resize(rows, nu);
  qp.w.resize(rows);
  qp.E.resize(rows, n);
  int r0 = 0;
  for (int t = 0; t < N; ++t) {
    const Polytope& D = map.modes[z[t]].domain;
    const int k = D.rows();
    const Eigen::MatrixXd Fx = D.A.leftCols(n);
    qp.G.middleRows(r0, k) = Fx * Bbar[t];
    qp.G.block(r0, t * m, k, m) += D.A.rightCols(m);
    qp.w.segment(r0, k) = D.b - Fx * cbar[t];
    qp.E.middleRows(r0, k) = -Fx * Abar[t];
    r0 += k;
  }
  const Polytope& Xg = map.terminal_set;
  qp.G.bottomRows(Xg.rows()) = Xg.A * Bbar[N];
  qp.w.tail(Xg.rows()) = Xg.b - Xg.A * cbar[N];
  qp.E.bottomRows(Xg.rows()) = -Xg.A * Abar[N];
  AddUnconstrainedMinimum(&qp);
  return qp;
}

bool DualCut(const CondensedQp& qp, const Eigen::LLT<Eigen::MatrixXd>& llt,
             const Eigen::Ref<const Eigen::VectorXd>& lam, Eigen::Ref<Eigen::VectorXd> a,
             double* b) {
  for (Eigen::Index i = 0; i < lam.size(); ++i)
    if (!(lam[i] >= 0.0) || !std::isfinite(lam[i])) return false;
  Eigen::VectorXd g = Eigen::VectorXd::Zero(qp.H.rows());  // G'lam over the rows with lam > 0
  a.setZero();
  double lt = 0.0;
  for (Eigen::Index i = 0; i < lam.size(); ++i) {
    if (lam[i] == 0.0) continue;
    g.noalias() += lam[i] * qp.G.row(i).transpose();
    a.noalias() += lam[i] * qp.T.row(i).transpose();
    lt += lam[i] * qp.t[i];
  }
  llt.matrixL().solveInPlace(g);
  *b = lt + 0.25 * g.squaredNorm();
  return std::isfinite(*b) && a.allFinite();
}

void AddUnconstrainedMinimum(CondensedQp* qp) {
  Eigen::LLT<Eigen::MatrixXd> llt(qp->H);
  if (llt.info() != Eigen::Success)
    throw std::invalid_argument("condensed Hessian of mode sequence is not positive definite");
  qp->K = llt.solve(qp->F);
  qp->k = llt.solve(qp->f);
  qp->S = qp->Y - qp->F.transpose() * qp->K;
  qp->S = (0.5 * (qp->S + qp->S.transpose())).eval();
  qp->s = qp->y - qp->F.transpose() * qp->k;
  qp->r = qp->y0 - qp->f.dot(qp->k);
  qp->T = -(qp->G * qp->K + qp->E);
  qp->t = qp->w + qp->G * qp->k;
}

}  // namespace modemap
