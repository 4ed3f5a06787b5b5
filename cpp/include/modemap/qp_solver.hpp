// Condensed QP (4) workspaces: one per mode sequence, set up and factorized once, then solved for
// many states x (only the x-dependent vectors change, warm-started). Two backends behind one
// interface: DAQP (dense dual active set) and OSQP 0.6 (ADMM, polished).
#pragma once

#include <Eigen/Dense>
#include <cstddef>
#include <memory>
#include <string>

#include "modemap/condensing.hpp"

namespace modemap {

enum class QpBackend { kDaqp = 0, kOsqp = 1 };

/// "daqp" / "osqp".
const char* QpBackendName(QpBackend backend);
/// Inverse of QpBackendName. @throws std::invalid_argument for any other name.
QpBackend ParseQpBackend(const std::string& name);

/// Outcome of one QP solve (message table: QpStatusMessage). Only kSolved is ever applied.
enum class QpStatus {
  kSolved = 0,           // optimal, finite, and checked feasible by us
  kInfeasible,           // the solver proved (primal) infeasibility
  kMaxIterations,        // iteration limit reached
  kTimeLimit,            // the time budget ran out in the solver
  kNonFinite,            // the solver returned NaN/Inf
  kConstraintViolation,  // returned u violates G u <= w + E x by more than feasibility_tol
  kNumericalError,       // any other solver failure (cycling, non-convex, setup error, ...)
  kForcedFailure,        // injected by QpSettings::force_failure (tests of the fallbacks)
  kNotSolved,            // not attempted (budget exhausted before this QP)
};

/// A fixed description of each QpStatus ("solved", "primal infeasible", ...).
const char* QpStatusMessage(QpStatus status);

/// QP solver settings; defaults are named constants. Validated by MakeQpWorkspace().
struct QpSettings {
  static constexpr double kDefaultFeasibilityTol = 1e-6;
  // Loose on purpose: the polish (an active-set equality QP) makes the answer exact, and OSQP
  // needs thousands of iterations at 1e-6 on these ill-conditioned QPs (stiff wall modes).
  static constexpr double kDefaultOsqpEps = 1e-4;
  static constexpr double kDefaultOsqpEpsInfeasible = 1e-6;
  static constexpr int kDefaultOsqpMaxIter = 10000;
  static constexpr bool kDefaultOsqpPolish = true;
  static constexpr int kDefaultDaqpIterLimit = 1000;
  static constexpr bool kDefaultWarmStart = true;

  /// A returned u with max(G u - w - E x) above this is refused (kConstraintViolation).
  double feasibility_tol = kDefaultFeasibilityTol;
  /// OSQP eps_abs = eps_rel.
  double osqp_eps = kDefaultOsqpEps;
  /// OSQP eps_prim_inf = eps_dual_inf (infeasibility certificates).
  double osqp_eps_infeasible = kDefaultOsqpEpsInfeasible;
  int osqp_max_iter = kDefaultOsqpMaxIter;
  bool osqp_polish = kDefaultOsqpPolish;
  int daqp_iter_limit = kDefaultDaqpIterLimit;
  /// Start from the previous solve's solution (OSQP) / active set (DAQP).
  bool warm_start = kDefaultWarmStart;
  /// Testing hook (the one of the library; QpWorkspace::set_force_failure switches it later):
  /// every solve returns kForcedFailure without calling the solver.
  bool force_failure = false;

  /// @throws std::invalid_argument naming the first invalid field.
  void Validate() const;
};

/// A prepared QP (4) for one mode sequence. Not thread-safe: one thread solves at a time.
/// Solve() performs no heap allocation and creates no threads.
class QpWorkspace {
 public:
  virtual ~QpWorkspace() = default;
  QpWorkspace(const QpWorkspace&) = delete;
  QpWorkspace& operator=(const QpWorkspace&) = delete;

  /// Solves min q_z(u, x) s.t. G u <= w + E x. On kSolved, u() and cost() hold the checked
  /// solution and the full cost (2a); otherwise cost() is +inf and u() is unspecified.
  /// `time_limit_s` <= 0 means none (honoured by OSQP; DAQP solves are not interruptible).
  /// Precondition: x.size() == qp().F.cols() and x finite.
  virtual QpStatus Solve(const Eigen::Ref<const Eigen::VectorXd>& x, double time_limit_s = 0.0) = 0;

  QpBackend backend() const { return backend_; }
  const CondensedQp& qp() const { return *qp_; }
  const std::shared_ptr<const CondensedQp>& shared_qp() const { return qp_; }
  const Eigen::VectorXd& u() const { return u_; }
  double cost() const { return cost_; }
  /// Solver iterations of the last solve.
  int iterations() const { return iterations_; }
  /// max(G u - w - E x) of the last solution (<= feasibility_tol when solved).
  double violation() const { return violation_; }
  /// The multipliers (>= 0, one per row of G u <= w + E x) of the last kSolved solve, or nullptr
  /// when the backend does not report them (OSQP) or the last solve did not succeed.
  virtual const Eigen::VectorXd* multipliers() const { return nullptr; }
  /// The dual cut (a, b) of the last kSolved solve's multipliers (DualCut, condensing.hpp),
  /// formed without G (the DAQP backend's LDP rows); false, a and b unspecified, when there are
  /// no multipliers or the cut is not finite. Precondition: a.size() == qp().F.cols().
  virtual bool DualCut(Eigen::Ref<Eigen::VectorXd> /*a*/, double* /*b*/) const { return false; }
  /// Forgets the warm start (the next solve starts from an empty working set / zero).
  virtual void ResetWarmStart() {}
  /// Bytes this workspace holds beyond its CondensedQp (the solver's internal copies included).
  virtual std::size_t bytes() const = 0;
  /// The testing hook QpSettings::force_failure, switched after setup: every Solve() returns
  /// kForcedFailure without calling the solver (its warm start is kept) while it is on.
  void set_force_failure(bool on) { settings_.force_failure = on; }

 protected:
  QpWorkspace(QpBackend backend, std::shared_ptr<const CondensedQp> qp, const QpSettings& s);
  /// Shared post-check: finiteness, feasibility, cost. Sets u_, cost_, violation_.
  /// Precondition: rhs_ = w + E x and lin_ = F x + f.
  QpStatus Finish(const Eigen::Ref<const Eigen::VectorXd>& x, const double* u_raw);
  /// The same with the violation max(G u - w - E x) and the cost computed by the backend (in an
  /// equivalent form): refuses a non-finite u or cost and a violation above feasibility_tol.
  QpStatus Accept(const double* u_raw, double violation, double cost);

  QpBackend backend_;
  std::shared_ptr<const CondensedQp> qp_;
  QpSettings settings_;
  Eigen::VectorXd u_, rhs_, lin_, scratch_;  // sized at construction
  double cost_ = 0.0;
  double violation_ = 0.0;
  int iterations_ = 0;
};

/// Sets up (and factorizes) the QP of `qp` for `backend`.
/// @throws std::invalid_argument for invalid settings or a null qp,
///         std::runtime_error if the solver's setup fails (message names the solver's reason).
std::unique_ptr<QpWorkspace> MakeQpWorkspace(QpBackend backend,
                                             std::shared_ptr<const CondensedQp> qp,
                                             const QpSettings& settings = QpSettings());

}  // namespace modemap
