#include "modemap/pwa_model.hpp"

#include <cmath>
#include <sstream>

namespace modemap {
namespace {

std::string Format(const Eigen::Ref<const Eigen::VectorXd>& v) {
  std::ostringstream os;
  os.precision(6);
  os << "[";
  for (Eigen::Index i = 0; i < v.size(); ++i) os << (i ? ", " : "") << v[i];
  os << "]";
  return os.str();
}

}  // namespace

PwaModel::PwaModel(std::shared_ptr<const ModeSequenceMap> map) : map_(std::move(map)) {
  if (!map_) throw std::invalid_argument("PwaModel: map is null");
}

int PwaModel::ActiveMode(const Eigen::Ref<const Eigen::VectorXd>& x,
                         const Eigen::Ref<const Eigen::VectorXd>& u, double tol) const {
  const int n = map_->n;
  for (int i = 0; i < map_->n_modes(); ++i) {
    const Polytope& D = map_->modes[i].domain;
    bool inside = true;
    for (Eigen::Index r = 0; r < D.A.rows() && inside; ++r) {
      double v = D.A.row(r).head(n).dot(x) + D.A.row(r).tail(map_->m).dot(u);
      inside = v <= D.b[r] + tol;
    }
    if (inside) return i;
  }
  return -1;
}

Eigen::VectorXd PwaModel::StepMode(int mode, const Eigen::Ref<const Eigen::VectorXd>& x,
                                   const Eigen::Ref<const Eigen::VectorXd>& u) const {
  if (mode < 0 || mode >= map_->n_modes()) {
    throw std::out_of_range("PwaModel::StepMode: mode " + std::to_string(mode) + " not in [0, " +
                            std::to_string(map_->n_modes()) + ")");
  }
  const Mode& md = map_->modes[mode];
  return md.A * x + md.B * u + md.c;
}

Eigen::VectorXd PwaModel::Step(const Eigen::Ref<const Eigen::VectorXd>& x,
                               const Eigen::Ref<const Eigen::VectorXd>& u, int* mode,
                               double tol) const {
  if (x.size() != map_->n || u.size() != map_->m) {
    throw std::invalid_argument("PwaModel::Step: x has size " + std::to_string(x.size()) +
                                " and u " + std::to_string(u.size()) + ", expected " +
                                std::to_string(map_->n) + " and " + std::to_string(map_->m));
  }
  if (!x.allFinite() || !u.allFinite()) {
    throw std::invalid_argument("PwaModel::Step: non-finite x " + Format(x) + " or u " + Format(u));
  }
  int i = ActiveMode(x, u, tol);
  if (i < 0) {
    throw std::domain_error("(x, u) = (" + Format(x) + ", " + Format(u) +
                            ") is outside every domain of the system");
  }
  if (mode) *mode = i;
  return StepMode(i, x, u);
}

}  // namespace modemap
