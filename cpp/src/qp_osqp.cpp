// OSQP 0.6.3 backend: min 0.5 u'(2H)u + (2(F x + f))'u  s.t.  -inf <= G u <= w + E x.
// Set up once (KKT factorized by QDLDL); a solve updates q and u only, warm-started from the
// previous primal/dual solution. OSQP's own polish allocates (it builds a reduced KKT system with
// malloc), so the polish here is ours and allocation-free: the equality QP on the active set that
// OSQP's duals identify, solved through a Cholesky factor of 2H computed at setup, accepted only
// if primal and dual feasible. The returned u is checked by QpWorkspace::Finish.
#include <algorithm>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/qp_solver.hpp"

extern "C" {
#include "osqp.h"
}

namespace modemap {
namespace {

// Dense -> CSC, keeping only nonzeros (upper triangle only when `upper`).
struct Csc {
  std::vector<c_float> x;
  std::vector<c_int> i, p;
  csc mat{};
  template <typename Matrix>
  void Build(const Matrix& M, bool upper) {
    p.assign(1, 0);
    for (Eigen::Index c = 0; c < M.cols(); ++c) {
      Eigen::Index rmax = upper ? c + 1 : M.rows();
      for (Eigen::Index r = 0; r < rmax; ++r) {
        if (M(r, c) != 0.0) {
          x.push_back(M(r, c));
          i.push_back(static_cast<c_int>(r));
        }
      }
      p.push_back(static_cast<c_int>(x.size()));
    }
    if (x.empty()) {  // OSQP wants non-null arrays
      x.push_back(0.0);
      i.push_back(0);
    }
    mat.nzmax = p.back();
    mat.m = static_cast<c_int>(M.rows());
    mat.n = static_cast<c_int>(M.cols());
    mat.p = p.data();
    mat.i = i.data();
    mat.x = x.data();
    mat.nz = -1;
  }
};

class OsqpWorkspace final : public QpWorkspace {
 public:
  static constexpr double kRefineEps = 1e-7;
  OsqpWorkspace(std::shared_ptr<const CondensedQp> qp, const QpSettings& s)
      : QpWorkspace(QpBackend::kOsqp, std::move(qp), s) {
    const int nu = static_cast<int>(qp_->H.rows()), rows = static_cast<int>(qp_->G.rows());
    P_.Build(2.0 * qp_->H, true);
    A_.Build(qp_->G, false);
    q_.assign(nu, 0.0);
    l_.assign(rows, -OSQP_INFTY);
    u_bound_.assign(rows, 0.0);
    // A feasible-looking initial rhs for the setup (replaced at every solve).
    for (int r = 0; r < rows; ++r) u_bound_[r] = qp_->w[r];
    OSQPData data{};
    data.n = nu;
    data.m = rows;
    data.P = &P_.mat;
    data.A = &A_.mat;
    data.q = q_.data();
    data.l = l_.data();
    data.u = u_bound_.data();
    OSQPSettings settings;
    osqp_set_default_settings(&settings);
    settings.eps_abs = s.osqp_eps;
    settings.eps_rel = s.osqp_eps;
    settings.max_iter = s.osqp_max_iter;
    // The regions' vertices lie on the boundary of X_f^z: nearly infeasible QPs are the rule,
    // so infeasibility needs a sharper certificate than OSQP's default 1e-4 (1e-6: no false
    // verdict in tests/, and far fewer iterations on truly infeasible QPs than 1e-9).
    settings.eps_prim_inf = s.osqp_eps_infeasible;
    settings.eps_dual_inf = s.osqp_eps_infeasible;
    settings.polish = 0;  // see Polish()
    settings.warm_start = s.warm_start ? 1 : 0;
    settings.verbose = 0;
    settings.time_limit = 0;
    // Polish data: 2H = L L', Mt = L^-1 G' (nu x rows), buffers sized for up to nu active rows.
    Eigen::LLT<Eigen::MatrixXd> llt(2.0 * qp_->H);
    if (llt.info() != Eigen::Success)
      throw std::runtime_error("OSQP setup: H is not positive definite");
    L_ = llt.matrixL();
    Mt_ = L_.triangularView<Eigen::Lower>().solve(qp_->G.transpose());
    v_ = Eigen::VectorXd::Zero(nu);
    up_ = Eigen::VectorXd::Zero(nu);
    lam_.assign(nu, 0.0);
    S_.assign(static_cast<std::size_t>(nu) * nu, 0.0);
    MA_.assign(static_cast<std::size_t>(nu) * nu, 0.0);
    active_.assign(nu, 0);
    c_int flag = osqp_setup(&work_, &data, &settings);
    if (flag != 0 || !work_) {
      work_ = nullptr;
      throw std::runtime_error("OSQP setup failed (error " + std::to_string(flag) + ")");
    }
    // OSQP's own data, estimated: its copies of P and A, the KKT matrix (P + A + rows) and its
    // LDL' factor (about twice the KKT's entries), 16 bytes an entry, and ~20 vectors of n + m.
    const double nnz = static_cast<double>(P_.x.size() + A_.x.size());
    osqp_bytes_ = static_cast<std::size_t>(16.0 * (2.0 * nnz + 3.0 * (nnz + rows)) +
                                           8.0 * 20.0 * (nu + rows));
    // osqp_setup copied P and A (copy_csc_mat): our CSC buffers are no longer needed.
    P_ = Csc();
    A_ = Csc();
  }

  ~OsqpWorkspace() override {
    if (work_) osqp_cleanup(work_);
  }

  QpStatus Solve(const Eigen::Ref<const Eigen::VectorXd>& x, double time_limit_s) override {
    iterations_ = 0;
    cost_ = std::numeric_limits<double>::infinity();
    if (settings_.force_failure) return QpStatus::kForcedFailure;
    lin_.noalias() = qp_->F * x;
    lin_ += qp_->f;
    rhs_.noalias() = qp_->E * x;
    rhs_ += qp_->w;
    for (Eigen::Index i = 0; i < lin_.size(); ++i) q_[i] = 2.0 * lin_[i];
    for (Eigen::Index i = 0; i < rhs_.size(); ++i) u_bound_[i] = rhs_[i];
    if (osqp_update_lin_cost(work_, q_.data()) != 0 ||
        osqp_update_upper_bound(work_, u_bound_.data()) != 0) {
      return QpStatus::kNumericalError;
    }
    osqp_update_time_limit(work_, time_limit_s > 0.0 ? time_limit_s : 0.0);
    osqp_solve(work_);
    iterations_ = static_cast<int>(work_->info->iter);
    switch (work_->info->status_val) {
      case OSQP_SOLVED: {
        if (settings_.osqp_polish && Polish()) return Finish(x, up_.data());
        QpStatus st = Finish(x, work_->solution->x);
        if (st != QpStatus::kConstraintViolation || settings_.osqp_eps <= kRefineEps) return st;
        // Loose ADMM answer and no polish: continue from it (warm) to a tight tolerance, once.
        osqp_update_eps_abs(work_, kRefineEps);
        osqp_update_eps_rel(work_, kRefineEps);
        osqp_solve(work_);
        iterations_ += static_cast<int>(work_->info->iter);
        osqp_update_eps_abs(work_, settings_.osqp_eps);
        osqp_update_eps_rel(work_, settings_.osqp_eps);
        if (work_->info->status_val != OSQP_SOLVED) return st;
        if (settings_.osqp_polish && Polish()) return Finish(x, up_.data());
        return Finish(x, work_->solution->x);
      }
      case OSQP_PRIMAL_INFEASIBLE:
      case OSQP_PRIMAL_INFEASIBLE_INACCURATE:
        return QpStatus::kInfeasible;
      case OSQP_MAX_ITER_REACHED:
        return QpStatus::kMaxIterations;
      case OSQP_TIME_LIMIT_REACHED:
        return QpStatus::kTimeLimit;
      default:
        return QpStatus::kNumericalError;
    }
  }

 private:
  // Equality-constrained QP on the active set {i : slack_i < y_i}: with v = L^-1 q and M = G L^-T,
  // (M_A M_A') lam = -(b_A + M_A v) and u = -L^-T (v + M_A' lam). True when the result is
  // dual feasible (lam >= 0) and primal feasible; then up_ holds it.
  bool Polish() {
    const int nu = static_cast<int>(v_.size());
    const int rows = static_cast<int>(rhs_.size());
    const c_float* y = work_->solution->y;
    const c_float* u_admm = work_->solution->x;
    // OSQP's own rule: row i is active at the upper bound when its slack is below its dual.
    int k = 0;
    for (int i = 0; i < rows; ++i) {
      double gi = 0.0;
      for (int j = 0; j < nu; ++j) gi += qp_->G(i, j) * u_admm[j];
      if (rhs_[i] - gi < y[i]) {
        if (k == nu) return false;  // more active rows than variables: degenerate, keep ADMM's
        active_[k++] = i;
      }
    }
    for (int j = 0; j < nu; ++j) v_[j] = q_[j];
    L_.triangularView<Eigen::Lower>().solveInPlace(v_);
    const double tol = 1e-2 * settings_.feasibility_tol;
    // A few primal-dual active-set corrections when the guess is slightly off.
    for (int iter = 0; iter < 2 * nu + 2; ++iter) {
      Eigen::Map<Eigen::MatrixXd> MA(MA_.data(), k, nu);
      Eigen::Map<Eigen::VectorXd> lam(lam_.data(), k);
      for (int a = 0; a < k; ++a) {
        MA.row(a) = Mt_.col(active_[a]).transpose();
        lam[a] = -(rhs_[active_[a]] + Mt_.col(active_[a]).dot(v_));
      }
      up_ = v_;
      if (k > 0) {
        Eigen::Map<Eigen::MatrixXd> S(S_.data(), k, k);
        S.noalias() = MA * MA.transpose();
        Eigen::LLT<Eigen::Ref<Eigen::MatrixXd>> chol(S);
        if (chol.info() != Eigen::Success) return false;
        chol.solveInPlace(lam);
        int worst = -1;
        for (int a = 0; a < k; ++a) {
          if (lam[a] < -1e-10 && (worst < 0 || lam[a] < lam[worst])) worst = a;
        }
        if (worst >= 0) {  // dual infeasible: release that row
          active_[worst] = active_[--k];
          continue;
        }
        up_.noalias() += MA.transpose() * lam;
      }
      up_ = -up_;
      L_.transpose().triangularView<Eigen::Upper>().solveInPlace(up_);
      int worst = -1;
      double worst_v = tol;
      for (int i = 0; i < rows; ++i) {
        double v = qp_->G.row(i).dot(up_) - rhs_[i];
        if (v > worst_v) {
          worst_v = v;
          worst = i;
        }
      }
      if (worst < 0) return up_.allFinite();
      if (k == nu) return false;
      active_[k++] = worst;  // primal infeasible: add the most violated row
    }
    return false;
  }

  std::size_t bytes() const override {
    return sizeof(*this) + osqp_bytes_ +
           8 * (L_.size() + Mt_.size() + v_.size() + up_.size() + lam_.size() + S_.size() +
                MA_.size() + q_.size() + l_.size() + u_bound_.size() + u_.size() + rhs_.size() +
                lin_.size() + scratch_.size()) +
           4 * active_.size();
  }

  Csc P_, A_;
  std::size_t osqp_bytes_ = 0;
  Eigen::MatrixXd L_, Mt_;
  Eigen::VectorXd v_, up_;
  std::vector<double> lam_, S_, MA_;
  std::vector<int> active_;
  std::vector<c_float> q_, l_, u_bound_;
  OSQPWorkspace* work_ = nullptr;
};

}  // namespace

std::unique_ptr<QpWorkspace> MakeOsqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings) {
  return std::make_unique<OsqpWorkspace>(std::move(qp), settings);
}

}  // namespace modemap
