#include "modemap/sequence_bound.hpp"

#include <algorithm>
#include <numeric>

namespace modemap {

std::vector<Eigen::Index> CutVertices(Eigen::Index count) {
  std::vector<Eigen::Index> out;
  const Eigen::Index k = std::min<Eigen::Index>(count, kMaxDualCutsPerRegion);
  out.reserve(k);
  for (Eigen::Index i = 0; i < k; ++i) out.push_back(i * count / k);
  return out;
}

std::vector<Eigen::Index> PrincipalAxisOrder(const Eigen::MatrixXd& V) {
  std::vector<Eigen::Index> order(V.rows());
  std::iota(order.begin(), order.end(), Eigen::Index{0});
  if (V.rows() < 3 || V.cols() == 0) return order;
  const Eigen::RowVectorXd mean = V.colwise().mean();
  Eigen::MatrixXd C = Eigen::MatrixXd::Zero(V.cols(), V.cols());
  for (Eigen::Index i = 0; i < V.rows(); ++i) {
    const Eigen::RowVectorXd d = V.row(i) - mean;
    C.noalias() += d.transpose() * d;
  }
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(C);
  Eigen::VectorXd axis = eig.info() == Eigen::Success
                             ? Eigen::VectorXd(eig.eigenvectors().col(V.cols() - 1))
                             : Eigen::VectorXd::Ones(V.cols());
  if (!axis.allFinite()) axis = Eigen::VectorXd::Ones(V.cols());
  const Eigen::VectorXd key = V * axis;
  std::stable_sort(order.begin(), order.end(),
                   [&](Eigen::Index a, Eigen::Index b) { return key[a] < key[b]; });
  return order;
}

void BuildSequenceBound(QpWorkspace* ws, const std::vector<const Eigen::MatrixXd*>& vertices,
                        SequenceBound* bound, std::vector<Eigen::VectorXd>* vertex_costs,
                        SequenceBoundWork* work) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const Eigen::Index n = ws->qp().F.cols();
  const bool costs = vertex_costs != nullptr;
  if (costs) vertex_costs->assign(vertices.size(), Eigen::VectorXd());
  std::vector<double> cuts;  // rows (a', b), n + 1 each
  Eigen::VectorXd a(n);
  double b = 0.0;
  SequenceBoundWork done;
  for (std::size_t r = 0; r < vertices.size(); ++r) {
    const Eigen::MatrixXd& V = *vertices[r];
    if (costs) (*vertex_costs)[r].resize(V.rows());
    const Eigen::VectorXd mean = V.colwise().mean().transpose();
    std::vector<char> cut(V.rows(), 0);
    for (Eigen::Index j : CutVertices(V.rows())) cut[j] = 1;
    for (Eigen::Index j : PrincipalAxisOrder(V)) {
      if (!costs && !cut[j]) continue;
      const Eigen::VectorXd v = V.row(j).transpose();
      if (costs) {
        (*vertex_costs)[r][j] = ws->Solve(v) == QpStatus::kSolved ? ws->cost() : kInf;
        ++done.qp_solves;
      }
      if (!cut[j]) continue;
      // The dual cut of the multipliers at this vertex's anchor (none where u* is feasible
      // there: the cut would be 0, below J_z itself).
      const Eigen::VectorXd anchor = v + kDualCutAnchor * (mean - v);
      ++done.qp_solves;
      if (ws->Solve(anchor) != QpStatus::kSolved) continue;
      const Eigen::VectorXd* lam = ws->multipliers();
      if (lam && lam->maxCoeff() > 0.0 && ws->DualCut(a, &b)) {
        cuts.insert(cuts.end(), a.data(), a.data() + n);
        cuts.push_back(b);
        ++done.cuts;
      }
    }
  }
  ws->ResetWarmStart();
  const Eigen::Map<const SequenceBound::RowMatrix> rows(
      cuts.data(), static_cast<Eigen::Index>(cuts.size()) / (n + 1), n + 1);
  bound->SetCuts(rows.leftCols(n), rows.col(n));
  if (work) {
    work->qp_solves += done.qp_solves;
    work->cuts += done.cuts;
  }
}

void BuildSequenceBound(const std::shared_ptr<const CondensedQp>& qp_ptr,
                        const std::vector<const Eigen::MatrixXd*>& vertices,
                        const QpSettings& settings, SequenceBound* bound,
                        std::vector<Eigen::VectorXd>* vertex_costs, SequenceBoundWork* work) {
  const std::unique_ptr<QpWorkspace> ws = MakeQpWorkspace(QpBackend::kDaqp, qp_ptr, settings);
  BuildSequenceBound(ws.get(), vertices, bound, vertex_costs, work);
}

}  // namespace modemap
