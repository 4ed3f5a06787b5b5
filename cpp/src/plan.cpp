#include "modemap/plan.hpp"

#include <algorithm>

#include "hot_path.hpp"

namespace modemap {

const char* FallbackName(Fallback fallback) {
  switch (fallback) {
    case Fallback::kNone:
      return "none";
    case Fallback::kShiftedPlan:
      return "shifted_plan";
    case Fallback::kLqr:
      return "lqr";
    case Fallback::kSafeDefault:
      return "safe_default";
  }
  return "unknown";
}

MODEMAP_HOT void ShiftSequence(const int* z, int N, int k, int* out) {
  // Ascending: out[t] reads z[t + k] with t + k >= t, so out may alias z.
  for (int t = 0; t < N; ++t) out[t] = t + k < N ? z[t + k] : 0;
}

Plan::Plan(int N, int m)
    : z_(N, 0), u_(Eigen::VectorXd::Zero(static_cast<Eigen::Index>(N) * m)), m_(m) {}

MODEMAP_HOT void Plan::Adopt(const std::vector<int>& z, const Eigen::VectorXd& u) {
  std::copy(z.begin(), z.end(), z_.begin());
  u_ = u;  // same size: no allocation
  remaining_ = static_cast<int>(z_.size()) - 1;
  valid_ = true;
}

void Plan::Advance() {
  ShiftSequence(z_.data(), static_cast<int>(z_.size()), 1, z_.data());
  const Eigen::Index nu = u_.size();
  for (Eigen::Index i = 0; i + m_ < nu; ++i) u_[i] = u_[i + m_];
  u_.tail(m_).setZero();
  --remaining_;
}

void Plan::Clear() {
  valid_ = false;
  remaining_ = 0;
}

MODEMAP_HOT void Plan::Predict(const ModeSequenceMap& map, const Eigen::VectorXd& x,
                               Eigen::VectorXd* out) const {
  const Mode& md = map.modes[z_[0]];
  out->noalias() = md.A * x;
  out->noalias() += md.B * u_.head(m_);
  *out += md.c;
  if (!out->allFinite()) *out = x;
}

Fallback ApplyFallback(Plan* plan, const ModeSequenceMap& map, const Eigen::VectorXd* x,
                       double terminal_tol, const Eigen::VectorXd& safe_input, Eigen::VectorXd* u,
                       std::vector<int>* sequence) {
  if (plan->valid() && plan->remaining() > 0) {
    plan->Advance();
    *u = plan->u().head(u->size());
    sequence->assign(plan->z().begin(), plan->z().end());
    return Fallback::kShiftedPlan;
  }
  plan->Clear();
  if (x && map.terminal_set.Contains(*x, terminal_tol)) {
    u->noalias() = map.K * *x;
    if (u->allFinite()) return Fallback::kLqr;
  }
  *u = safe_input;
  return Fallback::kSafeDefault;
}

}  // namespace modemap
