// The PWA system (1) of a map, for simulation: x+ = A_i x + B_i u + c_i when (x, u) in D_i.
#pragma once

#include <Eigen/Dense>
#include <memory>
#include <stdexcept>

#include "modemap/map_file.hpp"

namespace modemap {

/// Evaluates the PWA dynamics stored in a map. Thread-compatible (const methods are safe to call
/// concurrently).
class PwaModel {
 public:
  /// Default domain tolerance, as the Python PwaSystem.step (1e-7).
  static constexpr double kDefaultDomainTol = 1e-7;

  /// Keeps a shared reference to `map`. @throws std::invalid_argument if map is null.
  explicit PwaModel(std::shared_ptr<const ModeSequenceMap> map);

  int n() const { return map_->n; }
  int m() const { return map_->m; }
  int n_modes() const { return map_->n_modes(); }
  const ModeSequenceMap& map() const { return *map_; }

  /// 0-based index of the first mode whose domain contains (x, u) within `tol`, or -1 if none.
  /// Precondition: x.size() == n(), u.size() == m().
  int ActiveMode(const Eigen::Ref<const Eigen::VectorXd>& x,
                 const Eigen::Ref<const Eigen::VectorXd>& u, double tol = kDefaultDomainTol) const;

  /// x+ = A_i x + B_i u + c_i of a given mode (no domain check).
  /// @throws std::out_of_range if mode is not in [0, n_modes()).
  Eigen::VectorXd StepMode(int mode, const Eigen::Ref<const Eigen::VectorXd>& x,
                           const Eigen::Ref<const Eigen::VectorXd>& u) const;

  /// One step of (1) in the first active mode; writes that mode to *mode if not null.
  /// @throws std::domain_error if (x, u) is outside every domain (message names x and u),
  ///         std::invalid_argument on wrong dimensions or non-finite input.
  Eigen::VectorXd Step(const Eigen::Ref<const Eigen::VectorXd>& x,
                       const Eigen::Ref<const Eigen::VectorXd>& u, int* mode = nullptr,
                       double tol = kDefaultDomainTol) const;

 private:
  std::shared_ptr<const ModeSequenceMap> map_;
};

}  // namespace modemap
