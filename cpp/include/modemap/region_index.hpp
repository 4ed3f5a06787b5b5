// Membership of a state in the stored regions, for the controller (controller.hpp,
// docs/cpp-core.md): RegionIndex holds what is fixed at load (the rows of the halfspace-form
// regions, certified vertex boxes, the boxes in the principal axes of the vertices, the load
// separators); RegionCache holds what the queries learn from step to step (the last separating
// hyperplane and the last "inside" corral of each vertex-form region) and the hull workspace.
// Every prefilter is exact: it changes the work, never a result.
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <vector>

#include "modemap/hull_distance.hpp"
#include "modemap/map_file.hpp"

namespace modemap {

/// Counters of the vertex-form membership work (ControllerStatistics).
struct HullCounters {
  std::int64_t queries = 0;      // NearestInHull queries on all of a region's vertices
  std::int64_t separated = 0;    // regions proved outside without a query
  std::int64_t corral_hits = 0;  // regions proved inside by their last corral
};

/// The regions' membership data, immutable after construction; its tests do not allocate.
class RegionIndex {
 public:
  using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  /// Enlargement of a halfspace region's vertex box: kBoxMargin of its extent plus
  /// kBoxMarginAbs (relative to the coordinates' size). Large enough for DAQP to certify at load
  /// that the relaxed region lies inside (an infeasibility gap well above its tolerances; the map
  /// format lets the rows be up to 1e-6 off conv(vertices)), small enough to prune as well.
  static constexpr double kBoxMargin = 1e-3;
  static constexpr double kBoxMarginAbs = 1e-6;
  /// Load separators per vertex-form region, from a pool of at most kSeparatorPool points.
  static constexpr int kLoadSeparators = 48;
  static constexpr std::size_t kSeparatorPool = 1 << 15;

  /// x is in region k when its rows hold within `tol` (halfspace form) or
  /// dist(x, conv(vertices)) <= tol (vertex form). With `prefilter`: the certified vertex boxes,
  /// the principal-axes boxes and the load separators; without it no box (every region is tested
  /// row by row or by a query) and no separator.
  RegionIndex(const ModeSequenceMap& map, double tol, bool prefilter);

  int size() const { return static_cast<int>(vertex_form_.size()); }
  int dim() const { return n_; }
  double tol() const { return tol_; }
  bool prefilter() const { return prefilter_; }
  bool vertex_form(int k) const { return vertex_form_[k] != 0; }
  const Eigen::MatrixXd& vertices(int k) const { return map_.sequences[k].vertices; }
  int max_vertices() const { return max_vertices_; }
  int vertex_form_regions() const { return n_vertex_form_; }
  /// Halfspace regions whose vertex box was not certified (tested row by row at every step).
  int unboxed_regions() const { return unboxed_; }
  int load_separators() const { return static_cast<int>(load_sep_h_.size()); }
  /// Bytes held (rows, boxes, axes, separators).
  std::size_t bytes() const {
    return 8 * (rows_A_.size() + rows_b_.size() + box_lo_.size() + box_hi_.size() + axes_.size() +
                axes_lo_.size() + axes_hi_.size() + load_sep_d_.size() + load_sep_h_.size()) +
           4 * (region_start_.size() + sep_start_.size()) + vertex_form_.size();
  }

  /// The vertex box (with prefilter), O(n): true proves x outside region k.
  bool BoxOutside(int k, const Eigen::VectorXd& x) const {
    if (!prefilter_) return false;
    for (int i = 0; i < n_; ++i)
      if (!(x[i] >= box_lo_(k, i) && x[i] <= box_hi_(k, i))) return true;
    return false;
  }
  /// Vertex-form region k with prefilter: the box in the principal axes of its vertices (O(n^2))
  /// or a load separator proves x outside. False otherwise.
  bool AxesOrSeparatorOutside(int k, const Eigen::VectorXd& x) const {
    if (!prefilter_ || !vertex_form_[k]) return false;
    const double* u = axes_.data() + static_cast<std::size_t>(k) * n_ * n_;
    for (int r = 0; r < n_; ++r, u += n_) {
      double p = 0.0;
      for (int i = 0; i < n_; ++i) p += u[i] * x[i];
      if (p < axes_lo_(k, r) || p > axes_hi_(k, r)) return true;
    }
    for (int r = sep_start_[k]; r < sep_start_[k + 1]; ++r) {
      const double* d = load_sep_d_.data() + static_cast<std::size_t>(r) * n_;
      double p = 0.0;
      for (int i = 0; i < n_; ++i) p += d[i] * x[i];
      if (p < load_sep_h_[r] - tol_) return true;
    }
    return false;
  }
  /// Halfspace region k: A x <= b + tol row by row.
  bool RowsHold(int k, const Eigen::VectorXd& x) const {
    for (int row = region_start_[k]; row < region_start_[k + 1]; ++row) {
      const double* a = rows_A_.data() + static_cast<std::size_t>(row) * n_;
      double v = 0.0;
      for (int i = 0; i < n_; ++i) v += a[i] * x[i];
      if (!(v <= rows_b_[row] + tol_)) return false;
    }
    return true;
  }
  /// The load separators of region k: rows of d (unit normals) and offsets h, d.z >= h - tol
  /// on conv(vertices) (for tests).
  int separators_begin(int k) const { return sep_start_[k]; }
  int separators_end(int k) const { return sep_start_[k + 1]; }
  Eigen::VectorXd separator_normal(int r) const { return load_sep_d_.row(r).transpose(); }
  double separator_offset(int r) const { return load_sep_h_[r]; }

 private:
  void BuildVertexForm(int k, const StoredSequence& sq);
  void BuildHalfspaceForm(int k, const StoredSequence& sq);
  void BuildSeparators();

  const ModeSequenceMap& map_;
  int n_;
  double tol_;
  bool prefilter_;
  RowMatrix rows_A_;  // rows of every halfspace region, region k at region_start_[k]
  Eigen::VectorXd rows_b_;
  std::vector<int> region_start_;
  RowMatrix box_lo_, box_hi_;  // per region; +-inf when not certified
  std::vector<char> vertex_form_;
  // Per vertex-form region: rows k n .. k n + n - 1 of axes_ (orthonormal eigenvectors of the
  // vertices' covariance); conv(vertices) projects into [axes_lo_, axes_hi_] on them. In 8-D it
  // prunes about half of what passes the coordinate box (thin, tilted hulls).
  RowMatrix axes_, axes_lo_, axes_hi_;
  // Per vertex-form region (with prefilter), up to kLoadSeparators supporting halfspaces
  // {d.z >= h} of conv(vertices) (unit d, h = min_j d.v_j: exact), rows sep_start_[k] ..
  // sep_start_[k + 1] - 1. They separate it from the other regions' vertices that lie in its
  // box, where the states of those regions are; in 8-D they prove most box survivors outside.
  RowMatrix load_sep_d_;
  std::vector<double> load_sep_h_;
  std::vector<int> sep_start_;
  int n_vertex_form_ = 0, unboxed_ = 0, max_vertices_ = 1;
};

/// What membership queries learn across steps, and their workspace: reserved at construction,
/// so the tests do not allocate. Reset() forgets nothing: the cached certificates stay valid for
/// any state (they are exact), they only save work.
class RegionCache {
 public:
  /// `record_weights` (the kInterval order): every region found to contain x gets the corral
  /// and convex weights of a fresh hull query at x (a function of x and the region only), and
  /// the cached corral is not used for it.
  RegionCache(const RegionIndex& index, bool record_weights);

  /// Bytes held (separators, corrals, weights; the hull workspace estimated as (n + 2) x
  /// (max vertices + n + 2) doubles, twice).
  std::size_t bytes() const {
    std::size_t b = 8 * (sep_d_.size() + sep_h_.size() + weight_w_.size()) +
                    4 * (corral_count_.size() + weight_idx_.size() + weights_count_.size());
    for (const Eigen::MatrixXd& V : corral_V_) b += 8 * V.size() + sizeof(V);
    const std::size_t n = index_.dim(), v = index_.max_vertices();
    return b + 16 * (n + 2) * (v + n + 2);
  }

  /// The cheap exact tests after the box: region k's last separating hyperplane, then
  /// RegionIndex::AxesOrSeparatorOutside. True proves x outside (counted in separated).
  bool SeparatedOutside(int k, const Eigen::VectorXd& x, HullCounters* counters) const {
    if (!index_.vertex_form(k)) return false;
    const int n = index_.dim();
    const double* d = sep_d_.data() + static_cast<std::size_t>(k) * n;
    double dx = 0.0;
    for (int i = 0; i < n; ++i) dx += d[i] * x[i];
    if (dx < sep_h_[k] - index_.tol() || index_.AxesOrSeparatorOutside(k, x)) {
      ++counters->separated;
      return true;
    }
    return false;
  }
  /// The exact test of region k (after the prefilters): its rows, or for a vertex-form region
  /// the corral of its last "inside" answer, then NearestInHull on all its vertices, whose
  /// answer renews the corral or the separating hyperplane. No allocation.
  bool Contains(int k, const Eigen::VectorXd& x, HullCounters* counters);

  /// record_weights: the corral size (0: none, e.g. x outside conv(vertices) of a halfspace
  /// region), indices and weights of region k's last fresh query that found x inside.
  int weights_count(int k) const { return weights_count_[k]; }
  const int* corral(int k) const { return weight_idx_.data() + Offset(k); }
  const double* weights(int k) const { return weight_w_.data() + Offset(k); }

 private:
  std::size_t Offset(int k) const { return static_cast<std::size_t>(k) * (index_.dim() + 1); }
  void RecordWeights(int k);

  const RegionIndex& index_;
  bool record_weights_;
  HullWorkspace hull_ws_;
  // Per vertex-form region, the last separating hyperplane {d.z = h}: unit d, h = min_j d.v_j,
  // so d.x < h - tol proves dist(x, conv(vertices)) > tol (exact whatever d is). From the last
  // query that found a state outside (d = the hull's point nearest x found, minus x,
  // normalized); states of a closed loop move little, so it usually still separates. Starts at
  // d = 0, h = -inf (proves nothing).
  RegionIndex::RowMatrix sep_d_;
  std::vector<double> sep_h_;
  // Per vertex-form region, the corral of its last "inside" answer: at most n + 1 of its
  // vertices whose hull held x within tol. Their hull is inside the region's, so a state within
  // tol of it is inside (exact); the query on n + 1 points is much cheaper than on all of them.
  std::vector<Eigen::MatrixXd> corral_V_;
  std::vector<int> corral_count_;
  std::vector<int> weight_idx_, weights_count_;
  std::vector<double> weight_w_;
};

}  // namespace modemap
