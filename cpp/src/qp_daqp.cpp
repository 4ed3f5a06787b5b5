// DAQP backend, in the deviation d = u - u*(x) from the unconstrained minimizer u*(x) = -(K x + k)
// (CondensedQp): min d'H d  s.t.  G d <= t - T x, then u = u*(x) + d and the cost is J(x) + d'H d.
//
// The LDP transform is ours, DAQP gets H = NULL (an LDP: min 0.5|v|^2 s.t. bl <= A v <= bu):
// with 2H = R'R (R = sqrt(2) L', H = L L'), v = R d and A = G R^-1 (A' = L^-1 G' / sqrt(2), one
// triangular solve). The rows are compacted first (docs/cpp-core.md, "Memory"):
//   - rows of G that are identically zero are not given to DAQP: they constrain x only
//     (0 <= t_i - T_i x) and are checked directly (infeasible below -primal_tol, as DAQP does);
//   - a row whose G and T rows are the exact negatives of an earlier one's is merged into that
//     row as its lower bound (DAQP's two-sided rows: bl = -(t_j - T_j x)); its multiplier is
//     DAQP's negative one.
// The rows of A are scaled to unit norm (as DAQP normalizes them), so DAQP's M, its normalized
// copy made at setup, equals A: it is freed and DAQP solves from A (it reads the problem's A in
// its refinement too), so the workspace holds one rows x Nm matrix, and G itself is not needed
// by a solve (the store releases it, SequenceQpStore). Recovering d is a triangular solve, the
// feasibility check is max over the rows of (A v - bu, bl - A v) (in the original rows' units),
// and the dual cut (DualCut) is formed from A as well. A solve rewrites only the bounds
// (DAQP_UPDATE_d, O(rows)) and starts from the previous working set. Where t - T x >= 0, d = 0 is
// the solution and DAQP is not called (its working set is emptied: the solution's).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <mutex>
#include <new>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <vector>

#include "daqp_problem.hpp"
#include "modemap/qp_solver.hpp"

namespace modemap {
namespace {

// A hash of row i of G with its sign normalized (first nonzero positive): equal for a row and
// its negative.
std::uint64_t CanonicalRowHash(const CondensedQp::RowMatrix& G, Eigen::Index i) {
  const Eigen::Index n = G.cols();
  double sign = 1.0;
  for (Eigen::Index j = 0; j < n; ++j) {
    if (G(i, j) != 0.0) {
      sign = G(i, j) > 0.0 ? 1.0 : -1.0;
      break;
    }
  }
  std::uint64_t h = 1469598103934665603ull;
  for (Eigen::Index j = 0; j < n; ++j) {
    const double v = sign * G(i, j) + 0.0;  // (-0.0 -> 0.0)
    std::uint64_t bits;
    std::memcpy(&bits, &v, sizeof bits);
    h = (h ^ bits) * 1099511628211ull;
  }
  return h;
}

// DAQP's setup allocates with unchecked mallocs (a NULL is written through). Before it, the
// bytes it will take are claimed and released with a checked allocation, under one lock for all
// setups of the process: when that claim fails, the setup is not attempted (std::bad_alloc).
std::mutex daqp_setup_mu;

std::size_t DaqpSetupBytes(int n, int m) {
  const std::size_t n1 = static_cast<std::size_t>(n) + 1, mm = static_cast<std::size_t>(m);
  return 8 * (static_cast<std::size_t>(n) * mm + 4 * mm + 6 * n1 + n1 * (n1 + 1) / 2) + 4096;
}

class DaqpWorkspace final : public QpWorkspace {
 public:
  DaqpWorkspace(std::shared_ptr<const CondensedQp> qp, const QpSettings& s)
      : QpWorkspace(QpBackend::kDaqp, std::move(qp), s) {
    if (!qp_->HasUnconstrainedMinimum())
      throw std::invalid_argument(
          "DAQP workspace: the QP lacks its unconstrained minimum "
          "(AddUnconstrainedMinimum)");
    const CondensedQp& q = *qp_;
    nu_ = static_cast<int>(q.H.rows());
    rows_ = static_cast<int>(q.G.rows());
    Eigen::LLT<Eigen::MatrixXd> llt(q.H);
    if (llt.info() != Eigen::Success)
      throw std::runtime_error("DAQP workspace: the condensed Hessian is not positive definite");
    L_ = llt.matrixL();
    // Compact rows.
    std::unordered_multimap<std::uint64_t, int> seen;  // canonical hash -> compact row
    seen.reserve(rows_);
    for (int i = 0; i < rows_; ++i) {
      if ((q.G.row(i).array() == 0.0).all()) {
        zero_.push_back(i);
        continue;
      }
      const std::uint64_t h = CanonicalRowHash(q.G, i);
      bool merged = false;
      auto range = seen.equal_range(h);
      for (auto it = range.first; it != range.second && !merged; ++it) {
        const int c = it->second, j = up_[c];
        if (lo_[c] < 0 && (q.G.row(i) == -q.G.row(j)) && (q.T.row(i) == -q.T.row(j))) {
          lo_[c] = i;
          merged = true;
        }
      }
      if (merged) continue;
      seen.emplace(h, static_cast<int>(up_.size()));
      up_.push_back(i);
      lo_.push_back(-1);
    }
    mc_ = static_cast<int>(up_.size());
    bu_.assign(mc_, 0.0);
    bl_.assign(mc_, -DAQP_INF);
    sense_.assign(mc_, 0);
    x_.assign(nu_, 0.0);
    lam_.assign(mc_ + 1, 0.0);
    mult_ = Eigen::VectorXd::Zero(rows_);
    d_ = Eigen::VectorXd::Zero(nu_);
    av_ = Eigen::VectorXd::Zero(mc_);
    // A' = L^-1 G_c' / sqrt(2), column-major nu x mc: the row-major mc x nu A DAQP reads; each
    // row scaled to unit norm (row_scale_, its bounds with it) as DAQP would normalize it.
    A_.resize(nu_, mc_);
    for (int c = 0; c < mc_; ++c) A_.col(c) = q.G.row(up_[c]).transpose();
    L_.triangularView<Eigen::Lower>().solveInPlace(A_);
    A_ *= std::sqrt(0.5);
    row_scale_.resize(mc_);
    for (int c = 0; c < mc_; ++c) {
      const double norm = A_.col(c).norm();
      row_scale_[c] = norm > 0.0 && std::isfinite(norm) ? 1.0 / norm : 1.0;
      A_.col(c) *= row_scale_[c];
    }
    problem_ = MakeDaqpProblem(nu_, mc_, 0, /*H=*/nullptr, /*f=*/nullptr, A_.data(), bu_.data(),
                               bl_.data(), sense_.data());
    {
      std::lock_guard<std::mutex> lock(daqp_setup_mu);
      {  // the claim (see daqp_setup_mu)
        std::vector<char> claim(DaqpSetupBytes(nu_, mc_), 1);
      }
      work_ = static_cast<DAQPWorkspace*>(std::calloc(1, sizeof(DAQPWorkspace)));
      if (!work_) throw std::bad_alloc();
      allocate_daqp_settings(work_);
      if (!work_->settings) {
        std::free(work_);
        work_ = nullptr;
        throw std::bad_alloc();
      }
      work_->settings->iter_limit = s.daqp_iter_limit;
      DAQPSettings saved = *work_->settings;
      c_float setup_time = 0;
      const int flag = setup_daqp_main(&problem_, work_, &setup_time, 0);
      if (flag < 0) {
        std::free(work_);
        work_ = nullptr;
        throw std::runtime_error("DAQP setup failed (exit flag " + std::to_string(flag) + ")");
      }
      *work_->settings = saved;
    }
    // DAQP's M is its normalized copy of A: A itself, as its rows have unit norm. DAQP solves
    // from ours (it reads A, the problem's, in its refinement as well): one copy, not two.
    std::free(work_->M);
    work_->M = A_.data();
    for (int c = 0; c < mc_; ++c) work_->scaling[c] = 1.0;
    primal_tol_ = work_->settings->primal_tol;
  }

  ~DaqpWorkspace() override {
    if (work_) {
      work_->M = nullptr;  // A_'s
      FreeDaqpWorkspace(work_);
    }
  }

  // DAQP's multipliers of the rows G d <= t - T x are those of G u <= w + E x (the same rows,
  // the variable shifted by u*(x)); zero where d = 0 solved it and on the zero rows.
  const Eigen::VectorXd* multipliers() const override { return mult_valid_ ? &mult_ : nullptr; }

  std::size_t bytes() const override {
    const std::size_t n = nu_, m = mc_;
    // DAQP's own arrays without its M (freed: it solves from A_).
    return sizeof(*this) + DaqpSetupBytes(n, m) - 8 * n * m +
           8 * (L_.size() + A_.size() + row_scale_.size() + mult_.size() + d_.size() + av_.size()) +
           8 * (bu_.size() + bl_.size() + x_.size() + lam_.size()) +
           4 * (sense_.size() + up_.size() + lo_.size() + zero_.size()) +
           8 * (u_.size() + rhs_.size() + lin_.size() + scratch_.size());
  }

  bool DualCut(Eigen::Ref<Eigen::VectorXd> a, double* b) const override {
    if (!mult_valid_) return false;
    const CondensedQp& q = *qp_;
    // g = L^-1 G'lam = sqrt(2) A'lam_c, lam_c the signed compact multipliers.
    Eigen::VectorXd g = Eigen::VectorXd::Zero(nu_);
    a.setZero();
    double lt = 0.0;
    for (int c = 0; c < mc_; ++c) {
      const double lu = mult_[up_[c]], ll = lo_[c] >= 0 ? mult_[lo_[c]] : 0.0;
      if (lu == 0.0 && ll == 0.0) continue;
      g += ((lu - ll) / row_scale_[c]) * A_.col(c);  // (G R^-1) row c = A_ row c / scale
      a.noalias() += (lu - ll) * q.T.row(up_[c]).transpose();
      lt += lu * q.t[up_[c]] + (lo_[c] >= 0 ? ll * q.t[lo_[c]] : 0.0);
    }
    *b = lt + 0.25 * 2.0 * g.squaredNorm();
    return std::isfinite(*b) && a.allFinite();
  }

  void ResetWarmStart() override { daqp_deactivate_constraints(work_); }

  QpStatus Solve(const Eigen::Ref<const Eigen::VectorXd>& x, double /*time_limit_s*/) override {
    iterations_ = 0;
    cost_ = std::numeric_limits<double>::infinity();
    mult_valid_ = false;
    if (settings_.force_failure) return QpStatus::kForcedFailure;
    const CondensedQp& q = *qp_;
    lin_.noalias() = -q.K * x;  // u*(x)
    lin_ -= q.k;
    rhs_.noalias() = -q.T * x;  // t - T x: the rows' slack at u*(x)
    rhs_ += q.t;
    const double bound = q.MinimumCost(x);
    // (a crafted map can overflow them; then no row could be certified)
    if (!rhs_.allFinite() || !lin_.allFinite() || !std::isfinite(bound))
      return QpStatus::kNonFinite;
    mult_.setZero();
    if (rows_ == 0 || rhs_.minCoeff() >= 0.0) {  // u*(x) is feasible: d = 0
      daqp_deactivate_constraints(work_);
      const QpStatus st = Accept(lin_.data(), rows_ ? -rhs_.minCoeff() : 0.0, bound);
      mult_valid_ = st == QpStatus::kSolved;
      return st;
    }
    double violation = -std::numeric_limits<double>::infinity();
    for (int i : zero_) {  // 0 <= t_i - T_i x: x's own
      if (rhs_[i] < -primal_tol_) return QpStatus::kInfeasible;
      violation = std::max(violation, -rhs_[i]);
    }
    for (int c = 0; c < mc_; ++c) {  // (rows scaled by row_scale_)
      bu_[c] = row_scale_[c] * rhs_[up_[c]];
      bl_[c] = lo_[c] >= 0 ? -row_scale_[c] * rhs_[lo_[c]] : -DAQP_INF;
    }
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
        const Eigen::Map<const Eigen::VectorXd> v(x_.data(), nu_);
        av_.noalias() = A_.transpose() * v;
        for (int c = 0; c < mc_; ++c) {  // in the original rows' units
          violation = std::max(violation, (av_[c] - bu_[c]) / row_scale_[c]);
          if (lo_[c] >= 0) violation = std::max(violation, (bl_[c] - av_[c]) / row_scale_[c]);
        }
        // d = R^-1 v, R = sqrt(2) L'
        d_ = v * std::sqrt(0.5);
        L_.triangularView<Eigen::Lower>().transpose().solveInPlace(d_);
        lin_ += d_;  // u = u*(x) + d
        for (int c = 0; c < mc_; ++c) {
          if (lam_[c] > 0.0)
            mult_[up_[c]] = row_scale_[c] * lam_[c];
          else if (lam_[c] < 0.0 && lo_[c] >= 0)
            mult_[lo_[c]] = -row_scale_[c] * lam_[c];
        }
        const QpStatus st = Accept(lin_.data(), violation, bound + 0.5 * v.squaredNorm());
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
  int nu_ = 0, rows_ = 0, mc_ = 0;
  Eigen::MatrixXd L_;                // H = L L'
  Eigen::MatrixXd A_;                // nu x mc: the LDP rows (unit norm), DAQP's M
  Eigen::VectorXd row_scale_;        // A_'s row c = row_scale_[c] (G R^-1) row c
  std::vector<int> up_, lo_, zero_;  // compact row -> original rows; the zero rows
  std::vector<c_float> bu_, bl_, x_, lam_;
  std::vector<int> sense_;
  Eigen::VectorXd mult_, d_, av_;
  double primal_tol_ = 1e-6;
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
