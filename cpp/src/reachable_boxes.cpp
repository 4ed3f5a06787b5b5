// The reachable boxes of the exact MIQP: see reachable_boxes.hpp and exact_miqp.hpp.
#include "reachable_boxes.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace modemap {
namespace reachable_boxes {
namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;
const double kInf = std::numeric_limits<double>::infinity();

// Bound tightening of lo <= v <= hi by the rows A v <= b (two Jacobi passes of interval
// propagation of each row onto each variable). False when the intersection is empty.
bool Tighten(const MatrixXd& A, const VectorXd& b, VectorXd& lo, VectorXd& hi) {
  const int rows = static_cast<int>(A.rows()), d = static_cast<int>(A.cols());
  for (int pass = 0; pass < 2; ++pass) {
    VectorXd nlo = lo, nhi = hi;
    for (int k = 0; k < rows; ++k) {
      double rowmin = 0;
      for (int j = 0; j < d; ++j) rowmin += std::min(A(k, j) * lo(j), A(k, j) * hi(j));
      if (rowmin > b(k) + kBoxTol) return false;
      for (int j = 0; j < d; ++j) {
        const double a = A(k, j);
        if (a == 0) continue;
        const double q = (b(k) - rowmin + std::min(a * lo(j), a * hi(j))) / a;
        if (a > 0)
          nhi(j) = std::min(nhi(j), q);
        else
          nlo(j) = std::max(nlo(j), q);
      }
    }
    lo = nlo;
    hi = nhi;
    for (int j = 0; j < d; ++j) {
      if (lo(j) > hi(j) + kBoxTol) return false;
      hi(j) = std::max(lo(j), hi(j));
    }
  }
  return true;
}

}  // namespace

VectorXd BoxMax(const MatrixXd& A, const VectorXd& lo, const VectorXd& hi) {
  const VectorXd cen = 0.5 * (lo + hi), rad = 0.5 * (hi - lo);
  return A * cen + A.cwiseAbs() * rad;
}

// Boxes containing every (x_t, u_t) of every feasible solution from x0 whose first modes are
// `prefix` (none: any modes); false if some step (or x_N against X_g) meets no domain: then (2)
// has no solution with that prefix. Forward: each mode's domain box, cut by the box of x_t
// and shrunk by bound tightening on the domain's rows; its interval image under the mode's
// dynamics bounds x_{t+1}. Backward: each mode's box at step t is shrunk by bound tightening
// on its dynamics rows, x_{t+1} = [A_i B_i] v + c_i in the box of x_{t+1} (the union of the
// boxes of step t + 1, or the box of x_N); a mode whose box empties is impossible there. The
// passes alternate until a pass changes nothing (at most `passes` forward passes).
// Every feasible solution stays inside the boxes of its modes, so every cut is exact; smaller
// boxes mean smaller big-M constants and tighter simple bounds on u_t and w_t.
bool Reach(const CondensedMiqpModel& M, const VectorXd& x0, const std::vector<int>& prefix,
           Boxes* B, int passes) {
  const int n = M.n, m = M.m, d = n + m, N = M.N;
  B->alive.assign(N, std::vector<char>(M.s, 0));
  B->lo.assign(N, std::vector<VectorXd>(M.s));
  B->hi.assign(N, std::vector<VectorXd>(M.s));
  for (int t = 0; t < N; ++t)
    for (int i = 0; i < M.s; ++i)
      if (t >= static_cast<int>(prefix.size()) || prefix[t] == i) {
        B->alive[t][i] = 1;
        B->lo[t][i] = M.box_lo.row(i).transpose();
        B->hi[t][i] = M.box_hi.row(i).transpose();
      }
  auto shrunk = [](const VectorXd& lo, const VectorXd& hi, double width) {
    return (hi - lo).sum() < width - 1e-9 * (1.0 + width);
  };
  for (int pass = 0; pass < passes; ++pass) {
    bool changed = false;
    VectorXd xlo = x0, xhi = x0;
    for (int t = 0; t < N; ++t) {  // forward
      VectorXd nlo = VectorXd::Constant(n, kInf), nhi = VectorXd::Constant(n, -kInf);
      bool any = false;
      for (int i = 0; i < M.s; ++i) {
        if (!B->alive[t][i]) continue;
        VectorXd& lo = B->lo[t][i];
        VectorXd& hi = B->hi[t][i];
        const double width = (hi - lo).sum();
        lo.head(n) = lo.head(n).cwiseMax(xlo);
        hi.head(n) = hi.head(n).cwiseMin(xhi);
        if (((lo.array() - hi.array()) > kBoxTol).any() ||
            !Tighten(M.dom_A[i], M.dom_b[i], lo, hi)) {
          B->alive[t][i] = 0;
          changed = true;
          continue;
        }
        hi = hi.cwiseMax(lo);
        changed |= shrunk(lo, hi, width);
        const VectorXd cen = 0.5 * (lo + hi), rad = 0.5 * (hi - lo);
        const VectorXd ncen = M.AB[i] * cen + M.c.row(i).transpose();
        const VectorXd nrad = M.AB[i].cwiseAbs() * rad;
        nlo = nlo.cwiseMin(ncen - nrad);
        nhi = nhi.cwiseMax(ncen + nrad);
        any = true;
      }
      if (!any) return false;
      const bool last = t + 1 == N;
      xlo = nlo.cwiseMax(last ? M.xg_lo : M.x_lo);
      xhi = nhi.cwiseMin(last ? M.xg_hi : M.x_hi);
      if (((xlo.array() - xhi.array()) > kBoxTol).any()) return false;
      xhi = xhi.cwiseMax(xlo);
    }
    if (pass + 1 == passes || (pass > 0 && !changed)) break;
    VectorXd tlo = xlo, thi = xhi;      // box of x_{t+1}; first x_N's (its image cut by X_g's box)
    for (int t = N - 1; t >= 0; --t) {  // backward
      VectorXd ulo = VectorXd::Constant(n, kInf), uhi = VectorXd::Constant(n, -kInf);
      bool any = false;
      for (int i = 0; i < M.s; ++i) {
        if (!B->alive[t][i]) continue;
        const VectorXd inv = M.AB[i].rowwise().norm().cwiseMax(1e-300).cwiseInverse();
        MatrixXd R(2 * n, d);  // [AB; -AB] v <= [hi - c; c - lo], rows scaled to unit norm
        R.topRows(n) = inv.asDiagonal() * M.AB[i];
        R.bottomRows(n) = -R.topRows(n);
        VectorXd rhs(2 * n);
        const VectorXd ci = M.c.row(i).transpose();
        rhs.head(n) = (thi - ci).cwiseProduct(inv);
        rhs.tail(n) = (ci - tlo).cwiseProduct(inv);
        const double width = (B->hi[t][i] - B->lo[t][i]).sum();
        if (!Tighten(R, rhs, B->lo[t][i], B->hi[t][i])) {
          B->alive[t][i] = 0;
          changed = true;
          continue;
        }
        changed |= shrunk(B->lo[t][i], B->hi[t][i], width);
        ulo = ulo.cwiseMin(B->lo[t][i].head(n));
        uhi = uhi.cwiseMax(B->hi[t][i].head(n));
        any = true;
      }
      if (!any) return false;
      tlo = ulo;
      thi = uhi;
    }
  }
  return true;
}

void GlobalBoxes(const CondensedMiqpModel& M, Boxes* B) {
  B->alive.assign(M.N, std::vector<char>(M.s, 1));
  B->lo.assign(M.N, std::vector<VectorXd>(M.s));
  B->hi.assign(M.N, std::vector<VectorXd>(M.s));
  for (int t = 0; t < M.N; ++t)
    for (int i = 0; i < M.s; ++i) {
      B->lo[t][i] = M.box_lo.row(i).transpose();
      B->hi[t][i] = M.box_hi.row(i).transpose();
    }
}

// The DAQP data of the tightened MIQP (binaries first, then zeta = (u, w)).

}  // namespace reachable_boxes

ReachableBoxes ComputeReachableBoxes(const CondensedMiqpModel& M, const Eigen::VectorXd& x0,
                                     const std::vector<int>& prefix, int passes) {
  if (x0.size() != M.n || !x0.allFinite())
    throw std::invalid_argument("x0 must have " + std::to_string(M.n) + " finite entries");
  if (static_cast<int>(prefix.size()) > M.N)
    throw std::invalid_argument("prefix longer than the horizon");
  for (int i : prefix)
    if (i < 0 || i >= M.s) throw std::invalid_argument("prefix: mode out of range");
  if (passes < 1) throw std::invalid_argument("passes must be at least 1");
  reachable_boxes::Boxes B;
  ReachableBoxes out;
  out.feasible = reachable_boxes::Reach(M, x0, prefix, &B, passes);
  out.alive = B.alive;
  out.lo = B.lo;
  out.hi = B.hi;
  return out;
}

}  // namespace modemap
