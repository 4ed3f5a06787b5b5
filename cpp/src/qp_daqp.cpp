// DAQP backend, in the deviation d = u - u*(x) from the unconstrained minimizer u*(x) = -(K x + k)
// (CondensedQp): min 0.5 d'(2H)d  s.t.  G d <= t - T x, then u = u*(x) + d and the cost is
// J(x) + d'H d. The problem has no linear term, so a solve rewrites only the upper bounds
// (DAQP_UPDATE_d, O(rows): no product with M = G R^-1, which is set up once with the Cholesky
// factor of H) and starts from the previous working set. Where t - T x >= 0, d = 0 is the solution
// and DAQP is not called (its working set is emptied: the solution's). The feasibility check is
// max(G d - (t - T x)), the same rows.
#include <cmath>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "daqp_problem.hpp"
#include "modemap/qp_solver.hpp"

namespace modemap {
namespace {

class DaqpWorkspace final : public QpWorkspace {
 public:
  DaqpWorkspace(std::shared_ptr<const CondensedQp> qp, const QpSettings& s)
      : QpWorkspace(QpBackend::kDaqp, std::move(qp), s) {
    const int nu = static_cast<int>(qp_->H.rows()), rows = static_cast<int>(qp_->G.rows());
    H2_ = 2.0 * qp_->H;  // symmetric: row/column major alike
    bu_.assign(rows, 0.0);
    bl_.assign(rows, -DAQP_INF);
    sense_.assign(rows, 0);
    x_.assign(nu, 0.0);
    lam_.assign(rows + 1, 0.0);
    mult_ = Eigen::VectorXd::Zero(rows);
    if (!qp_->HasUnconstrainedMinimum())
      throw std::invalid_argument(
          "DAQP workspace: the QP lacks its unconstrained minimum "
          "(AddUnconstrainedMinimum)");
    problem_ = MakeDaqpProblem(nu, rows, 0, H2_.data(), /*f=*/nullptr,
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

  // DAQP's multipliers of the rows G d <= t - T x are those of G u <= w + E x (the same rows,
  // the variable shifted by u*(x)); zero where d = 0 solved it.
  const Eigen::VectorXd* multipliers() const override { return mult_valid_ ? &mult_ : nullptr; }

  QpStatus Solve(const Eigen::Ref<const Eigen::VectorXd>& x, double /*time_limit_s*/) override {
    iterations_ = 0;
    cost_ = std::numeric_limits<double>::infinity();
    mult_valid_ = false;
    if (settings_.force_failure) return QpStatus::kForcedFailure;
    const CondensedQp& q = *qp_;
    const Eigen::Index rows = q.G.rows();
    lin_.noalias() = -q.K * x;  // u*(x)
    lin_ -= q.k;
    rhs_.noalias() = -q.T * x;  // t - T x: the rows' slack at u*(x)
    rhs_ += q.t;
    const double bound = q.MinimumCost(x);
    // (a crafted map can overflow them; then no row could be certified)
    if (!rhs_.allFinite() || !lin_.allFinite() || !std::isfinite(bound))
      return QpStatus::kNonFinite;
    if (rows == 0 || rhs_.minCoeff() >= 0.0) {  // u*(x) is feasible: d = 0
      daqp_deactivate_constraints(work_);
      mult_.setZero();
      const QpStatus st = Accept(lin_.data(), rows ? -rhs_.minCoeff() : 0.0, bound);
      mult_valid_ = st == QpStatus::kSolved;
      return st;
    }
    for (Eigen::Index i = 0; i < rows; ++i) bu_[i] = rhs_[i];
    if (!settings_.warm_start) daqp_deactivate_constraints(work_);
    int flag = daqp_update_ldp(DAQP_UPDATE_d, work_, &problem_);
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
      case DAQP_EXIT_OPTIMAL_INEXACT: {
        const Eigen::Map<const Eigen::VectorXd> d(x_.data(), x_.size());
        auto Gd = scratch_.head(rows);
        Gd.noalias() = q.G * d;
        const double violation = (Gd - rhs_).maxCoeff();
        auto Hd = scratch_.head(d.size());
        Hd.noalias() = q.H * d;
        lin_ += d;  // u = u*(x) + d
        for (Eigen::Index i = 0; i < rows; ++i) mult_[i] = lam_[i] > 0.0 ? lam_[i] : 0.0;
        const QpStatus st = Accept(lin_.data(), violation, bound + d.dot(Hd));
        mult_valid_ = st == QpStatus::kSolved;
        return st;
      }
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
  std::vector<c_float> bu_, bl_, x_, lam_;
  std::vector<int> sense_;
  Eigen::VectorXd mult_;
  bool mult_valid_ = false;
  DAQPProblem problem_{};
  DAQPWorkspace* work_ = nullptr;
};

}  // namespace

std::unique_ptr<QpWorkspace> MakeDaqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings) {
  return std::make_unique<DaqpWorkspace>(std::move(qp), settings);
}

}  // namespace modemap
