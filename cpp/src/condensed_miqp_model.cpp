// CondensedMiqpModel::Validate: the model handed over from Python (CondensedMiqp.export()) is
// checked field by field before any per-state solve.
#include <cmath>
#include <stdexcept>
#include <string>

#include "modemap/exact_miqp.hpp"

namespace modemap {
namespace {

void CheckSize(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("condensed MIQP model: inconsistent " + what);
}

}  // namespace

void CondensedMiqpModel::Validate() const {
  CheckSize(n >= 1 && m >= 1 && N >= 1 && s >= 1 && r >= 0 && nz == N * (m + r), "dimensions");
  const int d = n + m;
  CheckSize(box_lo.rows() == s && box_lo.cols() == d && box_hi.rows() == s && box_hi.cols() == d,
            "box_lo/box_hi");
  CheckSize(static_cast<int>(dom_A.size()) == s && static_cast<int>(dom_b.size()) == s &&
                static_cast<int>(AB.size()) == s && static_cast<int>(spec_A.size()) == s &&
                static_cast<int>(spec_b.size()) == s && static_cast<int>(Phi.size()) == s,
            "per-mode lists");
  for (int i = 0; i < s; ++i) {
    CheckSize(dom_A[i].cols() == d && dom_A[i].rows() == dom_b[i].size(), "dom_A/dom_b");
    CheckSize(spec_A[i].cols() == d && spec_A[i].rows() == spec_b[i].size(), "spec_A/spec_b");
    CheckSize(AB[i].rows() == n && AB[i].cols() == d, "AB");
    CheckSize(Phi[i].rows() == r && Phi[i].cols() == d + 1, "Phi");
  }
  CheckSize(c.rows() == s && c.cols() == n, "c");
  CheckSize(x_lo.size() == n && x_hi.size() == n && xg_lo.size() == n && xg_hi.size() == n,
            "state boxes");
  CheckSize(common_A.cols() == d && common_A.rows() == common_b.size(), "common rows");
  auto block_ok = [&](const RowBlock& b, int rows) {
    return b.Gz.cols() == nz && b.Gx.cols() == n && b.Gz.rows() == b.g0.size() &&
           b.Gx.rows() == b.g0.size() && (rows < 0 || b.Gz.rows() == rows);
  };
  CheckSize(static_cast<int>(common_rows.size()) == N && static_cast<int>(spec_rows.size()) == N &&
                static_cast<int>(w_rows.size()) == N,
            "row blocks per step");
  for (int t = 0; t < N; ++t) {
    CheckSize(block_ok(common_rows[t], static_cast<int>(common_A.rows())), "common_rows");
    CheckSize(static_cast<int>(spec_rows[t].size()) == s && static_cast<int>(w_rows[t].size()) == s,
              "row blocks per mode");
    for (int i = 0; i < s; ++i) {
      CheckSize(block_ok(spec_rows[t][i], static_cast<int>(spec_A[i].rows())), "spec_rows");
      CheckSize(block_ok(w_rows[t][i], r), "w_rows");
    }
  }
  CheckSize(block_ok(xg_rows, -1), "xg_rows");
  CheckSize(Hz.rows() == nz && Hz.cols() == nz && Fz.rows() == nz && Fz.cols() == n &&
                fz.size() == nz && Y.rows() == n && Y.cols() == n && y.size() == n,
            "cost");
  CheckSize(static_cast<int>(Ax.size()) == N + 1 && static_cast<int>(Bz.size()) == N + 1 &&
                cx.rows() == N + 1 && cx.cols() == n,
            "condensed dynamics");
  CheckSize(std::isfinite(eps) && eps > 0, "eps");
}

}  // namespace modemap
