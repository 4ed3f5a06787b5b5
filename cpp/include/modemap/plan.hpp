// The applied plan of Algorithm 1 and the fallbacks of reliability.md item 5.
//
// A step applies u_0 of the cheapest solved QP and keeps its whole input sequence: the next
// step solves the QP of the shifted sequence (z_1, ..., z_{N-1}, mode 1) first, and when no QP
// of a step is solved the plan's next input is applied (Advance()), N - 1 times at most; then
// the terminal LQR law u = K x in X_g, then the safe default input.
#pragma once

#include <Eigen/Dense>
#include <vector>

#include "modemap/map_file.hpp"

namespace modemap {

/// Which fallback produced the applied input (reliability.md item 5).
enum class Fallback { kNone = 0, kShiftedPlan, kLqr, kSafeDefault };
/// nullptr-free names: "none", "shifted_plan", "lqr", "safe_default".
const char* FallbackName(Fallback fallback);

/// shift^k(z) = (z_k, ..., z_{N-1}, 0, ..., 0): the sequence k steps later, mode 1 (index 0)
/// appended (Algorithm 1's shifted sequence for k = 1). `out` (N entries) may be `z` itself.
void ShiftSequence(const int* z, int N, int k, int* out);

/// The last applied QP's sequence and inputs. Storage is sized at construction: no method
/// allocates.
class Plan {
 public:
  Plan() = default;
  /// A plan of horizon N and input size m (no plan yet).
  Plan(int N, int m);

  /// True when a plan exists (a QP was applied and not forgotten).
  bool valid() const { return valid_; }
  /// Inputs left to fall back on (Advance() calls allowed).
  int remaining() const { return remaining_; }
  const std::vector<int>& z() const { return z_; }
  /// The inputs u_0, ..., u_{N-1} (N m entries); u_0 is the one applied last.
  const Eigen::VectorXd& u() const { return u_; }

  /// The plan of an applied QP: sequence z (N entries) and inputs u (N m entries).
  void Adopt(const std::vector<int>& z, const Eigen::VectorXd& u);
  /// shift(z) into `out` (N entries): the sequence the next step solves first.
  /// Precondition: valid().
  void Shifted(int* out) const { ShiftSequence(z_.data(), static_cast<int>(z_.size()), 1, out); }
  /// The shifted-plan fallback: the sequence and the inputs move one step (the new u_0 is the
  /// next input, the last input becomes 0). Precondition: valid() and remaining() > 0.
  void Advance();
  /// Forgets the plan.
  void Clear();
  /// The state the plan predicts one step after x: A x + B u_0 + c of mode z_0 (the nominal
  /// model); x itself when that is not finite. Precondition: valid(); out has n entries.
  void Predict(const ModeSequenceMap& map, const Eigen::VectorXd& x, Eigen::VectorXd* out) const;

 private:
  std::vector<int> z_;
  Eigen::VectorXd u_;
  int m_ = 0;
  int remaining_ = 0;
  bool valid_ = false;
};

/// The fallbacks, in order, when no QP of a step was solved: the shifted previous plan (its next
/// input; the sequence into `sequence`), the terminal LQR law u = K x if x is in X_g (within
/// terminal_tol; `x` == nullptr: a refused state, never), the safe default input. Writes u
/// (size m, reserved: no allocation) and returns which one applied; forgets a used-up plan.
Fallback ApplyFallback(Plan* plan, const ModeSequenceMap& map, const Eigen::VectorXd* x,
                       double terminal_tol, const Eigen::VectorXd& safe_input, Eigen::VectorXd* u,
                       std::vector<int>* sequence);

}  // namespace modemap
