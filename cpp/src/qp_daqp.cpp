// DAQP backend: min 0.5 u'(2H)u + (2(F x + f))'u  s.t.  G u <= w + E x.
// Set up once (Cholesky of H, M = G R^-1); a solve rewrites f and the upper bounds, updates the
// LDP vectors (DAQP_UPDATE_v | DAQP_UPDATE_d) and starts from the previous working set.
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/qp_solver.hpp"

#include "daqp_problem.hpp"

namespace modemap {
namespace {

class DaqpWorkspace final : public QpWorkspace {
 public:
  DaqpWorkspace(std::shared_ptr<const CondensedQp> qp, const QpSettings& s)
      : QpWorkspace(QpBackend::kDaqp, std::move(qp), s) {
    const int nu = static_cast<int>(qp_->H.rows()), rows = static_cast<int>(qp_->G.rows());
    H2_ = 2.0 * qp_->H;  // symmetric: row/column major alike
    f_.assign(nu, 0.0);
    bu_.assign(rows, 0.0);
    bl_.assign(rows, -DAQP_INF);
    sense_.assign(rows, 0);
    x_.assign(nu, 0.0);
    lam_.assign(rows + 1, 0.0);
    problem_ = MakeDaqpProblem(nu, rows, 0, H2_.data(), f_.data(),
                               const_cast<c_float*>(qp_->G.data()),  // row-major, read only
                               bu_.data(), bl_.data(), sense_.data());
    work_ = static_cast<DAQPWorkspace*>(std::calloc(1, sizeof(DAQPWorkspace)));
    if (!work_) throw std::bad_alloc();
    allocate_daqp_settings(work_);
    work_->settings->iter_limit = s.daqp_iter_limit;
    DAQPSettings saved = *work_->settings;
    c_float setup_time = 0;
    int flag = setup_daqp_main(&problem_, work_, &setup_time, 0);
    if (flag < 0) {
      std::free(work_);
      work_ = nullptr;
      throw std::runtime_error("DAQP setup failed (exit flag " + std::to_string(flag) + ")");
    }
    *work_->settings = saved;
  }

  ~DaqpWorkspace() override {
    if (work_) FreeDaqpWorkspace(work_);
  }

  QpStatus Solve(const Eigen::Ref<const Eigen::VectorXd>& x, double /*time_limit_s*/) override {
    iterations_ = 0;
    cost_ = std::numeric_limits<double>::infinity();
    if (settings_.force_failure) return QpStatus::kForcedFailure;
    lin_.noalias() = qp_->F * x;
    lin_ += qp_->f;
    rhs_.noalias() = qp_->E * x;
    rhs_ += qp_->w;
    for (Eigen::Index i = 0; i < lin_.size(); ++i) f_[i] = 2.0 * lin_[i];
    for (Eigen::Index i = 0; i < rhs_.size(); ++i) bu_[i] = rhs_[i];
    if (!settings_.warm_start) {
      daqp_deactivate_constraints(work_);
    }
    int flag = daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, work_, &problem_);
    if (flag < 0) {
      daqp_deactivate_constraints(work_);
      return flag == DAQP_EXIT_INFEASIBLE ? QpStatus::kInfeasible : QpStatus::kNumericalError;
    }
    DAQPResult res{};
    res.x = x_.data();
    res.lam = lam_.data();
    daqp_solve(&res, work_);
    iterations_ = res.iter;
    switch (res.exitflag) {
      case DAQP_EXIT_OPTIMAL:
      case DAQP_EXIT_SOFT_OPTIMAL:
      case DAQP_EXIT_OPTIMAL_INEXACT:
        return Finish(x, x_.data());
      case DAQP_EXIT_INFEASIBLE:
        daqp_deactivate_constraints(work_);
        return QpStatus::kInfeasible;
      case DAQP_EXIT_ITERLIMIT:
        daqp_deactivate_constraints(work_);
        return QpStatus::kMaxIterations;
      default:
        daqp_deactivate_constraints(work_);
        return QpStatus::kNumericalError;
    }
  }

 private:
  Eigen::MatrixXd H2_;
  std::vector<c_float> f_, bu_, bl_, x_, lam_;
  std::vector<int> sense_;
  DAQPProblem problem_{};
  DAQPWorkspace* work_ = nullptr;
};

}  // namespace

std::unique_ptr<QpWorkspace> MakeDaqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings) {
  return std::make_unique<DaqpWorkspace>(std::move(qp), settings);
}

}  // namespace modemap
