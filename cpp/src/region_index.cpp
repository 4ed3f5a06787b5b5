#include "modemap/region_index.hpp"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <memory>
#include <random>

#include "hot_path.hpp"
#include "modemap/condensing.hpp"
#include "modemap/qp_solver.hpp"

namespace modemap {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// True when {x | A x <= b + tol, sign * x_j >= sign * bound} is empty, i.e. the region relaxed
// by tol lies on the box's side of x_j = bound: the QP min |x|^2 over that set is proved
// infeasible by DAQP (a false "feasible" only costs the prefilter of this region).
bool BoxSideHolds(const Polytope& region, double tol, int j, double bound, double sign) {
  const int n = region.dim(), rows = region.rows();
  auto qp = std::make_shared<CondensedQp>();
  qp->H = Eigen::MatrixXd::Identity(n, n);
  qp->F = Eigen::MatrixXd::Zero(n, n);
  qp->f = Eigen::VectorXd::Zero(n);
  qp->Y = Eigen::MatrixXd::Zero(n, n);
  qp->y = Eigen::VectorXd::Zero(n);
  qp->G.resize(rows + 1, n);
  qp->G.topRows(rows) = region.A;
  qp->G.row(rows).setZero();
  qp->G(rows, j) = -sign;
  qp->w.resize(rows + 1);
  qp->w.head(rows) = region.b.array() + tol;
  qp->w[rows] = -sign * bound;
  qp->E = Eigen::MatrixXd::Zero(rows + 1, n);
  try {
    AddUnconstrainedMinimum(qp.get());
    auto ws = MakeQpWorkspace(QpBackend::kDaqp, qp);
    return ws->Solve(Eigen::VectorXd::Zero(n)) == QpStatus::kInfeasible;
  } catch (const std::exception&) {
    return false;
  }
}

}  // namespace

RegionIndex::RegionIndex(const ModeSequenceMap& map, double tol, bool prefilter)
    : map_(map), n_(map.n), tol_(tol), prefilter_(prefilter) {
  const int nseq = static_cast<int>(map.sequences.size());
  int total_rows = 0;
  region_start_.reserve(nseq + 1);
  for (const auto& s : map.sequences) {
    region_start_.push_back(total_rows);
    total_rows += s.region.rows();
  }
  region_start_.push_back(total_rows);
  rows_A_.resize(total_rows, n_);
  rows_b_.resize(total_rows);
  box_lo_.resize(nseq, n_);
  box_hi_.resize(nseq, n_);
  vertex_form_.assign(nseq, 0);
  axes_ = RowMatrix::Zero(static_cast<Eigen::Index>(nseq) * n_, n_);
  axes_lo_ = RowMatrix::Constant(nseq, n_, -kInf);
  axes_hi_ = RowMatrix::Constant(nseq, n_, kInf);
  for (int k = 0; k < nseq; ++k) {
    const StoredSequence& sq = map.sequences[k];
    if (sq.vertex_form())
      BuildVertexForm(k, sq);
    else
      BuildHalfspaceForm(k, sq);
  }
  BuildSeparators();
}

void RegionIndex::BuildVertexForm(int k, const StoredSequence& sq) {
  // conv(vertices) lies in the vertex box exactly; its tol-neighbourhood (Euclidean) in the box
  // relaxed by tol. No certificate needed.
  vertex_form_[k] = 1;
  ++n_vertex_form_;
  max_vertices_ = std::max(max_vertices_, static_cast<int>(sq.vertices.rows()));
  for (int i = 0; i < n_; ++i) {
    box_lo_(k, i) = sq.vertices.col(i).minCoeff() - tol_;
    box_hi_(k, i) = sq.vertices.col(i).maxCoeff() + tol_;
  }
  const Eigen::MatrixXd centered = sq.vertices.rowwise() - sq.vertices.colwise().mean();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(centered.transpose() * centered);
  if (es.info() == Eigen::Success) {
    const Eigen::MatrixXd U = es.eigenvectors().transpose();   // rows: unit axes
    const Eigen::MatrixXd proj = sq.vertices * U.transpose();  // count x n
    axes_.middleRows(static_cast<Eigen::Index>(k) * n_, n_) = U;
    axes_lo_.row(k) = proj.colwise().minCoeff().array() - tol_;
    axes_hi_.row(k) = proj.colwise().maxCoeff().array() + tol_;
  }
}

void RegionIndex::BuildHalfspaceForm(int k, const StoredSequence& sq) {
  rows_A_.middleRows(region_start_[k], sq.region.rows()) = sq.region.A;
  rows_b_.segment(region_start_[k], sq.region.rows()) = sq.region.b;
  for (int i = 0; i < n_; ++i) {
    const double lo = sq.vertices.rows() ? sq.vertices.col(i).minCoeff() : -kInf;
    const double hi = sq.vertices.rows() ? sq.vertices.col(i).maxCoeff() : kInf;
    const double margin =
        kBoxMargin * (hi - lo) + kBoxMarginAbs * (1.0 + std::max(std::abs(lo), std::abs(hi)));
    box_lo_(k, i) = lo - margin;
    box_hi_(k, i) = hi + margin;
  }
  // The map format says a region is conv(vertices); trust the box only where it is proved to
  // contain the relaxed region (else this region is always tested row by row).
  bool holds = prefilter_;
  for (int i = 0; i < n_ && holds; ++i) {
    holds = BoxSideHolds(sq.region, tol_, i, box_hi_(k, i), 1.0) &&
            BoxSideHolds(sq.region, tol_, i, box_lo_(k, i), -1.0);
  }
  if (!holds) {
    box_lo_.row(k).setConstant(-kInf);
    box_hi_.row(k).setConstant(kInf);
    ++unboxed_;
  }
}

// For each vertex-form region, the pool points (every stored vertex of the other vertex-form
// regions and their means; at most kSeparatorPool, evenly strided) in its box and outside its
// hull are separated one by one: a membership query at the next unseparated one (in a seeded
// shuffled order) gives a halfspace, which also separates others; up to kLoadSeparators per
// region, 2 kLoadSeparators queries.
void RegionIndex::BuildSeparators() {
  const int nseq = size();
  sep_start_.assign(nseq + 1, 0);
  if (!prefilter_ || n_vertex_form_ == 0) return;
  std::size_t total = 0;
  for (int k = 0; k < nseq; ++k)
    if (vertex_form_[k]) total += map_.sequences[k].vertices.rows() + 1;
  const std::size_t stride = (total + kSeparatorPool - 1) / kSeparatorPool;
  RowMatrix pool(static_cast<Eigen::Index>(std::min<std::size_t>(total, kSeparatorPool)), n_);
  std::vector<int> pool_owner;
  pool_owner.reserve(pool.rows());
  std::size_t at = 0;
  auto take = [&](const Eigen::Ref<const Eigen::RowVectorXd>& v, int k) {
    if (at++ % stride != 0 || static_cast<Eigen::Index>(pool_owner.size()) >= pool.rows()) return;
    pool.row(static_cast<Eigen::Index>(pool_owner.size())) = v;
    pool_owner.push_back(k);
  };
  for (int k = 0; k < nseq; ++k) {
    if (!vertex_form_[k]) continue;
    const Eigen::MatrixXd& V = map_.sequences[k].vertices;
    for (Eigen::Index j = 0; j < V.rows(); ++j) take(V.row(j), k);
    take(V.colwise().mean(), k);
  }
  HullWorkspace hull(n_, max_vertices_);
  std::vector<double> d_rows, h_rows;
  std::vector<int> alive;
  Eigen::VectorXd p(n_), d(n_);
  for (int k = 0; k < nseq; ++k) {
    sep_start_[k] = static_cast<int>(h_rows.size());
    if (!vertex_form_[k]) continue;
    const Eigen::MatrixXd& V = map_.sequences[k].vertices;
    alive.clear();
    for (int i = 0; i < static_cast<int>(pool_owner.size()); ++i) {
      if (pool_owner[i] == k) continue;
      bool in_box = true;
      for (int c = 0; c < n_ && in_box; ++c)
        in_box = pool(i, c) >= box_lo_(k, c) && pool(i, c) <= box_hi_(k, c);
      if (in_box) alive.push_back(i);
    }
    std::mt19937 rng(static_cast<std::uint32_t>(k) + 1u);
    std::shuffle(alive.begin(), alive.end(), rng);
    int found = 0, queries = 0;
    for (std::size_t next = 0;
         next < alive.size() && found < kLoadSeparators && queries < 2 * kLoadSeparators;) {
      const int i = alive[next++];
      if (i < 0) continue;  // separated already
      p = pool.row(i).transpose();
      ++queries;
      if (NearestInHull(V, p, tol_, /*nearest=*/true, hull).inside) continue;
      const double norm = hull.y.norm();
      if (!(norm > 0.0) || !std::isfinite(norm)) continue;
      d = hull.y / norm;
      const double h = (V * d).minCoeff();
      if (!std::isfinite(h)) continue;
      for (int c = 0; c < n_; ++c) d_rows.push_back(d[c]);
      h_rows.push_back(h);
      ++found;
      for (std::size_t j = next; j < alive.size(); ++j)
        if (alive[j] >= 0 && pool.row(alive[j]).dot(d) < h - tol_) alive[j] = -1;
    }
  }
  sep_start_[nseq] = static_cast<int>(h_rows.size());
  load_sep_d_ =
      Eigen::Map<const RowMatrix>(d_rows.data(), static_cast<Eigen::Index>(h_rows.size()), n_);
  load_sep_h_ = std::move(h_rows);
}

RegionCache::RegionCache(const RegionIndex& index, bool record_weights)
    : index_(index), record_weights_(record_weights) {
  const int nseq = index.size(), n = index.dim();
  int max_vertices = index.max_vertices();
  if (record_weights)  // (the halfspace regions' vertices too: their weights are recorded)
    for (int k = 0; k < nseq; ++k)
      max_vertices = std::max(max_vertices, static_cast<int>(index.vertices(k).rows()));
  hull_ws_.Reserve(n, max_vertices);
  sep_d_ = RegionIndex::RowMatrix::Zero(nseq, n);
  sep_h_.assign(nseq, -std::numeric_limits<double>::infinity());
  corral_V_.assign(nseq, Eigen::MatrixXd());
  corral_count_.assign(nseq, 0);
  for (int k = 0; k < nseq; ++k)
    if (index.vertex_form(k)) corral_V_[k].setZero(n + 1, n);
  if (record_weights) {
    weight_idx_.assign(static_cast<std::size_t>(nseq) * (n + 1), 0);
    weight_w_.assign(static_cast<std::size_t>(nseq) * (n + 1), 0.0);
    weights_count_.assign(nseq, 0);
  }
}

// Keeps the corral of the hull query that just found x inside region k (hull_ws_).
MODEMAP_HOT void RegionCache::RecordWeights(int k) {
  const std::vector<int>& S = hull_ws_.corral();
  const int n = index_.dim();
  const int count = static_cast<int>(std::min<std::size_t>(S.size(), n + 1));
  int* idx = weight_idx_.data() + Offset(k);
  double* w = weight_w_.data() + Offset(k);
  for (int i = 0; i < count; ++i) {
    idx[i] = S[i];
    w[i] = hull_ws_.weight(i);
  }
  weights_count_[k] = count;
}

MODEMAP_HOT bool RegionCache::Contains(int k, const Eigen::VectorXd& x, HullCounters* counters) {
  const double tol = index_.tol();
  const Eigen::MatrixXd& V = index_.vertices(k);
  if (!index_.vertex_form(k)) {
    if (!index_.RowsHold(k, x)) return false;
    if (record_weights_) {
      weights_count_[k] = 0;
      if (V.rows() > 0 && NearestInHull(V, x, tol, /*nearest=*/false, hull_ws_).inside)
        RecordWeights(k);
    }
    return true;
  }
  if (!record_weights_ && corral_count_[k] > 0 &&
      NearestInHull(corral_V_[k].topRows(corral_count_[k]), x, tol, /*nearest=*/false, hull_ws_)
          .inside) {
    ++counters->corral_hits;
    return true;
  }
  ++counters->queries;
  const int n = index_.dim();
  if (NearestInHull(V, x, tol, /*nearest=*/false, hull_ws_).inside) {
    if (record_weights_) RecordWeights(k);
    const std::vector<int>& S = hull_ws_.corral();
    const int c = static_cast<int>(std::min<std::size_t>(S.size(), n + 1));
    for (int i = 0; i < c; ++i) corral_V_[k].row(i) = V.row(S[i]);
    corral_count_[k] = c;
    return true;
  }
  const double norm = hull_ws_.y.norm();
  if (norm > 0.0 && std::isfinite(norm)) {
    double* dk = sep_d_.data() + static_cast<std::size_t>(k) * n;
    for (int i = 0; i < n; ++i) dk[i] = hull_ws_.y[i] / norm;
    double h = std::numeric_limits<double>::infinity();
    for (Eigen::Index j = 0; j < V.rows(); ++j) {
      double v = 0.0;
      for (int i = 0; i < n; ++i) v += dk[i] * V(j, i);
      h = std::min(h, v);
    }
    sep_h_[k] = h;
  }
  return false;
}

}  // namespace modemap
