// Exact hybrid MPC (2) at one state: see exact_miqp.hpp and python/modemap/condensed_miqp.py.
#include "modemap/exact_miqp.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <utility>

#include "daqp_problem.hpp"
#include "reachable_boxes.hpp"

namespace modemap {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Clock = std::chrono::steady_clock;
using namespace reachable_boxes;  // Boxes, BoxMax, Reach, GlobalBoxes, kBoxTol

constexpr int kSenseIneq = 0;
constexpr int kSenseEq = 5;
constexpr int kSenseBinary = 16;
constexpr int kLocalSearchRounds = 3;  // rounds of one-step mode changes on the incumbent
const double kInf = std::numeric_limits<double>::infinity();

struct Instance {
  int nb = 0, nv = 0, rows = 0, n_sum = 0;
  std::vector<std::vector<int>> possible;  // [t]
  std::vector<std::vector<int>> bin_of;    // [t][i]: index of delta_{t,i} or -1
  RowMatrix A;
  std::vector<double> bu, bl;  // simple bounds (nv), then rows
  std::vector<int> sense;
  MatrixXd H;
  VectorXd f;
  double cnst = 0, shift = 0;
};

struct Block {
  MatrixXd Gz;
  VectorXd rhs;
  bool eq = false;
  std::vector<std::pair<int, VectorXd>> bins;  // delta index, coefficient per row
};

// Rows on u_t alone that the simple bounds ulo <= u_t <= uhi imply (the simple bounds are
// constraints of the model, so dropping them is exact).
std::vector<char> Needed(const MatrixXd& A, const VectorXd& b, int n, const VectorXd& ulo,
                         const VectorXd& uhi) {
  std::vector<char> keep(A.rows(), 1);
  const int m = static_cast<int>(A.cols()) - n;
  for (int k = 0; k < A.rows(); ++k) {
    if (A.row(k).head(n).cwiseAbs().maxCoeff() != 0) continue;
    double mx = 0;
    for (int j = 0; j < m; ++j) mx += std::max(A(k, n + j) * ulo(j), A(k, n + j) * uhi(j));
    if (mx <= b(k) + kBoxTol) keep[k] = 0;
  }
  return keep;
}

void AddBlock(const RowBlock& rb, const VectorXd& x0, const std::vector<char>* keep,
              std::vector<std::pair<int, VectorXd>> bins, bool eq, bool negate,
              std::vector<Block>* out) {
  VectorXd rhs = rb.g0 - rb.Gx * x0;
  MatrixXd Gz = rb.Gz;
  if (negate) {
    Gz = -Gz;
    rhs = -rhs;
  }
  if (keep) {
    std::vector<int> idx;
    for (int k = 0; k < static_cast<int>(keep->size()); ++k)
      if ((*keep)[k]) idx.push_back(k);
    MatrixXd G2(idx.size(), Gz.cols());
    VectorXd r2(idx.size());
    for (size_t a = 0; a < idx.size(); ++a) {
      G2.row(a) = Gz.row(idx[a]);
      r2(a) = rhs(idx[a]);
    }
    for (auto& bc : bins) {
      VectorXd c2(idx.size());
      for (size_t a = 0; a < idx.size(); ++a) c2(a) = bc.second(idx[a]);
      bc.second = c2;
    }
    Gz = std::move(G2);
    rhs = std::move(r2);
  }
  if (Gz.rows() == 0) return;
  out->push_back(Block{std::move(Gz), std::move(rhs), eq, std::move(bins)});
}

// Drops inequality rows that cannot matter: rows with no coefficient (0 <= b with b >= 0) and
// all but the tightest of rows with the same coefficients (the multiple big-M blocks of modes
// with equal dynamics repeat rows). Exact: the feasible set is unchanged.
void CompactRows(Instance* I) {
  const int nv = I->nv;
  std::vector<char> keep(I->rows, 1);
  std::unordered_map<std::uint64_t, std::vector<int>> seen;
  for (int a = 0; a < I->rows; ++a) {
    if (I->sense[nv + a] != kSenseIneq) continue;
    const auto row = I->A.row(a);
    if (row.cwiseAbs().maxCoeff() == 0.0) {
      if (I->bu[nv + a] >= 0.0) keep[a] = 0;
      continue;
    }
    std::uint64_t h = 1469598103934665603ull;
    for (int j = 0; j < nv; ++j) {
      std::uint64_t bits;
      const double v = row(j) + 0.0;  // -0.0 hashes as 0.0
      std::memcpy(&bits, &v, sizeof bits);
      h = (h ^ bits) * 1099511628211ull;
    }
    std::vector<int>& same = seen[h];
    bool dup = false;
    for (int b : same)
      if (I->A.row(b) == row) {  // identical coefficients: keep the tighter right-hand side
        I->bu[nv + b] = std::min(I->bu[nv + b], I->bu[nv + a]);
        keep[a] = 0;
        dup = true;
        break;
      }
    if (!dup) same.push_back(a);
  }
  int w = 0;
  for (int a = 0; a < I->rows; ++a) {
    if (!keep[a]) continue;
    if (w != a) {
      I->A.row(w) = I->A.row(a);
      I->bu[nv + w] = I->bu[nv + a];
      I->bl[nv + w] = I->bl[nv + a];
      I->sense[nv + w] = I->sense[nv + a];
    }
    ++w;
  }
  I->A.conservativeResize(w, nv);
  I->bu.resize(nv + w);
  I->bl.resize(nv + w);
  I->sense.resize(nv + w);
  I->rows = w;
}

// The rows of step t (common rows, simple bounds of u_t and w_t over the possible modes, each
// mode's rows: hard at a fixed step, else with multiple big-M constants from the other modes'
// boxes) into *blocks, the bounds into zlo, zhi.
void AddStepRows(const CondensedMiqpModel& M, const VectorXd& x0, const Boxes& B, int t,
                 const Instance& inst, VectorXd* zlo, VectorXd* zhi, std::vector<Block>* blocks) {
  const int n = M.n, m = M.m, N = M.N, r = M.r;
  const Instance* I = &inst;  // (read only: the possible modes and their binaries)
  const std::vector<int>& poss = I->possible[t];
  VectorXd ulo = VectorXd::Constant(m, kInf), uhi = VectorXd::Constant(m, -kInf);
  for (int i : poss) {
    ulo = ulo.cwiseMin(B.lo[t][i].tail(m));
    uhi = uhi.cwiseMax(B.hi[t][i].tail(m));
  }
  zlo->segment(t * m, m) = ulo;
  zhi->segment(t * m, m) = uhi;
  {
    std::vector<char> keep = Needed(M.common_A, M.common_b, n, ulo, uhi);
    AddBlock(M.common_rows[t], x0, &keep, {}, false, false, blocks);
  }
  if (r) {  // w_t = Phi_i (v_t, 1): its range over the possible modes
    VectorXd wlo = VectorXd::Constant(r, kInf), whi = VectorXd::Constant(r, -kInf);
    for (int i : poss) {
      const MatrixXd Px = M.Phi[i].leftCols(n + m);
      const VectorXd cen = Px * (0.5 * (B.lo[t][i] + B.hi[t][i])) + M.Phi[i].col(n + m);
      const VectorXd rad = Px.cwiseAbs() * (0.5 * (B.hi[t][i] - B.lo[t][i]));
      wlo = wlo.cwiseMin(cen - rad);
      whi = whi.cwiseMax(cen + rad);
    }
    zlo->segment(N * m + t * r, r) = wlo;
    zhi->segment(N * m + t * r, r) = whi;
  }
  if (poss.size() == 1) {  // a fixed step: its rows hard, w_t an equality
    const int i = poss[0];
    std::vector<char> keep = Needed(M.spec_A[i], M.spec_b[i], n, ulo, uhi);
    AddBlock(M.spec_rows[t][i], x0, &keep, {}, false, false, blocks);
    if (r) AddBlock(M.w_rows[t][i], x0, nullptr, {}, true, false, blocks);
    return;
  }
  // multiple big-M: a'v <= b + sum_{k != i} M_k delta_k with M_k from mode k's box
  for (int i : poss) {
    if (M.spec_A[i].rows() > 0) {
      std::vector<std::pair<int, VectorXd>> bins;
      for (int k : poss) {
        if (k == i) continue;
        VectorXd Mk = (BoxMax(M.spec_A[i], B.lo[t][k], B.hi[t][k]) - M.spec_b[i]).cwiseMax(0.0);
        bins.emplace_back(I->bin_of[t][k], -Mk);
      }
      std::vector<char> keep = Needed(M.spec_A[i], M.spec_b[i], n, ulo, uhi);
      AddBlock(M.spec_rows[t][i], x0, &keep, std::move(bins), false, false, blocks);
    }
    if (r) {
      std::vector<std::pair<int, VectorXd>> up, dn;
      for (int k : poss) {
        if (k == i) continue;
        const MatrixXd D = M.Phi[k] - M.Phi[i];  // w - Phi_i v = (Phi_k - Phi_i)(v, 1)
        const MatrixXd Dx = D.leftCols(n + m);
        const VectorXd cen = Dx * (0.5 * (B.lo[t][k] + B.hi[t][k])) + D.col(n + m);
        const VectorXd rad = Dx.cwiseAbs() * (0.5 * (B.hi[t][k] - B.lo[t][k]));
        up.emplace_back(I->bin_of[t][k], -(cen + rad).cwiseMax(0.0));
        dn.emplace_back(I->bin_of[t][k], -(-(cen - rad)).cwiseMax(0.0));
      }
      AddBlock(M.w_rows[t][i], x0, nullptr, std::move(up), false, false, blocks);
      AddBlock(M.w_rows[t][i], x0, nullptr, std::move(dn), false, true, blocks);
    }
  }
}

// The DAQP instance from the blocks: binaries first, then zeta; one "exactly one mode" row per
// branching step; the cost and its constant.
void AssembleInstance(const CondensedMiqpModel& M, const VectorXd& x0,
                      const std::vector<Block>& blocks, const VectorXd& zlo, const VectorXd& zhi,
                      int nb, int n_sum, Instance* I) {
  const int N = M.N, nz = M.nz;
  int rows_z = 0;
  for (const Block& b : blocks) rows_z += static_cast<int>(b.Gz.rows());
  const int rows = rows_z + n_sum, nv = nb + nz;
  I->nb = nb;
  I->nv = nv;
  I->rows = rows;
  I->n_sum = n_sum;
  I->A = RowMatrix::Zero(rows, nv);
  I->bu.assign(nv + rows, 0.0);
  I->bl.assign(nv + rows, -DAQP_INF);
  I->sense.assign(nv + rows, kSenseIneq);
  for (int j = 0; j < nb; ++j) {
    I->bl[j] = 0.0;
    I->bu[j] = 1.0;
    I->sense[j] = kSenseBinary;
  }
  for (int j = 0; j < nz; ++j) {
    I->bl[nb + j] = zlo(j);
    I->bu[nb + j] = zhi(j);
  }
  int k = 0;
  for (const Block& b : blocks) {
    const int h = static_cast<int>(b.Gz.rows());
    I->A.block(k, nb, h, nz) = b.Gz;
    for (const auto& bc : b.bins) I->A.block(k, bc.first, h, 1) += bc.second;
    for (int a = 0; a < h; ++a) {
      I->bu[nv + k + a] = b.rhs(a);
      if (b.eq) {
        I->bl[nv + k + a] = b.rhs(a);
        I->sense[nv + k + a] = kSenseEq;
      }
    }
    k += h;
  }
  for (int t = 0; t < N; ++t) {  // exactly one mode per branching step
    if (I->possible[t].size() < 2) continue;
    for (int i : I->possible[t]) I->A(k, I->bin_of[t][i]) = 1.0;
    I->bu[nv + k] = I->bl[nv + k] = 1.0;
    I->sense[nv + k] = kSenseEq;
    ++k;
  }
  CompactRows(I);
  I->H = MatrixXd::Zero(nv, nv);
  I->H.topLeftCorner(nb, nb).diagonal().setConstant(2.0 * M.eps);
  I->H.bottomRightCorner(nz, nz) = 2.0 * M.Hz;
  I->f = VectorXd::Zero(nv);
  I->f.tail(nz) = 2.0 * (M.Fz * x0 + M.fz);
  I->cnst = x0.dot(M.Y * x0) + 2.0 * M.y.dot(x0) + M.y0;
  I->shift = M.eps * n_sum;
}

// The MIQP at x0 over the modes the boxes leave possible (the sequence QPs: SequenceQps).
void BuildInstance(const CondensedMiqpModel& M, const VectorXd& x0, const Boxes& B, Instance* I) {
  const int N = M.N, nz = M.nz;
  I->possible.assign(N, {});
  I->bin_of.assign(N, std::vector<int>(M.s, -1));
  for (int t = 0; t < N; ++t)
    for (int i = 0; i < M.s; ++i)
      if (B.alive[t][i]) I->possible[t].push_back(i);
  int nb = 0, n_sum = 0;
  for (int t = 0; t < N; ++t)
    if (I->possible[t].size() >= 2) {
      ++n_sum;
      for (int i : I->possible[t]) I->bin_of[t][i] = nb++;
    }
  std::vector<Block> blocks;
  VectorXd zlo = VectorXd::Constant(nz, -DAQP_INF), zhi = VectorXd::Constant(nz, DAQP_INF);
  for (int t = 0; t < N; ++t) AddStepRows(M, x0, B, t, *I, &zlo, &zhi, &blocks);
  AddBlock(M.xg_rows, x0, nullptr, {}, false, false, &blocks);
  AssembleInstance(M, x0, blocks, zlo, zhi, nb, n_sum, I);
}

struct DaqpOut {
  int flag = 0;
  double fval = 0;
  int nodes = 0;
  VectorXd x;
};

DaqpOut RunDaqp(const Instance& I, bool relax, double fval_bound, double time_limit) {
  std::vector<int> sense = I.sense;
  if (relax)
    for (int& s : sense)
      if (s == kSenseBinary) s = kSenseIneq;
  std::vector<double> bu = I.bu, bl = I.bl;
  MatrixXd H = I.H;  // symmetric: column-major is row-major
  VectorXd f = I.f;
  RowMatrix A = I.A;
  DAQPProblem qp =
      MakeDaqpProblem(I.nv, I.nv + I.rows, I.nv, H.data(), f.data(),
                      I.rows > 0 ? A.data() : nullptr, bu.data(), bl.data(), sense.data());
  DAQPSettings st;
  daqp_default_settings(&st);
  if (fval_bound < kInf) st.fval_bound = fval_bound;
  if (time_limit > 0) st.time_limit = time_limit;
  DaqpOut out;
  out.x = VectorXd::Zero(I.nv);
  std::vector<double> lam(I.nv + I.rows + 1, 0.0);
  DAQPResult res{};
  res.x = out.x.data();
  res.lam = lam.data();
  daqp_quadprog(&res, &qp, &st);
  out.flag = res.exitflag;
  out.fval = res.fval;
  out.nodes = res.nodes;
  return out;
}

// The QPs of single mode sequences at one state (the incumbent search): one DAQP workspace over
// zeta holding the rows of every possible mode at every step, set up once per state (Cholesky of
// H, M = A R^-1). A sequence switches its modes' rows on through their bounds (the others get
// infinite ones; w_t = Phi_{z_t}(v_t, 1) as rows with equal bounds, which DAQP takes as
// equalities), takes the simple bounds of its modes' boxes, and is solved from an empty working
// set. It is the instance's QP with every step fixed to z_t (rows implied by simple bounds aside).
class SequenceQps {
 public:
  SequenceQps(const CondensedMiqpModel& M, const VectorXd& x0, const Boxes& B) : M_(M), B_(B) {
    const int n = M.n, m = M.m, N = M.N, r = M.r, nz = M.nz;
    int rows = 0;
    auto add = [&](const RowBlock& rb, const std::vector<char>* keep) {
      const VectorXd rhs = rb.g0 - rb.Gx * x0;
      const int start = rows;
      for (int k = 0; k < rb.Gz.rows(); ++k) {
        if (keep && !(*keep)[k]) continue;
        rows_of_.push_back(&rb);
        row_idx_.push_back(k);
        rhs_.push_back(rhs(k));
        ++rows;
      }
      return std::make_pair(start, rows - start);
    };
    spec_.assign(N, std::vector<std::pair<int, int>>(M.s, {0, 0}));
    w_.assign(N, std::vector<std::pair<int, int>>(M.s, {0, 0}));
    for (int t = 0; t < N; ++t) {
      VectorXd ulo = VectorXd::Constant(m, kInf), uhi = VectorXd::Constant(m, -kInf);
      for (int i = 0; i < M.s; ++i)
        if (B.alive[t][i]) {
          ulo = ulo.cwiseMin(B.lo[t][i].tail(m));
          uhi = uhi.cwiseMax(B.hi[t][i].tail(m));
        }
      std::vector<char> keep = Needed(M.common_A, M.common_b, n, ulo, uhi);
      add(M.common_rows[t], &keep);
      for (int i = 0; i < M.s; ++i) {
        if (!B.alive[t][i]) continue;
        std::vector<char> ki =
            Needed(M.spec_A[i], M.spec_b[i], n, B.lo[t][i].tail(m), B.hi[t][i].tail(m));
        spec_[t][i] = add(M.spec_rows[t][i], &ki);
        if (r) w_[t][i] = add(M.w_rows[t][i], nullptr);
      }
    }
    add(M.xg_rows, nullptr);
    rows_ = rows;
    A_ = RowMatrix::Zero(rows, nz);
    for (int k = 0; k < rows; ++k) A_.row(k) = rows_of_[k]->Gz.row(row_idx_[k]);
    common_.assign(rows, 1);
    for (int t = 0; t < N; ++t)
      for (int i = 0; i < M.s; ++i) {
        for (int k = 0; k < spec_[t][i].second; ++k) common_[spec_[t][i].first + k] = 0;
        for (int k = 0; k < w_[t][i].second; ++k) common_[w_[t][i].first + k] = 0;
      }
    H_ = 2.0 * M.Hz;
    f_ = 2.0 * (M.Fz * x0 + M.fz);
    cnst_ = x0.dot(M.Y * x0) + 2.0 * M.y.dot(x0) + M.y0;
    bu_.assign(nz + rows, DAQP_INF);
    bl_.assign(nz + rows, -DAQP_INF);
    for (int k = 0; k < rows; ++k)
      if (common_[k]) bu_[nz + k] = rhs_[k];
    sense_.assign(nz + rows, kSenseIneq);
    x_.assign(nz, 0.0);
    lam_.assign(nz + rows + 1, 0.0);
    qp_ = MakeDaqpProblem(nz, nz + rows, nz, H_.data(), f_.data(), rows > 0 ? A_.data() : nullptr,
                          bu_.data(), bl_.data(), sense_.data());
    work_ = static_cast<DAQPWorkspace*>(std::calloc(1, sizeof(DAQPWorkspace)));
    if (!work_) throw std::bad_alloc();
    allocate_daqp_settings(work_);
    c_float setup_time = 0;
    if (setup_daqp_main(&qp_, work_, &setup_time, 0) < 0) {
      FreeDaqpWorkspace(work_);
      work_ = nullptr;  // Cost() then reports every sequence as failed (kInf)
    }
  }
  SequenceQps(const SequenceQps&) = delete;
  SequenceQps& operator=(const SequenceQps&) = delete;
  ~SequenceQps() {
    if (work_) FreeDaqpWorkspace(work_);
  }

  // The optimal cost (2a) of sequence z (0-based), inf when its QP is infeasible or fails.
  double Cost(const std::vector<int>& z) {
    const CondensedMiqpModel& M = M_;
    const int n = M.n, m = M.m, N = M.N, r = M.r, nz = M.nz;
    if (!work_ || static_cast<int>(z.size()) != N) return kInf;
    for (int t = 0; t < N; ++t)
      if (z[t] < 0 || z[t] >= M.s || !B_.alive[t][z[t]]) return kInf;
    for (int k = 0; k < rows_; ++k)
      if (!common_[k]) {
        bu_[nz + k] = DAQP_INF;
        bl_[nz + k] = -DAQP_INF;
      }
    for (int t = 0; t < N; ++t) {
      const int i = z[t];
      const VectorXd& lo = B_.lo[t][i];
      const VectorXd& hi = B_.hi[t][i];
      for (int j = 0; j < m; ++j) {
        bl_[t * m + j] = lo(n + j);
        bu_[t * m + j] = hi(n + j);
      }
      for (int k = 0; k < spec_[t][i].second; ++k) {
        const int row = nz + spec_[t][i].first + k;
        bu_[row] = rhs_[spec_[t][i].first + k];
      }
      if (r) {
        const MatrixXd Px = M.Phi[i].leftCols(n + m);
        const VectorXd cen = Px * (0.5 * (lo + hi)) + M.Phi[i].col(n + m);
        const VectorXd rad = Px.cwiseAbs() * (0.5 * (hi - lo));
        for (int j = 0; j < r; ++j) {
          bl_[N * m + t * r + j] = cen(j) - rad(j);
          bu_[N * m + t * r + j] = cen(j) + rad(j);
        }
        for (int k = 0; k < w_[t][i].second; ++k) {
          const int row = nz + w_[t][i].first + k;
          bu_[row] = bl_[row] = rhs_[w_[t][i].first + k];
        }
      }
    }
    daqp_deactivate_constraints(work_);
    if (daqp_update_ldp(DAQP_UPDATE_d, work_, &qp_) < 0) {
      daqp_deactivate_constraints(work_);
      return kInf;
    }
    DAQPResult res{};
    res.x = x_.data();
    res.lam = lam_.data();
    daqp_solve(&res, work_);
    if (res.exitflag != 1 && res.exitflag != 2) {
      daqp_deactivate_constraints(work_);
      return kInf;
    }
    return res.fval + cnst_;
  }

 private:
  const CondensedMiqpModel& M_;
  const Boxes& B_;
  std::vector<const RowBlock*> rows_of_;
  std::vector<int> row_idx_;
  std::vector<double> rhs_;
  std::vector<std::vector<std::pair<int, int>>> spec_, w_;  // [t][i]: first row, count
  std::vector<char> common_;
  int rows_ = 0;
  RowMatrix A_;
  MatrixXd H_;
  VectorXd f_;
  double cnst_ = 0;
  std::vector<double> bu_, bl_, x_, lam_;
  std::vector<int> sense_;
  DAQPProblem qp_{};
  DAQPWorkspace* work_ = nullptr;
};

std::vector<int> SequenceOf(const Instance& I, const VectorXd& y) {
  std::vector<int> z;
  for (size_t t = 0; t < I.possible.size(); ++t) {
    const std::vector<int>& poss = I.possible[t];
    int best = poss[0];
    if (poss.size() > 1)
      for (int i : poss)
        if (y(I.bin_of[t][i]) > y(I.bin_of[t][best])) best = i;
    z.push_back(best);
  }
  return z;
}

// The mode whose domain the relaxed (x_t, u_t) violates least, per step.
std::vector<int> DomainRounding(const CondensedMiqpModel& M, const Instance& I, const VectorXd& x0,
                                const VectorXd& y) {
  const VectorXd zeta = y.tail(M.nz);
  std::vector<int> z;
  VectorXd v(M.n + M.m);
  for (int t = 0; t < M.N; ++t) {
    v.head(M.n) = M.Ax[t] * x0 + M.Bz[t] * zeta + M.cx.row(t).transpose();
    v.tail(M.m) = zeta.segment(t * M.m, M.m);
    int best = -1;
    double best_viol = kInf;
    for (int i : I.possible[t]) {
      const double viol = (M.dom_A[i] * v - M.dom_b[i]).maxCoeff();
      if (viol < best_viol) {
        best_viol = viol;
        best = i;
      }
    }
    z.push_back(best);
  }
  return z;
}

// The root relaxation of the tightened instance: its value is a lower bound of the optimum.
struct RootRelaxation {
  double bound = std::numeric_limits<double>::quiet_NaN();  // NaN: not solved yet
  VectorXd y;
  bool ok = false;  // y is its optimum

  // Returns DAQP's exit flag (-1: the relaxation, hence (2), is infeasible).
  int Solve(const Instance& I) {
    DaqpOut o = RunDaqp(I, true, kInf, 0);
    if (o.flag == 1 || o.flag == 2) {
      y = o.x;
      bound = o.fval + I.cnst - I.shift;  // eps delta^2 <= shift: still a lower bound
      ok = true;
    } else {
      bound = o.flag == -1 ? kInf : -kInf;
    }
    return o.flag;
  }
};

struct Incumbent {
  std::vector<int> z;  // empty: none
  double cost = kInf;
};

// The best incumbent: the caller's (validated), two roundings of the root relaxation, then a
// local search from the best (one step's mode changed at a time, first improvement, a bounded
// number of rounds; each try is one QP of the shared SequenceQps).
Incumbent FindIncumbent(const CondensedMiqpModel& M, const Instance& I, const VectorXd& x0,
                        const Boxes& B, const std::vector<std::vector<int>>& incumbents,
                        const ExactMiqpOptions& opt, const RootRelaxation& root,
                        const std::function<double()>& elapsed) {
  std::vector<std::vector<int>> tries;
  for (const auto& z : incumbents) {
    bool ok = static_cast<int>(z.size()) == M.N;
    for (int i : z) ok &= i >= 0 && i < M.s;
    if (ok) tries.push_back(z);
  }
  if (opt.heuristics && root.ok) {
    tries.push_back(SequenceOf(I, root.y));
    tries.push_back(DomainRounding(M, I, x0, root.y));
  }
  Incumbent best;
  SequenceQps seq_qps(M, x0, B);
  for (size_t a = 0; a < tries.size(); ++a) {
    if (std::find(tries.begin(), tries.begin() + a, tries[a]) != tries.begin() + a) continue;
    const double cost = seq_qps.Cost(tries[a]);
    if (!(cost < kInf)) continue;
    if (cost < best.cost) best = Incumbent{tries[a], cost};
  }
  auto qp_cost = [&](const std::vector<int>& z) {
    Boxes Bz;  // boxes of this sequence alone: empty ones prove it infeasible without a QP
    if (!Reach(M, x0, z, &Bz)) return kInf;
    return seq_qps.Cost(z);
  };
  if (!opt.heuristics || best.z.empty()) return best;
  for (int round = 0; round < kLocalSearchRounds; ++round) {
    if (opt.time_limit_s > 0 && elapsed() > 0.5 * opt.time_limit_s) break;
    bool improved = false;
    for (int t = 0; t < M.N; ++t) {
      for (int i : I.possible[t]) {
        if (i == best.z[t]) continue;
        std::vector<int> z = best.z;
        z[t] = i;
        const double cost = qp_cost(z);
        if (cost < best.cost - 1e-12 * std::abs(best.cost)) {
          best = Incumbent{z, cost};
          improved = true;
        }
      }
    }
    if (!improved) break;
  }
  return best;
}

}  // namespace

const char* MiqpStatusName(MiqpStatus status) {
  switch (status) {
    case MiqpStatus::kOptimal:
      return "optimal";
    case MiqpStatus::kInfeasible:
      return "infeasible";
    case MiqpStatus::kTimeLimit:
      return "time_limit";
    case MiqpStatus::kError:
      return "error";
  }
  return "unknown";
}

ExactMiqpResult SolveExactMiqp(const CondensedMiqpModel& M, const VectorXd& x0,
                               const std::vector<std::vector<int>>& incumbents,
                               const ExactMiqpOptions& opt) {
  const auto t0 = Clock::now();
  const std::function<double()> elapsed = [&] {
    return std::chrono::duration<double>(Clock::now() - t0).count();
  };
  if (x0.size() != M.n || !x0.allFinite())
    throw std::invalid_argument("x0 must have " + std::to_string(M.n) + " finite entries");
  ExactMiqpResult res;
  Boxes B;
  if (opt.tighten) {
    if (!Reach(M, x0, {}, &B)) {
      res.status = MiqpStatus::kInfeasible;
      res.cost = res.bound = kInf;
      res.message =
          "problem (2) is infeasible at this state (proven by the reachable boxes: some step "
          "meets no domain)";
      res.solve_time_s = elapsed();
      return res;
    }
  } else {
    GlobalBoxes(M, &B);
  }
  Instance I;
  BuildInstance(M, x0, B, &I);
  res.n_binaries = I.nb;
  res.n_rows = I.rows;
  auto done = [&](MiqpStatus status, std::vector<int> z, double cost, double bound, int nodes,
                  const std::string& msg) {
    res.status = status;
    res.z = std::move(z);
    res.cost = cost;
    res.bound = bound;
    res.nodes = nodes;
    res.message = msg;
    res.solve_time_s = elapsed();
    return res;
  };
  RootRelaxation root;
  if (opt.heuristics) {
    if (root.Solve(I) == -1)
      return done(MiqpStatus::kInfeasible, {}, kInf, kInf, 1,
                  "problem (2) is infeasible at this state (its relaxation is)");
    if (root.ok) {
      bool integral = true;
      for (int j = 0; j < I.nb; ++j) integral &= std::min(root.y(j), 1.0 - root.y(j)) <= 1e-9;
      if (integral)  // the relaxation's optimum is integer feasible: optimal
        return done(MiqpStatus::kOptimal, SequenceOf(I, root.y), root.bound, root.bound, 1, "");
    }
  }
  const Incumbent best = FindIncumbent(M, I, x0, B, incumbents, opt, root, elapsed);
  double fval_bound = kInf;
  if (!best.z.empty()) {
    if (opt.heuristics && root.ok &&
        best.cost <= root.bound + 1e-9 * std::max(1.0, std::abs(best.cost)))
      return done(MiqpStatus::kOptimal, best.z, best.cost, best.cost, 1,
                  "an incumbent meets the root relaxation's bound");
    // DAQP's objective 0.5 y'Hy + f'y = J - cnst + shift: prune what cannot beat the incumbent
    fval_bound = best.cost - I.cnst + I.shift + 1e-7 * std::abs(best.cost) + 1e-9;
  }
  double tl = 0;
  if (opt.time_limit_s > 0) tl = std::max(opt.time_limit_s - elapsed(), 1e-4);
  DaqpOut o = RunDaqp(I, false, fval_bound, tl);
  const int nodes = o.nodes + (opt.heuristics ? 1 : 0);
  if (std::isnan(root.bound) && o.flag != 1 && o.flag != -1) root.Solve(I);
  if (o.flag == 1 || o.flag == 5) {
    std::vector<int> z = SequenceOf(I, o.x);
    double cost = o.fval + I.cnst - I.shift;
    if (!best.z.empty() && best.cost <= cost) {
      z = best.z;
      cost = best.cost;
    }
    if (o.flag == 1) return done(MiqpStatus::kOptimal, z, cost, cost, nodes, "");
    return done(MiqpStatus::kTimeLimit, z, cost, root.bound, nodes,
                "time limit reached; best incumbent returned");
  }
  if (o.flag == -1) {
    if (!best.z.empty())
      return done(MiqpStatus::kOptimal, best.z, best.cost, best.cost, nodes,
                  "no mode sequence beats the incumbent");
    return done(MiqpStatus::kInfeasible, {}, kInf, kInf, nodes,
                "problem (2) is infeasible at this state");
  }
  if (o.flag == -7) {
    if (!best.z.empty())
      return done(MiqpStatus::kTimeLimit, best.z, best.cost, root.bound, nodes,
                  "time limit reached; best incumbent returned");
    return done(MiqpStatus::kTimeLimit, {}, kInf, root.bound, nodes,
                "time limit reached before any feasible mode sequence was found");
  }
  const std::string msg = "DAQP branch and bound failed (exit flag " + std::to_string(o.flag) + ")";
  if (!best.z.empty())
    return done(MiqpStatus::kError, best.z, best.cost, root.bound, nodes,
                msg + "; the best incumbent is feasible but not proven optimal");
  return done(MiqpStatus::kError, {}, kInf, root.bound, nodes, msg);
}

}  // namespace modemap
