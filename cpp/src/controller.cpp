// Algorithm 1 (see controller.hpp for the contract).
#include "modemap/controller.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <exception>
#include <limits>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>
#include <unordered_map>

#include "modemap/condensing.hpp"
#include "modemap/convex_envelope.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define MODEMAP_PAUSE() _mm_pause()
#else
#define MODEMAP_PAUSE() std::this_thread::yield()
#endif

namespace modemap {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kInf = std::numeric_limits<double>::infinity();

// The kInterval key of a cost known to lie in [lo, hi] (0 <= lo: the costs are sums of squares):
// the geometric mean sqrt(lo hi), the midpoint on the log scale: the upper bounds are often an
// order of magnitude above the costs, and the arithmetic midpoint then ranks by them alone
// (docs/reproduction.md measures both). At least lo (a hi rounded below lo); 0 when lo <= 0.
double IntervalMidpoint(double lo, double hi) {
  if (!(lo > 0.0)) return std::max(lo, 0.0);
  return std::sqrt(lo) * std::sqrt(std::max(hi, lo));  // (no overflow of lo hi)
}

// Where the dual cuts of the kCost and kInterval orders are anchored: each stored vertex moved this share of
// the way to the mean of its region's vertices (any share in [0, 1) gives valid lower bounds; this
// one gave the tightest on held-out humanoid states, docs/reproduction.md).
constexpr double kDualCutAnchor = 0.3;

// Enlargement of a region's vertex box for the membership prefilter: kBoxMargin of its extent
// plus kBoxMarginAbs (relative to the coordinates' size). Large enough for DAQP to certify at
// load that the relaxed region lies inside (an infeasibility gap well above its tolerances; the
// map format lets the rows be up to 1e-6 off conv(vertices)), small enough to prune as well.
constexpr double kBoxMargin = 1e-3;
constexpr double kBoxMarginAbs = 1e-6;
// QPs solved by Prewarm() at the predicted state: the shifted sequence and one candidate.
constexpr int kPrewarmQps = 2;
// Load-time separators (BuildSeparators): per vertex-form region at most this many, from a pool
// of at most kSeparatorPool points.
constexpr int kLoadSeparators = 48;
constexpr std::size_t kSeparatorPool = 1 << 15;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// Bound pruning and shifted first: a task whose bound is >= this can neither win nor tie against
// a solved task of cost `best` (ControllerSettings::kPruneMargin).
double PruneThreshold(double best) {
  return best + ControllerSettings::kPruneMargin * (1.0 + std::abs(best));
}

std::uint64_t HashSequence(const int* z, int n) {
  std::uint64_t h = 1469598103934665603ull;
  for (int i = 0; i < n; ++i) {
    h ^= static_cast<std::uint32_t>(z[i]);
    h *= 1099511628211ull;
  }
  return h;
}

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

const char* CandidateOrderName(CandidateOrder order) {
  switch (order) {
    case CandidateOrder::kMap:
      return "map";
    case CandidateOrder::kCost:
      return "cost";
    case CandidateOrder::kInterval:
      return "interval";
  }
  return "unknown";
}

CandidateOrder ParseCandidateOrder(const std::string& name) {
  if (name == "map") return CandidateOrder::kMap;
  if (name == "cost") return CandidateOrder::kCost;
  if (name == "interval") return CandidateOrder::kInterval;
  throw std::invalid_argument("unknown candidate order '" + name +
                              "' (expected 'map', 'cost' or 'interval')");
}

const char* FallbackName(Fallback fallback) {
  switch (fallback) {
    case Fallback::kNone:
      return "none";
    case Fallback::kShiftedPlan:
      return "shifted_plan";
    case Fallback::kLqr:
      return "lqr";
    case Fallback::kSafeDefault:
      return "safe_default";
  }
  return "unknown";
}

void ControllerSettings::Validate(int m) const {
  if (max_qps < 0) throw std::invalid_argument("ControllerSettings.max_qps must be >= 0 (0 = all)");
  if (threads < 1 || threads > 64)
    throw std::invalid_argument("ControllerSettings.threads must be in [1, 64]");
  if (!(time_budget_s >= 0.0) || !std::isfinite(time_budget_s))
    throw std::invalid_argument(
        "ControllerSettings.time_budget_s must be finite and >= 0 (0 = none)");
  if (!(membership_tol >= 0.0) || !std::isfinite(membership_tol))
    throw std::invalid_argument("ControllerSettings.membership_tol must be finite and >= 0");
  if (!(terminal_tol >= 0.0) || !std::isfinite(terminal_tol))
    throw std::invalid_argument("ControllerSettings.terminal_tol must be finite and >= 0");
  if (!(worker_spin_s >= 0.0 && worker_spin_s <= 0.1))
    throw std::invalid_argument("ControllerSettings.worker_spin_s must be in [0, 0.1] seconds");
  if (candidate_order != CandidateOrder::kMap && candidate_order != CandidateOrder::kCost &&
      candidate_order != CandidateOrder::kInterval)
    throw std::invalid_argument("ControllerSettings.candidate_order must be kMap, kCost or kInterval");
  if (!(workspace_memory_mb > 0.0) || !std::isfinite(workspace_memory_mb))
    throw std::invalid_argument("ControllerSettings.workspace_memory_mb must be positive and finite");
  if (shifted_cache_size < 1)
    throw std::invalid_argument("ControllerSettings.shifted_cache_size must be >= 1");
  if (safe_input.size() != 0 && safe_input.size() != m)
    throw std::invalid_argument("ControllerSettings.safe_input must be empty or have size m = " +
                                std::to_string(m));
  if (safe_input.size() != 0 && !safe_input.allFinite())
    throw std::invalid_argument("ControllerSettings.safe_input must be finite");
  qp.Validate();
}

struct Controller::Impl {
  const ModeSequenceMap& map;
  const ControllerSettings& settings;
  int n, m, N;

  // A prepared QP: the solver workspace; the unconstrained minimum of its cost (CondensedQp: K, S,
  // s, r, T, t) gives the bound J(x) and the tightness test T x <= t.
  struct Prepared {
    std::unique_ptr<QpWorkspace> ws;
    int owner_region = -1;  // a stored sequence's first region in map order; -1: not stored
    // The bound of the QP's cost at x: J_z(x), the unconstrained minimum; with dual cuts (the
    // kCost and kInterval orders keep them: DualCut at the anchors of the sequence's stored
    // vertices, ComputeVertexData) J_z(x) plus the largest cut a'x - b above 0 (each is a lower
    // bound, condensing.hpp). `below` only saves
    // work: when J_z(x) >= below, the cuts (which only raise it) are not evaluated, so
    // Bound(x, below) < below exactly when Bound(x) < below.
    double Bound(const Eigen::VectorXd& x, double below = kInf) const {
      const double j = ws->qp().MinimumCost(x);
      if (cut_b.size() == 0 || !(j < below)) return j;
      const Eigen::Index n = x.size();
      double gain = 0.0;
      const double* a = cut_a.data();
      for (Eigen::Index r = 0; r < cut_b.size(); ++r, a += n) {
        double v = -cut_b[r];
        for (Eigen::Index i = 0; i < n; ++i) v += a[i] * x[i];
        if (v > gain) gain = v;  // (a NaN never raises it)
      }
      return j + gain;
    }
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> cut_a;  // cuts x n
    Eigen::VectorXd cut_b;
    // T x <= t + tol, the row that failed last time first (states of a closed loop move little,
    // so it usually fails again: an O(n) answer "loose"; the result never depends on it).
    bool Tight(const Eigen::VectorXd& x, double tol) const {
      const Eigen::Index n = x.size();
      const CondensedQp::RowMatrix& T = ws->qp().T;
      const Eigen::VectorXd& t = ws->qp().t;
      auto row_holds = [&](Eigen::Index row) {
        const double* a = T.data() + row * n;
        double v = 0.0;
        for (Eigen::Index i = 0; i < n; ++i) v += a[i] * x[i];
        return v <= t[row] + tol;
      };
      if (last_failed >= 0 && !row_holds(last_failed)) return false;
      for (Eigen::Index row = 0; row < T.rows(); ++row) {
        if (row != last_failed && !row_holds(row)) {
          last_failed = row;
          return false;
        }
      }
      return true;
    }
    mutable Eigen::Index last_failed = -1;  // see Tight
    const std::vector<int>& z() const { return ws->qp().z; }
  };

  // Prepared QPs: one per distinct stored sequence (stored_qp[k] is shared by every region k of
  // that sequence; owner[k] = the first region of it in map order), permanent extras (shifts
  // prepared at load) and a FIFO cache of shifted sequences condensed online.
  std::vector<std::unique_ptr<Prepared>> owned;
  std::vector<Prepared*> stored_qp;
  std::vector<int> owner;
  std::vector<std::unique_ptr<Prepared>> cache;
  int cache_next = 0;
  std::unordered_multimap<std::uint64_t, Prepared*> index;
  int n_extra = 0;
  int distinct = 0;  // distinct stored sequences
  int unboxed = 0;   // regions whose vertex box was not proved to contain them (no prefilter)
  double workspace_bytes = 0.0;
  int shifts_not_prepared = 0;

  // Regions for membership: rows of all D_z (row-major), offsets per region, vertex boxes.
  // A vertex-form region (no rows, conv(vertices)) is tested by NearestInHull in hull_ws,
  // reserved at load for the largest vertex count (Membership does not allocate).
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> regions_A;
  Eigen::VectorXd regions_b;
  std::vector<int> region_start;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> box_lo, box_hi;
  std::vector<char> vertex_form;  // per region
  int n_vertex_form = 0;
  mutable HullWorkspace hull_ws;
  mutable std::int64_t hull_queries = 0;
  // Per vertex-form region, the last separating hyperplane {d.z = h}: unit d, h = min_j d.v_j,
  // so d.x < h - tol proves dist(x, conv(vertices)) > tol (a certificate, exact whatever d is).
  // Taken from the last query that found x outside (d = the hull's point nearest x found, minus
  // x, normalized); states of a closed loop move little, so it usually still separates. Starts
  // at d = 0, h = -inf (proves nothing). Changes no result, only the work.
  mutable Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> sep_d;
  mutable std::vector<double> sep_h;
  mutable std::int64_t hull_separated = 0;
  // Per vertex-form region, the corral of its last "inside" answer: at most n + 1 of its
  // vertices (rows 0 .. corral_count[k] - 1 of corral_V[k]) whose hull held x within tol. Their
  // hull is inside the region's, so a state within tol of it is inside (exact); a closed loop's
  // next state usually is, and the query on n + 1 points is much cheaper than on all of them.
  mutable std::vector<Eigen::MatrixXd> corral_V;
  mutable std::vector<int> corral_count;
  mutable std::int64_t hull_corral_hits = 0;
  // Per vertex-form region, a second exact box in the principal axes of its vertices (rows
  // k n .. k n + n - 1 of axes: orthonormal eigenvectors of the vertices' covariance; the
  // projections of conv(vertices) on them lie in [axes_lo, axes_hi]). In 8-D it prunes about
  // half of what passes the coordinate box (thin, tilted hulls).
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> axes, axes_lo, axes_hi;
  // Per vertex-form region (with membership_prefilter), up to kLoadSeparators supporting
  // halfspaces {d.z >= h} of conv(vertices) (unit d, h = min_j d.v_j: exact, as sep_d), found at
  // load (BuildSeparators): rows sep_start[k] .. sep_start[k + 1] - 1 of load_sep_d / load_sep_h.
  // They separate it from the other regions' vertices that lie in its box, where the states of
  // those regions are; in 8-D they prove most of the box survivors outside without a query.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> load_sep_d;
  std::vector<double> load_sep_h;
  std::vector<int> sep_start;
  // kInterval only: per region, the QP cost of its sequence at each stored vertex (+inf where that
  // QP is not solved), computed at load; and, per region found to contain x this step, the corral
  // S and convex weights w of its fresh hull query at x (x = sum_i w_i v_i up to tol) and the
  // upper bound U_z(x): sum_i w_i vertex_cost[S_i], or the convex envelope of the vertex costs at
  // x when the order decides which QPs run (J_z is convex on X_f^z).
  std::vector<Eigen::VectorXd> vertex_cost;
  mutable std::vector<double> cand_upper;
  mutable EnvelopeWorkspace env_ws;
  mutable std::vector<int> cand_corral, cand_corral_n;  // per region: its last inside corral
  mutable std::vector<double> cand_corral_w;
  bool interval_order = false;

  // Step state.
  StepResult result;
  std::vector<int> candidates;          // distinct candidates (owner indices), then ordered
  std::vector<int> regions_in;          // scratch of Membership()
  std::vector<std::uint32_t> seen;      // per region: stamp of the last step that listed it
  std::vector<std::uint32_t> surv_stamp;  // per region: stamp when it passed BoxOutside (lazy)
  std::vector<std::uint32_t> sep_stamp;   // ... and SeparatedOutside (SeparatedSurvivors)
  std::vector<std::vector<int>> regions_of;  // per owner region: its sequence's regions, map order
  std::uint32_t stamp = 0;
  struct OrderKey {
    bool loose;  // the unconstrained minimizer is infeasible: the bound is below the cost
    double bound;
    int index;
    bool operator<(const OrderKey& o) const {
      if (loose != o.loose) return !loose;
      if (bound != o.bound) return bound < o.bound;
      return index < o.index;
    }
  };
  std::vector<OrderKey> order_buf;
  std::vector<double> cand_bound;       // per region index (valid for this step's candidates)
  Eigen::VectorXd prewarm_x;
  std::vector<int> prewarm_regions;
  std::vector<int> shift_buf;
  Eigen::VectorXd x_buf;
  bool have_plan = false;
  std::vector<int> plan_z;
  Eigen::VectorXd plan_u;
  int plan_remaining = 0;
  Eigen::VectorXd safe_input;
  bool force_failure = false;

  // Tasks of the current step.
  std::vector<Prepared*> task_ws;
  std::vector<int> task_index;
  std::vector<QpStatus> task_status;
  std::vector<double> task_cost, task_time, task_bound;
  std::vector<char> task_pruned;
  std::unique_ptr<std::atomic<std::uint32_t>[]> task_done;  // == run_token: finished
  std::uint32_t run_token = 0;  // written before the tasks are published
  int n_tasks = 0;
  int first_task = 0;  // tasks before it were run before membership (the shifted sequence)
  std::atomic<int> published_tasks{0};
  std::atomic<bool> publishing{false};  // overlapped membership: more tasks may be published
  // Overlapped membership (ControllerSettings::overlap_membership) in this step: the lazy scan
  // calls PublishCandidates() whenever its candidate list has grown by final entries.
  bool overlapping = false;
  // report_after_command: the report work the last step left (FinishReport).
  enum PendingReport { kNoReport, kReportProof, kReportScan };
  PendingReport pending_report = kNoReport;
  const Prepared* report_shifted = nullptr;
  double report_below = kInf;
  // The task list being built (BeginTaskList, AppendCandidates).
  const Prepared* list_shifted = nullptr;
  int list_limit = 0;
  std::size_t listed_candidates = 0;  // candidates[0, listed_candidates) were considered
  Clock::time_point step_start;
  double budget_s = 0.0;

  // Worker pool. claim = (generation << 32) | next task index.
  std::vector<std::thread> workers;
  std::atomic<std::uint64_t> claim{0};
  std::atomic<int> done{0};
  std::atomic<bool> stop{false};
  std::atomic<int> sleepers{0};
  std::atomic<std::uint32_t> wake{0};  // bumped by Prewarm(): sleeping workers start spinning
  std::mutex mu;
  std::condition_variable cv;
  std::uint32_t generation = 0;

  // Statistics.
  ControllerStatistics stats;
  std::vector<double> latencies;
  int latency_next = 0, latency_count = 0;

  Impl(const ModeSequenceMap& mp, const ControllerSettings& s)
      : map(mp), settings(s), n(mp.n), m(mp.m), N(mp.horizon) {}

  // Estimated memory of the prepared QP of z: condensed matrices (G, E, T, H, F, ...), the
  // solver's copies (DAQP: M = G R^-1, bounds, factors; OSQP: the KKT system, about twice).
  double EstimateBytes(const int* z) const {
    double rows = map.terminal_set.rows(), nu = static_cast<double>(N) * m;
    for (int t = 0; t < N; ++t) rows += map.modes[z[t]].domain.rows();
    double doubles = 2.0 * rows * nu + 2.0 * rows * n + 3.0 * nu * nu + 2.0 * nu * n + 8.0 * rows +
                     n * n;
    if (settings.backend == QpBackend::kOsqp) doubles *= 2.0;
    return 8.0 * doubles + 1024.0;
  }

  std::unique_ptr<Prepared> Prepare(const std::vector<int>& z) {
    auto qp = std::make_shared<CondensedQp>(Condense(map, z));
    auto p = std::make_unique<Prepared>();
    p->ws = MakeQpWorkspace(settings.backend, std::move(qp), settings.qp);
    return p;
  }

  Prepared* Find(const int* z) const {
    auto range = index.equal_range(HashSequence(z, N));
    for (auto it = range.first; it != range.second; ++it) {
      if (std::equal(z, z + N, it->second->z().begin())) return it->second;
    }
    return nullptr;
  }

  void AddIndex(Prepared* p) { index.emplace(HashSequence(p->z().data(), N), p); }

  void RemoveIndex(Prepared* ws) {
    auto range = index.equal_range(HashSequence(ws->z().data(), N));
    for (auto it = range.first; it != range.second; ++it) {
      if (it->second == ws) {
        index.erase(it);
        return;
      }
    }
  }

  // The workspace of sequence z, condensing and caching it when unknown (allocates only then).
  Prepared* Lookup(const int* z) {
    if (Prepared* ws = Find(z)) return ws;
    ++stats.shifted_condensed_online;
    workspace_bytes += EstimateBytes(z);
    std::vector<int> zv(z, z + N);
    auto ws = Prepare(zv);
    if (static_cast<int>(cache.size()) < settings.shifted_cache_size) {
      cache.push_back(std::move(ws));
      AddIndex(cache.back().get());
      return cache.back().get();
    }
    RemoveIndex(cache[cache_next].get());
    workspace_bytes -= EstimateBytes(cache[cache_next]->z().data());
    cache[cache_next] = std::move(ws);
    Prepared* out = cache[cache_next].get();
    AddIndex(out);
    cache_next = (cache_next + 1) % settings.shifted_cache_size;
    return out;
  }

  void Build() {
    const int nseq = static_cast<int>(map.sequences.size());
    stored_qp.assign(nseq, nullptr);
    owner.assign(nseq, 0);
    std::unordered_map<const Prepared*, int> first_region;
    for (int k = 0; k < nseq; ++k) {
      Prepared* p = Find(map.sequences[k].modes.data());
      if (!p) {
        owned.push_back(Prepare(map.sequences[k].modes));
        workspace_bytes += EstimateBytes(map.sequences[k].modes.data());
        p = owned.back().get();
        AddIndex(p);
        first_region[p] = k;
      }
      stored_qp[k] = p;
      owner[k] = first_region[p];
      p->owner_region = owner[k];
    }
    distinct = static_cast<int>(owned.size());
    if (settings.prepare_shifts) {
      // Breadth first: shift^1 of every stored sequence, then shift^2, ... within the budget.
      const double budget = settings.workspace_memory_mb * 1e6;
      std::vector<int> z(N);
      const std::size_t distinct = owned.size();
      for (int step = 1; step <= N; ++step) {
        for (std::size_t k = 0; k < distinct; ++k) {
          const std::vector<int>& zk = owned[k]->z();
          for (int t = 0; t < N; ++t) z[t] = t + step < N ? zk[t + step] : 0;
          if (Find(z.data())) continue;
          const double bytes = EstimateBytes(z.data());
          if (workspace_bytes + bytes > budget) {
            ++shifts_not_prepared;
            continue;
          }
          owned.push_back(Prepare(z));
          AddIndex(owned.back().get());
          workspace_bytes += bytes;
          ++n_extra;
        }
      }
    }
    cache.reserve(settings.shifted_cache_size);
    int total_rows = 0;
    region_start.reserve(nseq + 1);
    for (const auto& s : map.sequences) {
      region_start.push_back(total_rows);
      total_rows += s.region.rows();
    }
    region_start.push_back(total_rows);
    regions_A.resize(total_rows, n);
    regions_b.resize(total_rows);
    box_lo.resize(nseq, n);
    box_hi.resize(nseq, n);
    vertex_form.assign(nseq, 0);
    axes = decltype(axes)::Zero(static_cast<Eigen::Index>(nseq) * n, n);
    axes_lo = decltype(axes_lo)::Constant(nseq, n, -kInf);
    axes_hi = decltype(axes_hi)::Constant(nseq, n, kInf);
    int max_vertices = 1;
    interval_order = settings.candidate_order == CandidateOrder::kInterval;
    for (int k = 0; k < nseq; ++k) {
      const StoredSequence& sq = map.sequences[k];
      if (interval_order) max_vertices = std::max(max_vertices, static_cast<int>(sq.vertices.rows()));
      if (sq.vertex_form()) {
        // conv(vertices) lies in the vertex box exactly; its tol-neighbourhood (Euclidean) in
        // the box relaxed by tol. No certificate needed.
        vertex_form[k] = 1;
        ++n_vertex_form;
        max_vertices = std::max(max_vertices, static_cast<int>(sq.vertices.rows()));
        for (int i = 0; i < n; ++i) {
          box_lo(k, i) = sq.vertices.col(i).minCoeff() - settings.membership_tol;
          box_hi(k, i) = sq.vertices.col(i).maxCoeff() + settings.membership_tol;
        }
        const Eigen::MatrixXd centered = sq.vertices.rowwise() - sq.vertices.colwise().mean();
        Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(centered.transpose() * centered);
        if (es.info() == Eigen::Success) {
          const Eigen::MatrixXd U = es.eigenvectors().transpose();  // rows: unit axes
          const Eigen::MatrixXd proj = sq.vertices * U.transpose();  // count x n
          axes.middleRows(static_cast<Eigen::Index>(k) * n, n) = U;
          axes_lo.row(k) = proj.colwise().minCoeff().array() - settings.membership_tol;
          axes_hi.row(k) = proj.colwise().maxCoeff().array() + settings.membership_tol;
        }
        continue;
      }
      regions_A.middleRows(region_start[k], sq.region.rows()) = sq.region.A;
      regions_b.segment(region_start[k], sq.region.rows()) = sq.region.b;
      for (int i = 0; i < n; ++i) {
        double lo = sq.vertices.rows() ? sq.vertices.col(i).minCoeff() : -kInf;
        double hi = sq.vertices.rows() ? sq.vertices.col(i).maxCoeff() : kInf;
        double margin =
            kBoxMargin * (hi - lo) + kBoxMarginAbs * (1.0 + std::max(std::abs(lo), std::abs(hi)));
        box_lo(k, i) = lo - margin;
        box_hi(k, i) = hi + margin;
      }
      // The map format says a region is conv(vertices); trust the box only where it is proved
      // to contain the relaxed region (else this region is always tested row by row).
      bool holds = settings.membership_prefilter;
      for (int i = 0; i < n && holds; ++i) {
        holds = BoxSideHolds(sq.region, settings.membership_tol, i, box_hi(k, i), 1.0) &&
                BoxSideHolds(sq.region, settings.membership_tol, i, box_lo(k, i), -1.0);
      }
      if (!holds) {
        box_lo.row(k).setConstant(-kInf);
        box_hi.row(k).setConstant(kInf);
        ++unboxed;
      }
    }
    hull_ws.Reserve(n, max_vertices);
    if (interval_order) {
      env_ws.Reserve(n, max_vertices);
      cand_corral.assign(static_cast<std::size_t>(nseq) * (n + 1), 0);
      cand_corral_w.assign(static_cast<std::size_t>(nseq) * (n + 1), 0.0);
      cand_corral_n.assign(nseq, 0);
    }
    sep_d = decltype(sep_d)::Zero(nseq, n);
    sep_h.assign(nseq, -kInf);
    BuildSeparators();
    corral_V.assign(nseq, Eigen::MatrixXd());
    corral_count.assign(nseq, 0);
    for (int k = 0; k < nseq; ++k)
      if (vertex_form[k]) corral_V[k].setZero(n + 1, n);
    candidates.reserve(nseq);
    regions_in.reserve(nseq);
    prewarm_regions.reserve(nseq);
    seen.assign(nseq, 0);
    surv_stamp.assign(nseq, 0);
    sep_stamp.assign(nseq, 0);
    regions_of.assign(nseq, {});
    for (int k = 0; k < nseq; ++k) regions_of[owner[k]].push_back(k);
    if (interval_order || settings.candidate_order == CandidateOrder::kCost)
      ComputeVertexData(/*costs=*/interval_order);
    order_buf.reserve(nseq);
    cand_bound.assign(nseq, 0.0);
    prewarm_x = Eigen::VectorXd::Zero(n);
    shift_buf.assign(N, 0);
    x_buf = Eigen::VectorXd::Zero(n);
    plan_z.assign(N, 0);
    plan_u = Eigen::VectorXd::Zero(N * m);
    safe_input = settings.safe_input.size() ? settings.safe_input : Eigen::VectorXd::Zero(m);
    const int cap = nseq + 1;
    task_ws.assign(cap, nullptr);
    task_index.assign(cap, 0);
    task_status.assign(cap, QpStatus::kNotSolved);
    task_cost.assign(cap, kInf);
    task_time.assign(cap, 0.0);
    task_bound.assign(cap, 0.0);
    task_pruned.assign(cap, 0);
    task_done.reset(new std::atomic<std::uint32_t>[cap]);
    for (int i = 0; i < cap; ++i) task_done[i].store(0);
    result.u = Eigen::VectorXd::Zero(m);
    result.sequence.reserve(N);
    result.qp_times_s.reserve(cap);
    result.qp_statuses.reserve(cap);
    result.qp_costs.reserve(cap);
    result.qp_indices.reserve(cap);
    result.qp_bounds.reserve(cap);
    latencies.assign(ControllerSettings::kLatencyWindow, 0.0);
    for (int t = 1; t < settings.threads; ++t) workers.emplace_back([this] { WorkerLoop(); });
  }

  ~Impl() {
    stop.store(true);
    { std::lock_guard<std::mutex> lock(mu); }
    cv.notify_all();
    for (auto& t : workers) t.join();
  }

  int PrepareCount() const { return static_cast<int>(owned.size() + cache.size()); }

  // kInterval: the QP of every region's sequence at each of its vertices (`costs`); kInterval and
  // kCost: the sequence's dual cuts (Prepared::Bound), its lower bound
  // J_z(x) + max(0, max_v a_v'x - b_v), from the multipliers of the QP at an anchor of each
  // vertex v, v + kDualCutAnchor (mean - v) (inside the region: a vertex lies on the boundary of
  // X_f^z, where the multipliers are not unique and those a solver returns bound the interior
  // poorly), exact at the anchors. By DAQP, on `threads` threads (a sequence's regions on one
  // thread, in a fixed order: the results are a function of the map and the QP settings only).
  void ComputeVertexData(bool costs) {
    const int nseq = static_cast<int>(map.sequences.size());
    vertex_cost.assign(nseq, Eigen::VectorXd());
    if (costs) cand_upper.assign(nseq, kInf);
    const int T = settings.threads;
    std::exception_ptr error;
    std::mutex error_mu;
    auto work = [&](int t) {
      try {
        for (int o = t; o < nseq; o += T) {
          if (owner[o] != o) continue;  // o is not the first region of its sequence
          // A DAQP workspace of its own, whatever the backend: exact (active set) and
          // deterministic costs (OSQP's are tolerance-limited, its adaptation timed), and the
          // controller's workspaces keep their state.
          const std::unique_ptr<QpWorkspace> own =
              MakeQpWorkspace(QpBackend::kDaqp, stored_qp[o]->ws->shared_qp(), settings.qp);
          QpWorkspace* ws = own.get();
          const CondensedQp& qp = ws->qp();
          const Eigen::LLT<Eigen::MatrixXd> llt(qp.H);  // positive definite: Condense checked
          std::vector<double> cuts;                     // rows (a', b), n + 1 each
          Eigen::VectorXd a(n);
          double b = 0.0;
          for (int k : regions_of[o]) {
            const Eigen::MatrixXd& V = map.sequences[k].vertices;
            Eigen::VectorXd& c = vertex_cost[k];
            if (costs) c.resize(V.rows());
            const Eigen::VectorXd mean = V.colwise().mean().transpose();
            // Nearest-neighbour chain through the vertices: each QP warm-starts from a nearby
            // one's active set (the order changes only the work, up to the solver's rounding).
            std::vector<char> done(V.rows(), 0);
            Eigen::Index j = 0;
            for (Eigen::Index count = 0; count < V.rows(); ++count) {
              done[j] = 1;
              const Eigen::VectorXd v = V.row(j).transpose();
              if (costs) c[j] = ws->Solve(v) == QpStatus::kSolved ? ws->cost() : kInf;
              // The dual cut of the multipliers at this vertex's anchor (none where u* is
              // feasible there: the cut would be 0, below J_z itself).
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
          const Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic,
                                               Eigen::RowMajor>>
              rows(cuts.data(), static_cast<Eigen::Index>(cuts.size()) / (n + 1), n + 1);
          stored_qp[o]->cut_a = rows.leftCols(n);
          stored_qp[o]->cut_b = rows.col(n);
        }
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mu);
        if (!error) error = std::current_exception();
      }
    };
    std::vector<std::thread> pool;
    for (int t = 1; t < T; ++t) pool.emplace_back(work, t);
    work(0);
    for (auto& th : pool) th.join();
    if (error) std::rethrow_exception(error);
  }

  // kInterval: keeps the corral of the hull query that just found x inside region k (hull_ws)
  // and returns its value sum_i w_i J_z(v_i), an upper bound of the cost.
  double UpperFromCorral(int k) const {
    const std::vector<int>& S = hull_ws.corral();
    const int count = static_cast<int>(std::min<std::size_t>(S.size(), n + 1));
    int* idx = cand_corral.data() + static_cast<std::size_t>(k) * (n + 1);
    double* w = cand_corral_w.data() + static_cast<std::size_t>(k) * (n + 1);
    double u = 0.0;
    for (int i = 0; i < count; ++i) {
      idx[i] = S[i];
      w[i] = hull_ws.weight(i);
      u += w[i] * vertex_cost[k][S[i]];
    }
    cand_corral_n[k] = count;
    return std::isfinite(u) ? u : kInf;
  }
  // kInterval: the tightest such bound, the convex envelope of the vertex costs at x (a simplex
  // from the kept corral, convex_envelope.hpp).
  double UpperByEnvelope(int k, const Eigen::VectorXd& x) const {
    const std::size_t at = static_cast<std::size_t>(k) * (n + 1);
    return ConvexEnvelopeAt(map.sequences[k].vertices, vertex_cost[k], x, cand_corral.data() + at,
                            cand_corral_w.data() + at, cand_corral_n[k],
                            kEnvelopePivotsPerRow * (n + 1), env_ws);
  }

  // Regions (map order) that contain x, into `out` (no allocation: reserved): the rows
  // A x <= b + tol of a halfspace region, dist(x, conv(vertices)) <= tol of a vertex-form one.
  // With a finite `below`, only the regions whose sequence has J_z(x) < below are tested.
  void Membership(const Eigen::VectorXd& x, std::vector<int>* out, double below = kInf) const {
    out->clear();
    const int nseq = static_cast<int>(map.sequences.size());
    for (int k = 0; k < nseq; ++k) {
      if (WarmExpired()) break;
      if (BoxOutside(k, x)) continue;
      if (below < kInf && !(stored_qp[k]->Bound(x, below) < below)) continue;
      if (!SeparatedOutside(k, x) && FullContains(k, x)) out->push_back(k);
    }
  }

  // Whether any region contains x (exact; stops at the first), after a membership scan with
  // bound `tested_below` found none: the regions whose sequence has J_z(x) < tested_below were
  // tested then and are skipped. The region that answered last time is tried first (a closed
  // loop's states move little); the answer never depends on it.
  bool AnyContaining(const Eigen::VectorXd& x, double tested_below) const {
    const int nseq = static_cast<int>(map.sequences.size());
    auto contains = [&](int k) {
      if (BoxOutside(k, x) || stored_qp[k]->Bound(x, tested_below) < tested_below ||
          SeparatedOutside(k, x) || !FullContains(k, x))
        return false;
      last_any = k;
      return true;
    };
    if (last_any >= 0 && last_any < nseq && contains(last_any)) return true;
    for (int k = 0; k < nseq && !WarmExpired(); ++k)
      if (k != last_any && contains(k)) return true;
    return false;
  }
  mutable int last_any = -1;  // see AnyContaining

  // Prewarm's budget: the membership scans stop when it is spent (Step never sets it).
  bool warm_budget = false;
  Clock::time_point warm_deadline;
  bool WarmExpired() const { return warm_budget && Clock::now() >= warm_deadline; }

  // The cheap exact prefilters of region k: true proves x outside it. BoxOutside, then
  // SeparatedOutside (the scans test a sequence's bound in between: it is cheaper).
  bool CheapOutside(int k, const Eigen::VectorXd& x) const {
    return BoxOutside(k, x) || SeparatedOutside(k, x);
  }
  // The vertex box (with membership_prefilter), O(n).
  bool BoxOutside(int k, const Eigen::VectorXd& x) const {
    if (settings.membership_prefilter) {
      for (int i = 0; i < n; ++i)
        if (!(x[i] >= box_lo(k, i) && x[i] <= box_hi(k, i))) return true;
    }
    return false;
  }
  // For a vertex-form region: its last separating hyperplane; with membership_prefilter also the
  // box in the principal axes of its vertices and its load separators.
  bool SeparatedOutside(int k, const Eigen::VectorXd& x) const {
    if (!vertex_form[k]) return false;
    const double tol = settings.membership_tol;
    const double* d = sep_d.data() + static_cast<std::size_t>(k) * n;
    double dx = 0.0;
    for (int i = 0; i < n; ++i) dx += d[i] * x[i];
    if (dx < sep_h[k] - tol) {
      ++hull_separated;
      return true;
    }
    if (settings.membership_prefilter) {  // the principal-axes box, the load-time separators
      const double* u = axes.data() + static_cast<std::size_t>(k) * n * n;
      for (int r = 0; r < n; ++r, u += n) {
        double p = 0.0;
        for (int i = 0; i < n; ++i) p += u[i] * x[i];
        if (p < axes_lo(k, r) || p > axes_hi(k, r)) {
          ++hull_separated;
          return true;
        }
      }
      for (int r = sep_start[k]; r < sep_start[k + 1]; ++r) {
        const double* dr = load_sep_d.data() + static_cast<std::size_t>(r) * n;
        double p = 0.0;
        for (int i = 0; i < n; ++i) p += dr[i] * x[i];
        if (p < load_sep_h[r] - tol) {
          ++hull_separated;
          return true;
        }
      }
    }
    return false;
  }

  // The load-time separators (load_sep_d): for each vertex-form region, the pool points (every
  // stored vertex of the other vertex-form regions and their means; at most kSeparatorPool,
  // evenly strided) in its box and outside its hull are separated one by one: a membership
  // query at the next unseparated one (in a seeded shuffled order) gives a halfspace, which
  // also separates others; up to kLoadSeparators per region, 2 kLoadSeparators queries.
  void BuildSeparators() {
    const int nseq = static_cast<int>(map.sequences.size());
    sep_start.assign(nseq + 1, 0);
    if (!settings.membership_prefilter || n_vertex_form == 0) return;
    std::size_t total = 0;
    for (int k = 0; k < nseq; ++k)
      if (vertex_form[k]) total += map.sequences[k].vertices.rows() + 1;
    const std::size_t stride = (total + kSeparatorPool - 1) / kSeparatorPool;
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> pool(
        static_cast<Eigen::Index>(std::min<std::size_t>(total, kSeparatorPool)), n);
    std::vector<int> pool_owner;
    pool_owner.reserve(pool.rows());
    std::size_t at = 0;
    auto take = [&](const Eigen::Ref<const Eigen::RowVectorXd>& v, int k) {
      if (at++ % stride != 0 || static_cast<Eigen::Index>(pool_owner.size()) >= pool.rows())
        return;
      pool.row(static_cast<Eigen::Index>(pool_owner.size())) = v;
      pool_owner.push_back(k);
    };
    for (int k = 0; k < nseq; ++k) {
      if (!vertex_form[k]) continue;
      const Eigen::MatrixXd& V = map.sequences[k].vertices;
      for (Eigen::Index j = 0; j < V.rows(); ++j) take(V.row(j), k);
      take(V.colwise().mean(), k);
    }
    const double tol = settings.membership_tol;
    std::vector<double> d_rows, h_rows;
    std::vector<int> alive;
    Eigen::VectorXd p(n), d(n);
    for (int k = 0; k < nseq; ++k) {
      sep_start[k] = static_cast<int>(h_rows.size());
      if (!vertex_form[k]) continue;
      const Eigen::MatrixXd& V = map.sequences[k].vertices;
      alive.clear();
      for (int i = 0; i < static_cast<int>(pool_owner.size()); ++i) {
        if (pool_owner[i] == k) continue;
        bool in_box = true;
        for (int c = 0; c < n && in_box; ++c)
          in_box = pool(i, c) >= box_lo(k, c) && pool(i, c) <= box_hi(k, c);
        if (in_box) alive.push_back(i);
      }
      std::mt19937 rng(static_cast<std::uint32_t>(k) + 1u);
      std::shuffle(alive.begin(), alive.end(), rng);
      int found = 0, queries = 0;
      for (std::size_t next = 0; next < alive.size() && found < kLoadSeparators &&
                                 queries < 2 * kLoadSeparators;) {
        const int i = alive[next++];
        if (i < 0) continue;  // separated already
        p = pool.row(i).transpose();
        ++queries;
        if (NearestInHull(V, p, tol, /*nearest=*/true, hull_ws).inside) continue;
        const double norm = hull_ws.y.norm();
        if (!(norm > 0.0) || !std::isfinite(norm)) continue;
        d = hull_ws.y / norm;
        const double h = (V * d).minCoeff();
        if (!std::isfinite(h)) continue;
        for (int c = 0; c < n; ++c) d_rows.push_back(d[c]);
        h_rows.push_back(h);
        ++found;
        for (std::size_t j = next; j < alive.size(); ++j)
          if (alive[j] >= 0 && pool.row(alive[j]).dot(d) < h - tol) alive[j] = -1;
      }
    }
    sep_start[nseq] = static_cast<int>(h_rows.size());
    using RowMajorMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    load_sep_d = Eigen::Map<const RowMajorMatrix>(d_rows.data(),
                                                  static_cast<Eigen::Index>(h_rows.size()), n);
    load_sep_h = std::move(h_rows);
  }

  // The exact test of region k (after CheapOutside): its rows, or for a vertex-form region
  // dist(x, conv(vertices)) <= tol by the corral of its last "inside" answer, then NearestInHull
  // (membership query) on all its vertices, whose answer renews the corral or the separating
  // hyperplane. No allocation.
  bool FullContains(int k, const Eigen::VectorXd& x) const {
    const double tol = settings.membership_tol;
    if (!vertex_form[k]) {
      for (int row = region_start[k]; row < region_start[k + 1]; ++row) {
        const double* a = regions_A.data() + static_cast<std::size_t>(row) * n;
        double v = 0.0;
        for (int i = 0; i < n; ++i) v += a[i] * x[i];
        if (!(v <= regions_b[row] + tol)) return false;
      }
      if (interval_order) {
        const Eigen::MatrixXd& V = map.sequences[k].vertices;
        cand_corral_n[k] = 0;
        cand_upper[k] = V.rows() > 0 && NearestInHull(V, x, tol, /*nearest=*/false, hull_ws).inside
                            ? UpperFromCorral(k)
                            : kInf;
      }
      return true;
    }
    // kInterval needs the weights of a fresh query (a function of x and the region only), so the
    // cached corral is not used for it.
    if (!interval_order && corral_count[k] > 0 &&
        NearestInHull(corral_V[k].topRows(corral_count[k]), x, tol, /*nearest=*/false, hull_ws)
            .inside) {
      ++hull_corral_hits;
      return true;
    }
    ++hull_queries;
    const Eigen::MatrixXd& V = map.sequences[k].vertices;
    if (NearestInHull(V, x, tol, /*nearest=*/false, hull_ws).inside) {
      if (interval_order) cand_upper[k] = UpperFromCorral(k);
      const std::vector<int>& S = hull_ws.corral();
      const int c = static_cast<int>(std::min<std::size_t>(S.size(), n + 1));
      for (int i = 0; i < c; ++i) corral_V[k].row(i) = V.row(S[i]);
      corral_count[k] = c;
      return true;
    }
    const double norm = hull_ws.y.norm();
    if (norm > 0.0 && std::isfinite(norm)) {
      double* dk = sep_d.data() + static_cast<std::size_t>(k) * n;
      for (int i = 0; i < n; ++i) dk[i] = hull_ws.y[i] / norm;
      double h = kInf;
      for (Eigen::Index j = 0; j < V.rows(); ++j) {
        double v = 0.0;
        for (int i = 0; i < n; ++i) v += dk[i] * V(j, i);
        h = std::min(h, v);
      }
      sep_h[k] = h;
    }
    return false;
  }

  void NextStamp() {
    if (++stamp == 0) {  // wrapped: clear the stamps
      std::fill(seen.begin(), seen.end(), 0u);
      std::fill(surv_stamp.begin(), surv_stamp.end(), 0u);
      std::fill(sep_stamp.begin(), sep_stamp.end(), 0u);
      stamp = 1;
    }
  }

  // The first region (map order) of the sequence owned by region o that contains x, among those
  // that passed both prefilters this stamp (sep_stamp: SeparatedSurvivors ran); -1 if none.
  int FirstContaining(int o, const Eigen::VectorXd& x) const {
    for (int k : regions_of[o])
      if (sep_stamp[k] == stamp && FullContains(k, x)) return k;
    return -1;
  }
  // Whether a region of the sequence owned by o that passed BoxOutside this stamp also passes
  // SeparatedOutside (those get sep_stamp).
  bool SeparatedSurvivors(int o, const Eigen::VectorXd& x) {
    bool any = false;
    for (int k : regions_of[o]) {
      if (surv_stamp[k] != stamp) continue;
      if (sep_stamp[k] != stamp) {  // (else tested already, before the bound)
        if (SeparatedOutside(k, x)) continue;
        sep_stamp[k] = stamp;
      }
      any = true;
    }
    return any;
  }
  // Same for the shifted sequence (CheapOutside applied here); -1 if not stored or not there.
  int ShiftedContaining(const Prepared* shifted, const Eigen::VectorXd& x) const {
    if (!shifted || shifted->owner_region < 0) return -1;
    for (int k : regions_of[shifted->owner_region])
      if (!CheapOutside(k, x) && FullContains(k, x)) return k;
    return -1;
  }

  // Lazy membership (controller.hpp): the ordered candidates other than the shifted sequence
  // into `candidates` (bounds in cand_bound), tested only until `need` of them (at least 1 in
  // all) are found. Returns the candidates found, the shifted sequence included if tested;
  // *complete = the scan did not stop early (then the count is all of Z_f(x)).
  int OrderCandidatesLazy(const Eigen::VectorXd& x, const Prepared* shifted, int need,
                          bool* complete, double below = kInf) {
    NextStamp();
    candidates.clear();
    const int nseq = static_cast<int>(map.sequences.size());
    const int want = std::max(need, 1);
    const int shifted_owner = shifted ? shifted->owner_region : -1;
    int found_shifted = 0;
    if (need == 0 && ShiftedContaining(shifted, x) >= 0) {
      *complete = false;  // the others are not tested
      return 1;
    }
    if (interval_order) {  // every candidate's key needs its hull query: the full path
      OrderCandidates(x, below, need, shifted);
      *complete = true;
      return static_cast<int>(candidates.size());
    }
    const double tol = settings.membership_tol;
    bool stopped = false;
    if (settings.candidate_order == CandidateOrder::kMap) {
      for (int k = 0; k < nseq && !stopped && !WarmExpired(); ++k) {
        const int o = owner[k];
        if (o == shifted_owner || seen[o] == stamp) continue;
        if (BoxOutside(k, x)) continue;
        const double lo = stored_qp[k]->Bound(x);
        if (!(lo < below) || SeparatedOutside(k, x) || !FullContains(k, x)) continue;
        seen[o] = stamp;
        candidates.push_back(k);
        cand_bound[k] = lo;
        PublishCandidates();
        stopped = static_cast<int>(candidates.size()) >= want;
      }
    } else {
      // The box of every region; the bound of every sequence with a survivor (the other
      // prefilters in bound order, SeparatedSurvivors).
      order_buf.clear();
      for (int k = 0; k < nseq; ++k) {
        const int o = owner[k];
        if (o == shifted_owner || BoxOutside(k, x)) continue;
        // Without a bound (tau = 0) every cut of a bound is evaluated: the separators, cheaper,
        // go first then (with one, the bound's J_z(x) >= below skips the cuts: the bound first).
        const bool separated_first = !(below < kInf);
        if (separated_first && SeparatedOutside(k, x)) continue;
        surv_stamp[k] = stamp;
        if (separated_first) sep_stamp[k] = stamp;
        if (seen[o] == stamp) continue;
        seen[o] = stamp;
        const double lo = stored_qp[k]->Bound(x, below);  // (the cuts only where J_z < below)
        if (lo < below) order_buf.push_back(OrderKey{false, lo, o});
      }
      std::sort(order_buf.begin(), order_buf.end());  // by bound (all loose = false here)
      // Pass 1 the tight sequences, pass 2 (only if pass 1 did not stop) the loose ones, each by
      // bound: the order (tight, bound). Tightness (O(rows n)) is computed in pass 1 in bound
      // order, only until the scan stops. A group of an exactly equal bound is tested whole and
      // sorted by first region, as the full order does.
      const std::size_t nk = order_buf.size();
      for (int pass = 0; pass < 2 && !stopped; ++pass) {
        for (std::size_t i = 0; i < nk && !stopped && !WarmExpired();) {
          std::size_t j = i + 1;
          while (j < nk && order_buf[j].bound == order_buf[i].bound) ++j;
          const std::size_t group = candidates.size();
          for (std::size_t g = i; g < j; ++g) {
            OrderKey& key = order_buf[g];
            if (pass == 0) {
              // (a sequence whose regions the separators rule out needs no tightness test; it
              // stays loose = false, so pass 2 skips it too)
              if (!SeparatedSurvivors(key.index, x)) continue;
              key.loose = !stored_qp[key.index]->Tight(x, tol);
            }
            if (key.loose != (pass == 1)) continue;
            const int k = FirstContaining(key.index, x);
            if (k < 0) continue;
            candidates.push_back(k);
            cand_bound[k] = key.bound;
          }
          if (candidates.size() - group > 1) std::sort(candidates.begin() + group, candidates.end());
          PublishCandidates();  // the group is final
          stopped = static_cast<int>(candidates.size()) >= want;
          i = j;
        }
      }
    }
    if (!stopped && need > 0) found_shifted = ShiftedContaining(shifted, x) >= 0 ? 1 : 0;
    *complete = !stopped;
    return static_cast<int>(candidates.size()) + found_shifted;
  }

  // Overlapped membership: the candidates found since the last call (final in order) join the
  // task list and are published to the workers.
  void PublishCandidates() {
    if (!overlapping) return;
    AppendCandidates();
    published_tasks.store(n_tasks, std::memory_order_release);
  }

  // Distinct candidates at x (the first region of each sequence that contains x), ordered by
  // the candidate order, into `candidates`, with their bounds in cand_bound[region].
  // kInterval: the envelope bound replaces the corral's for every candidate when the order
  // matters, that is when more candidates other than `shifted` were found than `need` QPs take.
  void OrderCandidates(const Eigen::VectorXd& x, double below = kInf,
                       int need = std::numeric_limits<int>::max(),
                       const Prepared* shifted = nullptr) {
    Membership(x, &regions_in, below);
    NextStamp();
    candidates.clear();
    for (int k : regions_in) {
      const int o = owner[k];
      if (seen[o] == stamp) continue;  // an earlier region of this sequence contains x
      seen[o] = stamp;
      candidates.push_back(k);
      cand_bound[k] = stored_qp[k]->Bound(x);
    }
    if (settings.candidate_order == CandidateOrder::kCost && candidates.size() > 1) {
      order_buf.clear();
      for (int k : candidates) {
        order_buf.push_back(
            OrderKey{!stored_qp[k]->Tight(x, settings.membership_tol), cand_bound[k], k});
      }
      std::sort(order_buf.begin(), order_buf.end());
      for (std::size_t i = 0; i < order_buf.size(); ++i) candidates[i] = order_buf[i].index;
    } else if (interval_order && candidates.size() > 1) {
      int others = 0;
      for (int k : candidates) others += stored_qp[k] != shifted;
      if (others > need)
        for (int k : candidates)
          if (cand_corral_n[k] > 0) cand_upper[k] = UpperByEnvelope(k, x);
      order_buf.clear();
      for (int k : candidates) order_buf.push_back(IntervalKey(k, x));
      std::sort(order_buf.begin(), order_buf.end());
      for (std::size_t i = 0; i < order_buf.size(); ++i) candidates[i] = order_buf[i].index;
    }
  }

  // kInterval's key of candidate region k (cand_bound[k] and cand_upper[k] set): the cost lies
  // in [L_z(x), U_z(x)] (L_z = Prepared::Bound, with the dual cuts); by the geometric mean
  // IntervalMidpoint(L_z(x), U_z(x)), or J_z(x), the cost itself, when the unconstrained
  // minimizer is feasible; without a finite U_z(x) (OrderKey::loose): after the others, by L_z(x).
  OrderKey IntervalKey(int k, const Eigen::VectorXd& x) const {
    const double lo = cand_bound[k];
    if (stored_qp[k]->Tight(x, settings.membership_tol)) return OrderKey{false, lo, k};
    if (std::isfinite(cand_upper[k])) return OrderKey{false, IntervalMidpoint(lo, cand_upper[k]), k};
    return OrderKey{true, lo, k};
  }

  bool Lazy() const { return settings.lazy_membership && settings.max_qps > 0; }

  // Bound pruning's view of the finished tasks of one thread within one RunTasks(): the
  // cheapest cost of tasks [0, next). A thread's claims increase, so it only extends it.
  struct PruneScan {
    int next = 0;
    double best = kInf;
  };

  // Task i may be skipped when its bound is >= the cheapest cost of tasks 0 .. i - threads (a
  // fixed set, so the decision does not depend on timing): waits until they are finished.
  bool Pruned(int i, PruneScan* scan) {
    if (!settings.bound_pruning) return false;
    const int upto = i - settings.threads;
    for (; scan->next <= upto; ++scan->next) {
      const int j = scan->next;
      // Spin, yielding now and then: on a shared machine the thread finishing task j may be
      // preempted, and a pure spin would hold its core.
      for (int spins = 1; task_done[j].load(std::memory_order_acquire) != run_token; ++spins) {
        MODEMAP_PAUSE();
        if (spins % 256 == 0) std::this_thread::yield();
      }
      scan->best = std::min(scan->best, task_cost[j]);
    }
    const double best = scan->best;
    return std::isfinite(best) &&
           task_bound[i] >= PruneThreshold(best);
  }

  // Runs task i (claimed by this thread).
  void RunTask(int i, PruneScan* scan) {
    RunTaskBody(i, scan);
    task_done[i].store(run_token, std::memory_order_release);
  }

  void RunTaskBody(int i, PruneScan* scan) {
    task_pruned[i] = 0;
    if (Pruned(i, scan)) {
      task_pruned[i] = 1;
      task_status[i] = QpStatus::kNotSolved;
      task_cost[i] = kInf;
      task_time[i] = 0.0;
      return;
    }
    auto t0 = Clock::now();
    if (budget_s > 0.0 && Seconds(t0 - step_start) > budget_s) {
      task_status[i] = QpStatus::kNotSolved;
      task_cost[i] = kInf;
      task_time[i] = 0.0;
      return;
    }
    QpWorkspace* ws = task_ws[i]->ws.get();
    double limit = budget_s > 0.0 ? std::max(1e-6, budget_s - Seconds(t0 - step_start)) : 0.0;
    QpStatus st = force_failure ? QpStatus::kForcedFailure : ws->Solve(x_buf, limit);
    task_status[i] = st;
    task_cost[i] = st == QpStatus::kSolved ? ws->cost() : kInf;
    task_time[i] = Seconds(Clock::now() - t0);
  }

  // Claims and runs tasks of generation `gen` until none is left. Returns tasks run.
  void Drain(std::uint32_t gen) {
    PruneScan scan;
    std::uint64_t v = claim.load(std::memory_order_acquire);
    for (unsigned waits = 0;;) {
      if (static_cast<std::uint32_t>(v >> 32) != gen) return;
      std::uint32_t idx = static_cast<std::uint32_t>(v);
      if (idx >= static_cast<std::uint32_t>(published_tasks.load(std::memory_order_acquire))) {
        // Overlapped membership: more tasks may come until the scan ends (the caller drains
        // whatever is left after it, so returning early loses nothing).
        if (!publishing.load(std::memory_order_acquire)) return;
        // Yield now and then: with fewer free cores than threads the scan needs this one.
        MODEMAP_PAUSE();
        if (++waits % 256 == 0) std::this_thread::yield();
        v = claim.load(std::memory_order_acquire);
        continue;
      }
      if (claim.compare_exchange_weak(v, v + 1, std::memory_order_acq_rel)) {
        RunTask(static_cast<int>(idx), &scan);
        done.fetch_add(1, std::memory_order_release);
        v = claim.load(std::memory_order_acquire);
      }
    }
  }

  void WorkerLoop() {
    std::uint32_t seen_gen = 0;
    const auto spin = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(settings.worker_spin_s));
    while (!stop.load(std::memory_order_acquire)) {
      std::uint64_t v = claim.load(std::memory_order_acquire);
      std::uint32_t gen = static_cast<std::uint32_t>(v >> 32);
      if (gen != seen_gen) {
        seen_gen = gen;
        Drain(gen);
        continue;
      }
      auto spin_start = Clock::now();
      bool changed = false;
      std::uint32_t seen_wake = wake.load(std::memory_order_acquire);
      while (Clock::now() - spin_start < spin) {
        for (int k = 0; k < 64; ++k) MODEMAP_PAUSE();
        if (static_cast<std::uint32_t>(claim.load(std::memory_order_acquire) >> 32) != seen_gen ||
            stop.load(std::memory_order_acquire)) {
          changed = true;
          break;
        }
        // A Prewarm() while spinning restarts the spin.
        std::uint32_t w = wake.load(std::memory_order_acquire);
        if (w != seen_wake) {
          seen_wake = w;
          spin_start = Clock::now();
        }
      }
      if (changed) continue;
      std::unique_lock<std::mutex> lock(mu);
      sleepers.fetch_add(1);
      cv.wait(lock, [&] {
        return stop.load() || static_cast<std::uint32_t>(claim.load() >> 32) != seen_gen ||
               wake.load() != seen_wake;
      });
      sleepers.fetch_sub(1);
    }
  }

  void Prewarm(double budget_s) {
    ++stats.prewarms;
    const auto start = Clock::now();
    WakeWorkers();
    FinishReport();  // (before the warm-up: it shares its buffers; its time counts in the budget)
    if (std::isnan(budget_s)) budget_s = ControllerSettings::kDefaultPrewarmBudgetS;
    if (!(budget_s > 0.0)) return;  // too late for any warm-up: the workers are awake
    budget_s = std::min(budget_s, 1.0);
    warm_deadline = start + std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(budget_s));
    warm_budget = true;
    PrewarmWork();
    warm_budget = false;
    WakeWorkers();  // again: they spin worker_spin_s from the end of the warm-up
  }

  // Sleeping workers wake and spinning ones restart their spin (worker_spin_s); not with
  // max_qps = 1, where every step runs its one task on the calling thread.
  void WakeWorkers() {
    if (workers.empty() || settings.max_qps == 1) return;
    wake.fetch_add(1, std::memory_order_seq_cst);
    if (sleepers.load() > 0) {
      { std::lock_guard<std::mutex> lock(mu); }
      cv.notify_all();
    }
  }

  // Prewarm's work, the step's at the predicted state, until warm_deadline.
  void PrewarmWork() {
    // The state the plan predicts (nominal model, mode z_0 of the plan); else the last state.
    prewarm_x = x_buf;
    Prepared* shifted = nullptr;
    if (have_plan) {
      const Mode& md = map.modes[plan_z[0]];
      prewarm_x.noalias() = md.A * x_buf;
      prewarm_x.noalias() += md.B * plan_u.head(m);
      prewarm_x += md.c;
      if (!prewarm_x.allFinite()) prewarm_x = x_buf;
      for (int t = 0; t + 1 < N; ++t) shift_buf[t] = plan_z[t + 1];
      shift_buf[N - 1] = 0;
      shifted = Find(shift_buf.data());  // never condenses (Find does not allocate)
    }
    // As the step: with bound pruning the shifted sequence's QP first, its cost the bound below
    // which the membership scan tests (at most kPrewarmQps QPs in all).
    int solved = 0;
    double below = kInf;
    if (shifted && !force_failure) {
      if (shifted->ws->Solve(prewarm_x, 0.0) == QpStatus::kSolved && settings.bound_pruning) {
        const double c = shifted->ws->cost();
        below = PruneThreshold(c);
      }
      ++solved;
    }
    const std::int64_t queries = hull_queries, separated = hull_separated,
                       corral_hits = hull_corral_hits;  // no statistics
    // What the step does before its command: with report_after_command neither the uncovered
    // proof nor, when the shifted sequence fills the task list, the scan (FinishReport's).
    const bool proof = !settings.report_after_command;
    prewarm_regions.clear();
    if (Lazy() && shifted && settings.max_qps == 1 && settings.report_after_command) {
      // nothing: the step's scan only reports
    } else if (Lazy()) {
      // The membership work the step will do there; then the QPs of its task list's head.
      bool complete = true;
      const int found = OrderCandidatesLazy(prewarm_x, shifted, settings.max_qps - (shifted ? 1 : 0),
                                            &complete, below);
      prewarm_regions.assign(candidates.begin(), candidates.end());  // reserved: no allocation
      if (found == 0 && below < kInf && proof) AnyContaining(prewarm_x, below);
    } else {
      Membership(prewarm_x, &prewarm_regions, below);
      if (prewarm_regions.empty() && below < kInf && proof) AnyContaining(prewarm_x, below);
    }
    hull_queries = queries;
    hull_separated = separated;
    hull_corral_hits = corral_hits;
    if (force_failure || (shifted && settings.max_qps == 1)) return;  // (no candidate QP follows)
    for (int k : prewarm_regions) {
      if (solved >= kPrewarmQps || WarmExpired()) break;
      Prepared* p = stored_qp[k];
      if (p == shifted) continue;
      volatile double sink = p->Bound(prewarm_x);
      (void)sink;
      p->ws->Solve(prewarm_x, 0.0);
      ++solved;
    }
  }

  // Solves tasks [first_task, n_tasks) on the pool (the caller included; the earlier ones are
  // finished already); returns when all claimed ones are done and no more can be claimed.
  void RunTasks() {
    if (n_tasks <= first_task) return;
    NextRunToken();
    if (n_tasks - first_task == 1 || workers.empty()) {
      // One QP (the common case once a plan exists): waking a worker would only add latency.
      PruneScan scan;
      for (int i = first_task; i < n_tasks; ++i) RunTask(i, &scan);
      return;
    }
    StartTasks(/*more_to_come=*/false);
    FinishTasks();
  }

  // A new run_token (task_done[i] == run_token: task i of this run is finished); the tasks
  // before first_task count as finished.
  void NextRunToken() {
    ++run_token;
    if (run_token == 0) {
      for (int i = 0; i < static_cast<int>(task_pruned.size()); ++i) task_done[i].store(0);
      run_token = 1;
    }
    for (int i = 0; i < first_task; ++i) task_done[i].store(run_token, std::memory_order_release);
  }

  // Publishes tasks [first_task, n_tasks) to the workers as a new generation; with
  // `more_to_come` (overlapped membership) they wait for PublishCandidates() to add more until
  // FinishTasks().
  void StartTasks(bool more_to_come) {
    done.store(first_task, std::memory_order_relaxed);
    published_tasks.store(n_tasks, std::memory_order_relaxed);
    publishing.store(more_to_come, std::memory_order_relaxed);
    ++generation;
    // seq_cst: ordered before the read of `sleepers` (a worker between its check and its wait
    // then sees the new generation).
    claim.store((static_cast<std::uint64_t>(generation) << 32) |
                    static_cast<std::uint32_t>(first_task),
                std::memory_order_seq_cst);
    if (!workers.empty() && sleepers.load() > 0) {
      { std::lock_guard<std::mutex> lock(mu); }
      cv.notify_all();
    }
  }

  // The task list: the shifted previous sequence first (task 0; set already if solved before
  // membership), then (AppendCandidates) the candidates in their order, at most `limit` tasks.
  void BeginTaskList(Prepared* shifted, int limit) {
    n_tasks = 0;
    if (shifted) {
      if (first_task == 0) {
        task_ws[0] = shifted;
        task_index[0] = -1;
        task_bound[0] = shifted->Bound(x_buf);
      }
      ++n_tasks;
    }
    list_shifted = shifted;
    list_limit = limit;
    listed_candidates = 0;
  }
  // The candidates found since the last call join the task list (the shifted sequence not twice).
  void AppendCandidates() {
    for (; listed_candidates < candidates.size() && n_tasks < list_limit; ++listed_candidates) {
      const int k = candidates[listed_candidates];
      Prepared* p = stored_qp[k];
      if (p == list_shifted) continue;
      task_ws[n_tasks] = p;
      task_index[n_tasks] = k;
      task_bound[n_tasks] = cand_bound[k];
      ++n_tasks;
    }
  }

  // Ends the publishing, runs what is left on the calling thread too and waits for every task.
  void FinishTasks() {
    publishing.store(false, std::memory_order_release);
    Drain(generation);
    // Every task is claimed (Drain returned): close the generation so that no late worker can
    // claim against the next step's task count, then wait for the claimed tasks.
    claim.store((static_cast<std::uint64_t>(generation) << 32) | 0xFFFFFFFFull,
                std::memory_order_release);
    while (done.load(std::memory_order_acquire) < n_tasks) MODEMAP_PAUSE();
  }

  void ApplyFallback(bool x_valid, const Eigen::Ref<const Eigen::VectorXd>& x) {
    StepResult& r = result;
    r.cost = kInf;
    r.chosen_index = -1;
    r.shifted_chosen = false;
    if (have_plan && plan_remaining > 0) {
      // Shifted previous plan: its next input, and the sequence shifted (mode 1 appended).
      std::rotate(plan_z.begin(), plan_z.begin() + 1, plan_z.end());
      plan_z[N - 1] = 0;
      for (int i = 0; i + m < N * m; ++i) plan_u[i] = plan_u[i + m];
      plan_u.tail(m).setZero();
      --plan_remaining;
      r.u = plan_u.head(m);
      r.sequence.assign(plan_z.begin(), plan_z.end());
      r.fallback = Fallback::kShiftedPlan;
      ++stats.fallback_shifted_plan;
      return;
    }
    have_plan = false;
    if (x_valid && map.terminal_set.Contains(x, settings.terminal_tol)) {
      r.u.noalias() = map.K * x;
      if (r.u.allFinite()) {
        r.fallback = Fallback::kLqr;
        ++stats.fallback_lqr;
        return;
      }
    }
    r.u = safe_input;
    r.fallback = Fallback::kSafeDefault;
    ++stats.fallback_safe_default;
  }

  const StepResult& Step(const double* x_raw, int size, std::int64_t utime) {
    FinishReport();
    step_start = Clock::now();
    budget_s = settings.time_budget_s;
    StepResult& r = result;
    r.utime = utime;
    r.sequence.clear();
    r.qp_times_s.clear();
    r.qp_statuses.clear();
    r.qp_costs.clear();
    r.qp_indices.clear();
    r.qp_bounds.clear();
    r.cost = kInf;
    r.candidates = 0;
    r.candidates_complete = true;
    r.qps_solved = 0;
    r.qps_pruned = 0;
    r.qps_feasible = 0;
    r.chosen_index = -1;
    r.shifted_chosen = false;
    r.state_refused = false;
    r.uncovered = false;
    r.fallback = Fallback::kNone;
    r.status = QpStatus::kNotSolved;
    r.membership_time_s = 0.0;
    r.report_pending = false;
    r.report_time_s = 0.0;
    ++stats.steps;

    bool x_valid = size == n && x_raw != nullptr;
    for (int i = 0; x_valid && i < n; ++i) x_valid = std::isfinite(x_raw[i]);
    if (!x_valid) {
      r.state_refused = true;
      ++stats.refused_states;
      ApplyFallback(false, x_buf);
      Finish();
      return r;
    }
    for (int i = 0; i < n; ++i) x_buf[i] = x_raw[i];

    // The shifted previous sequence (condensed here on a cache miss, outside membership_time).
    const auto lookup_start = Clock::now();
    Prepared* shifted = nullptr;
    if (have_plan) {
      for (int t = 0; t + 1 < N; ++t) shift_buf[t] = plan_z[t + 1];
      shift_buf[N - 1] = 0;
      shifted = Lookup(shift_buf.data());
    }
    const int limit = settings.max_qps == 0 ? std::numeric_limits<int>::max() : settings.max_qps;

    // Shifted first (bound_pruning, a plan): its QP, task 0, is solved before membership; a
    // sequence with J_z(x) >= its cost (+ kPruneMargin relative) can neither win nor tie (ties
    // go to the earlier task), so its regions are not tested.
    first_task = 0;
    double below = kInf;
    if (shifted && settings.bound_pruning) {
      task_ws[0] = shifted;
      task_index[0] = -1;
      task_bound[0] = shifted->Bound(x_buf);
      PruneScan scan;
      RunTaskBody(0, &scan);
      first_task = 1;
      if (task_status[0] == QpStatus::kSolved)
        below = PruneThreshold(task_cost[0]);
    }
    const auto membership_start = Clock::now();

    // Overlapped membership: the task list so far (the shifted task) goes to the workers now,
    // the candidates as the lazy scan finds them (PublishCandidates).
    BeginTaskList(shifted, limit);
    overlapping = settings.overlap_membership && Lazy() && !workers.empty() && !interval_order &&
                  limit - (shifted ? 1 : 0) >= 2;
    if (overlapping) {
      NextRunToken();
      StartTasks(/*more_to_come=*/true);
    }

    // Membership (prefiltered), distinct sequences, candidate order; lazily if it may stop.
    const int need = limit - (shifted ? 1 : 0);
    if (Lazy() && need == 0) {
      // The shifted sequence fills the task list: the scan only reports (FinishReport).
      r.candidates = 0;
      r.candidates_complete = false;
      pending_report = kReportScan;
    } else if (Lazy()) {
      bool complete = true;
      r.candidates = OrderCandidatesLazy(x_buf, shifted, need, &complete, below);
      r.candidates_complete = complete;
      if (!complete) ++stats.lazy_stops;
    } else {
      OrderCandidates(x_buf, below,
                      settings.max_qps == 0 ? std::numeric_limits<int>::max() : need, shifted);
      r.candidates = static_cast<int>(candidates.size());
    }
    if (below < kInf) r.candidates_complete = false;  // the sequences above it were not tested
    // uncovered stays exact: x in no region at all; with no candidate FinishReport decides it
    // (after a pruned scan, proving that no region holds x changes no command). The report is
    // finished here unless report_after_command leaves it for after the command.
    if (pending_report == kNoReport && r.candidates == 0) pending_report = kReportProof;
    report_shifted = shifted;
    report_below = below;
    const bool nothing_to_prove = pending_report == kReportProof && !(below < kInf);
    if (!settings.report_after_command || nothing_to_prove) FinishReport(/*after_command=*/false);
    r.report_pending = pending_report != kNoReport;
    r.membership_time_s =
        Seconds(Clock::now() - membership_start) + Seconds(lookup_start - step_start);

    if (overlapping) {
      PublishCandidates();
      FinishTasks();
      overlapping = false;
    } else {
      AppendCandidates();
      RunTasks();
    }

    // Cheapest solved QP; ties go to the earlier task.
    int best = -1;
    for (int i = 0; i < n_tasks; ++i) {
      if (task_pruned[i]) {
        ++r.qps_pruned;
        continue;
      }
      if (task_status[i] == QpStatus::kNotSolved) continue;
      ++r.qps_solved;
      r.qp_times_s.push_back(task_time[i]);
      r.qp_statuses.push_back(task_status[i]);
      r.qp_costs.push_back(task_cost[i]);
      r.qp_indices.push_back(task_index[i]);
      r.qp_bounds.push_back(task_bound[i]);
      if (task_status[i] == QpStatus::kSolved) {
        ++r.qps_feasible;
        if (best < 0 || task_cost[i] < task_cost[best]) best = i;
      } else {
        ++stats.qp_failures;
        r.status = task_status[i];
      }
    }
    stats.qps_solved += r.qps_solved;
    stats.qps_pruned += r.qps_pruned;
    if (best >= 0) {
      QpWorkspace* ws = task_ws[best]->ws.get();
      r.u = ws->u().head(m);
      r.cost = task_cost[best];
      r.status = QpStatus::kSolved;
      r.chosen_index = task_index[best];
      r.shifted_chosen = task_index[best] < 0;
      r.sequence.assign(ws->qp().z.begin(), ws->qp().z.end());
      std::copy(ws->qp().z.begin(), ws->qp().z.end(), plan_z.begin());
      plan_u = ws->u();
      plan_remaining = N - 1;
      have_plan = true;
    } else {
      ApplyFallback(true, x_buf);
    }
    Finish();
    return r;
  }

  void Finish() {
    result.total_time_s = Seconds(Clock::now() - step_start);
    latencies[latency_next] = result.total_time_s;
    latency_next = (latency_next + 1) % ControllerSettings::kLatencyWindow;
    latency_count = std::min(latency_count + 1, ControllerSettings::kLatencyWindow);
  }

  // The report work of the last step (Step), at its state x_buf: the scan that only counts
  // candidates (kReportScan), then the uncovered decision. `after_command`: left by Step for
  // after its command (report_after_command), timed in report_time_s; else part of the step's
  // membership.
  void FinishReport(bool after_command = true) {
    if (pending_report == kNoReport) return;
    const auto t0 = Clock::now();
    StepResult& r = result;
    if (pending_report == kReportScan) {
      bool complete = true;
      r.candidates = OrderCandidatesLazy(x_buf, report_shifted, 0, &complete, report_below);
      r.candidates_complete = complete && !(report_below < kInf);
      if (!complete) ++stats.lazy_stops;
    }
    r.uncovered = r.candidates == 0 && !(report_below < kInf && AnyContaining(x_buf, report_below));
    if (r.uncovered) ++stats.uncovered_states;
    pending_report = kNoReport;
    report_shifted = nullptr;
    r.report_pending = false;
    r.report_time_s = after_command ? Seconds(Clock::now() - t0) : 0.0;
  }

  void Reset() {
    FinishReport();
    have_plan = false;
    plan_remaining = 0;
    stats = ControllerStatistics();
    hull_queries = 0;
    hull_separated = 0;
    hull_corral_hits = 0;
    latency_next = 0;
    latency_count = 0;
  }
};

Controller::Controller(std::shared_ptr<const ModeSequenceMap> map,
                       const ControllerSettings& settings)
    : map_(std::move(map)), settings_(settings) {
  if (!map_) throw std::invalid_argument("Controller: map is null");
  settings_.Validate(map_->m);
  impl_ = std::make_unique<Impl>(*map_, settings_);
  impl_->Build();
}

Controller::~Controller() = default;

const StepResult& Controller::Step(const Eigen::Ref<const Eigen::VectorXd>& x, std::int64_t utime) {
  return impl_->Step(x.data(), static_cast<int>(x.size()), utime);
}

const StepResult& Controller::Step(const double* x, int size, std::int64_t utime) {
  return impl_->Step(x, size, utime);
}

void Controller::Reset() { impl_->Reset(); }

void Controller::FinishReport() { impl_->FinishReport(); }

void Controller::Prewarm(double budget_s) { impl_->Prewarm(budget_s); }

std::vector<std::pair<int, double>> Controller::OrderedCandidates(
    const Eigen::Ref<const Eigen::VectorXd>& x) {
  std::vector<std::pair<int, double>> out;
  if (x.size() != map_->n || !x.allFinite()) return out;
  Eigen::VectorXd xv = x;
  const int need = settings_.max_qps == 0 ? std::numeric_limits<int>::max() : settings_.max_qps;
  impl_->OrderCandidates(xv, kInf, need);
  for (int k : impl_->candidates) out.emplace_back(k, impl_->cand_bound[k]);
  return out;
}

void Controller::SetForceSolverFailure(bool on) { impl_->force_failure = on; }

ControllerStatistics Controller::Statistics() const {
  ControllerStatistics s = impl_->stats;
  s.prepared_qps = impl_->PrepareCount();
  s.distinct_sequences = impl_->distinct;
  s.unboxed_regions = impl_->unboxed;
  s.vertex_form_regions = impl_->n_vertex_form;
  s.load_separators = static_cast<int>(impl_->load_sep_h.size());
  s.hull_queries = impl_->hull_queries;
  s.hull_separated = impl_->hull_separated;
  s.hull_corral_hits = impl_->hull_corral_hits;
  s.workspace_bytes = impl_->workspace_bytes;
  s.shifts_not_prepared = impl_->shifts_not_prepared;
  const int count = impl_->latency_count;
  if (count > 0) {
    std::vector<double> v(impl_->latencies.begin(), impl_->latencies.begin() + count);
    std::sort(v.begin(), v.end());
    auto pct = [&](double p) {
      std::size_t i = static_cast<std::size_t>(std::ceil(p * count)) - 1;
      return v[std::min<std::size_t>(i, count - 1)];
    };
    s.latency_p50_s = pct(0.50);
    s.latency_p99_s = pct(0.99);
    s.latency_max_s = v.back();
  }
  return s;
}

std::vector<int> Controller::Candidates(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  std::vector<int> out;
  if (x.size() != map_->n) return out;
  HullWorkspace ws;
  for (int k = 0; k < static_cast<int>(map_->sequences.size()); ++k) {
    if (map_->sequences[k].Contains(x, settings_.membership_tol, ws)) out.push_back(k);
  }
  return out;
}

}  // namespace modemap
