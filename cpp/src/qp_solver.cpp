#include "modemap/qp_solver.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>

namespace modemap {

const char* QpBackendName(QpBackend backend) {
  switch (backend) {
    case QpBackend::kDaqp:
      return "daqp";
    case QpBackend::kOsqp:
      return "osqp";
  }
  return "unknown";
}

QpBackend ParseQpBackend(const std::string& name) {
  if (name == "daqp") return QpBackend::kDaqp;
  if (name == "osqp") return QpBackend::kOsqp;
  throw std::invalid_argument("unknown QP backend '" + name + "' (expected 'daqp' or 'osqp')");
}

const char* QpStatusMessage(QpStatus status) {
  switch (status) {
    case QpStatus::kSolved:
      return "solved";
    case QpStatus::kInfeasible:
      return "infeasible";
    case QpStatus::kMaxIterations:
      return "max_iterations";
    case QpStatus::kTimeLimit:
      return "time_limit";
    case QpStatus::kNonFinite:
      return "nonfinite";
    case QpStatus::kConstraintViolation:
      return "constraint_violation";
    case QpStatus::kNumericalError:
      return "numerical_error";
    case QpStatus::kForcedFailure:
      return "forced_failure";
    case QpStatus::kNotSolved:
      return "not_solved";
  }
  return "unknown";
}

void QpSettings::Validate() const {
  if (!(feasibility_tol > 0.0 && std::isfinite(feasibility_tol)))
    throw std::invalid_argument("QpSettings.feasibility_tol must be positive and finite");
  if (!(osqp_eps > 0.0 && osqp_eps < 1.0))
    throw std::invalid_argument("QpSettings.osqp_eps must be in (0, 1)");
  if (!(osqp_eps_infeasible > 0.0 && osqp_eps_infeasible < 1.0))
    throw std::invalid_argument("QpSettings.osqp_eps_infeasible must be in (0, 1)");
  if (osqp_max_iter < 1) throw std::invalid_argument("QpSettings.osqp_max_iter must be >= 1");
  if (daqp_iter_limit < 1) throw std::invalid_argument("QpSettings.daqp_iter_limit must be >= 1");
}

QpWorkspace::QpWorkspace(QpBackend backend, std::shared_ptr<const CondensedQp> qp,
                         const QpSettings& s)
    : backend_(backend), qp_(std::move(qp)), settings_(s) {
  const Eigen::Index nu = qp_->H.rows(), rows = qp_->G.rows();
  u_ = Eigen::VectorXd::Zero(nu);
  lin_ = Eigen::VectorXd::Zero(nu);
  rhs_ = Eigen::VectorXd::Zero(rows);
  scratch_ = Eigen::VectorXd::Zero(std::max(nu, rows));
}

QpStatus QpWorkspace::Finish(const Eigen::Ref<const Eigen::VectorXd>& x, const double* u_raw) {
  const Eigen::Index nu = u_.size(), rows = rhs_.size();
  cost_ = std::numeric_limits<double>::infinity();
  for (Eigen::Index i = 0; i < nu; ++i) {
    if (!std::isfinite(u_raw[i])) return QpStatus::kNonFinite;
    u_[i] = u_raw[i];
  }
  // rhs_ holds w + E x (set by the backend before solving).
  auto Gu = scratch_.head(rows);
  Gu.noalias() = qp_->G * u_;
  const double violation = rows ? (Gu - rhs_).maxCoeff() : 0.0;
  auto Hu = scratch_.head(nu);
  Hu.noalias() = qp_->H * u_;
  double c = u_.dot(Hu) + 2.0 * u_.dot(lin_) + 2.0 * qp_->y.dot(x) + qp_->y0;
  for (Eigen::Index i = 0; i < x.size(); ++i) c += x[i] * qp_->Y.row(i).dot(x);
  return Accept(u_.data(), violation, c);
}

QpStatus QpWorkspace::Accept(const double* u_raw, double violation, double cost) {
  const Eigen::Index nu = u_.size();
  cost_ = std::numeric_limits<double>::infinity();
  violation_ = violation;
  for (Eigen::Index i = 0; i < nu; ++i) {
    if (!std::isfinite(u_raw[i])) return QpStatus::kNonFinite;
    u_[i] = u_raw[i];
  }
  if (!(violation <= settings_.feasibility_tol)) return QpStatus::kConstraintViolation;
  if (!std::isfinite(cost)) return QpStatus::kNonFinite;
  cost_ = cost;
  return QpStatus::kSolved;
}

std::unique_ptr<QpWorkspace> MakeDaqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings);
std::unique_ptr<QpWorkspace> MakeOsqpWorkspace(std::shared_ptr<const CondensedQp> qp,
                                               const QpSettings& settings);

std::unique_ptr<QpWorkspace> MakeQpWorkspace(QpBackend backend,
                                             std::shared_ptr<const CondensedQp> qp,
                                             const QpSettings& settings) {
  if (!qp) throw std::invalid_argument("MakeQpWorkspace: qp is null");
  settings.Validate();
  switch (backend) {
    case QpBackend::kDaqp:
      return MakeDaqpWorkspace(std::move(qp), settings);
    case QpBackend::kOsqp:
      return MakeOsqpWorkspace(std::move(qp), settings);
  }
  throw std::invalid_argument("MakeQpWorkspace: unknown backend");
}

}  // namespace modemap
