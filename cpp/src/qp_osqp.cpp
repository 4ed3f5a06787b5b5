// OSQP 0.6.3 backend: min 0.5 u'(2H)u + (2(F x + f))'u  s.t.  -inf <= G u <= w + E x.
// Set up once (KKT factorized by QDLDL); a solve updates q and u only, warm-started from the
// previous primal/dual solution, then polished. The returned u is checked by QpWorkspace::Finish.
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
  void Build(const Eigen::MatrixXd& M, bool upper) {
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
    // so infeasibility needs a much sharper certificate than OSQP's default 1e-4.
    settings.eps_prim_inf = s.osqp_eps_infeasible;
    settings.eps_dual_inf = s.osqp_eps_infeasible;
    settings.polish = s.osqp_polish ? 1 : 0;
    settings.warm_start = s.warm_start ? 1 : 0;
    settings.verbose = 0;
    settings.time_limit = 0;
    c_int flag = osqp_setup(&work_, &data, &settings);
    if (flag != 0 || !work_) {
      work_ = nullptr;
      throw std::runtime_error("OSQP setup failed (error " + std::to_string(flag) + ")");
    }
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
      case OSQP_SOLVED:
        return Finish(x, work_->solution->x);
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
  Csc P_, A_;
  std::vector<c_float> q_, l_, u_bound_;
  OSQPWorkspace* work_ = nullptr;
};

}  // namespace

std::unique_ptr<QpWorkspace> MakeOsqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings) {
  return std::make_unique<OsqpWorkspace>(std::move(qp), settings);
}

}  // namespace modemap
