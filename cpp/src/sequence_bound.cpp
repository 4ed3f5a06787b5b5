#include "modemap/sequence_bound.hpp"

namespace modemap {

void BuildSequenceBound(const std::shared_ptr<const CondensedQp>& qp_ptr,
                        const std::vector<const Eigen::MatrixXd*>& vertices,
                        const QpSettings& settings, SequenceBound* bound,
                        std::vector<Eigen::VectorXd>* vertex_costs) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const std::unique_ptr<QpWorkspace> ws = MakeQpWorkspace(QpBackend::kDaqp, qp_ptr, settings);
  const CondensedQp& qp = ws->qp();
  const Eigen::Index n = qp.F.cols();
  const Eigen::LLT<Eigen::MatrixXd> llt(qp.H);  // positive definite: Condense checked
  const bool costs = vertex_costs != nullptr;
  if (costs) vertex_costs->assign(vertices.size(), Eigen::VectorXd());
  std::vector<double> cuts;  // rows (a', b), n + 1 each
  Eigen::VectorXd a(n);
  double b = 0.0;
  for (std::size_t r = 0; r < vertices.size(); ++r) {
    const Eigen::MatrixXd& V = *vertices[r];
    if (costs) (*vertex_costs)[r].resize(V.rows());
    const Eigen::VectorXd mean = V.colwise().mean().transpose();
    // Nearest-neighbour chain through the vertices.
    std::vector<char> done(V.rows(), 0);
    Eigen::Index j = 0;
    for (Eigen::Index count = 0; count < V.rows(); ++count) {
      done[j] = 1;
      const Eigen::VectorXd v = V.row(j).transpose();
      if (costs) (*vertex_costs)[r][j] = ws->Solve(v) == QpStatus::kSolved ? ws->cost() : kInf;
      // The dual cut of the multipliers at this vertex's anchor (none where u* is feasible
      // there: the cut would be 0, below J_z itself).
      const Eigen::VectorXd anchor = v + kDualCutAnchor * (mean - v);
      const Eigen::VectorXd* lam =
          ws->Solve(anchor) == QpStatus::kSolved ? ws->multipliers() : nullptr;
      if (lam && lam->maxCoeff() > 0.0 && DualCut(qp, llt, *lam, a, &b)) {
        cuts.insert(cuts.end(), a.data(), a.data() + n);
        cuts.push_back(b);
      }
      Eigen::Index next = -1;
      double best = kInf;
      for (Eigen::Index i = 0; i < V.rows(); ++i) {
        if (done[i]) continue;
        const double d = (V.row(i) - V.row(j)).squaredNorm();
        if (d < best) best = d, next = i;
      }
      if (next < 0) break;
      j = next;
    }
  }
  const Eigen::Map<const SequenceBound::RowMatrix> rows(
      cuts.data(), static_cast<Eigen::Index>(cuts.size()) / (n + 1), n + 1);
  bound->SetCuts(rows.leftCols(n), rows.col(n));
}

}  // namespace modemap
