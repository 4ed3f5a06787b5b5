// Algorithm 1 of the paper: the real-time controller on a mode-sequence map.
//
// Contract of a step at state x (Step):
// - A state of the wrong size or with NaN/Inf (or a bad theta) throws std::invalid_argument
//   naming the argument, before anything changes. A loop with no usable state in a period (none
//   arrived, or it refused the one that did) calls Fallback() instead (reliability.md item 25).
// - The candidates are the distinct mode sequences with a stored region that contains x: the
//   rows A x <= b + membership_tol (halfspace form) or dist(x, conv(vertices)) <= membership_tol
//   (vertex form). Every prefilter on the way is exact: it changes the work, never a result.
// - The QP of the shifted previous sequence (z_1, ..., z_{N-1}, mode 1) is solved first if there
//   is a plan, then the candidates' QPs in the candidate order (kCost by the lower bound L_z(x),
//   kInterval by an estimate inside [L_z(x), U_z(x)], kMap in map order), at most max_qps in
//   all and within time_budget_s. Lazy membership, bound pruning, overlapped membership and
//   report_after_command change which work is done and when, never the applied plan.
// - u_0 of the cheapest solved QP is applied (ties: the earlier QP in that order) and becomes the
//   plan; if none was solved the fallbacks run in order: the shifted previous plan, the terminal
//   LQR law u = K x in X_g, the safe default input (reliability.md item 5).
// - With time_budget_s = 0 the result is a function of the input sequence (Step, Fallback and
//   Prewarm calls) and the settings; without bound_pruning also of nothing else (thread count).
// - After construction nothing allocates (prepare_shifts within workspace_memory_mb; an online
//   shift is condensed on a cache miss and counted); Step/Fallback/Reset from one thread at a time.
// Prewarm() warms the caches at the predicted state and changes no result; FinishReport()
// finishes the report-only work report_after_command leaves.
//
// The rules in full (the orders, lazy scan, shifted first, pruning, report after command,
// determinism) and the units this orchestrates: docs/cpp-core.md. python/modemap/controller.py
// implements the same rules.
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "modemap/candidate_scan.hpp"
#include "modemap/map_file.hpp"
#include "modemap/plan.hpp"
#include "modemap/qp_solver.hpp"
#include "modemap/task_pool.hpp"

namespace modemap {

/// Controller settings; defaults are named constants; validated by the Controller constructor.
struct ControllerSettings {
  static constexpr int kAllQps = 0;
  static constexpr int kDefaultMaxQps = kAllQps;
  static constexpr int kDefaultThreads = 1;
  static constexpr double kDefaultTimeBudgetS = 0.0;  // none
  static constexpr double kDefaultMembershipTol = 1e-9;
  static constexpr double kDefaultTerminalTol = 1e-9;
  static constexpr int kDefaultShiftedCacheSize = 256;
  static constexpr bool kDefaultPrepareShifts = true;
  static constexpr int kLatencyWindow = 4096;
  static constexpr CandidateOrder kDefaultCandidateOrder = CandidateOrder::kCost;
  static constexpr bool kDefaultMembershipPrefilter = true;
  static constexpr double kDefaultWorkerSpinS = 500e-6;
  /// Prewarm()'s default budget (for a lead of 250-300 us).
  static constexpr double kDefaultPrewarmBudgetS = 200e-6;
  static constexpr double kDefaultWorkspaceMemoryMb = 128.0;
  static constexpr bool kDefaultLazyMembership = true;
  static constexpr bool kDefaultBoundPruning = true;
  static constexpr bool kDefaultOverlapMembership = true;
  static constexpr bool kDefaultReportAfterCommand = false;
  /// Bound pruning skips a task when bound >= best + kPruneMargin * (1 + |best|) (task_pool.hpp).
  static constexpr double kPruneMargin = modemap::kPruneMargin;

  /// QPs per step, the shifted sequence included; kAllQps = every candidate.
  int max_qps = kDefaultMaxQps;
  /// Threads solving QPs, the calling thread included (threads - 1 workers are created at
  /// construction). >= 1.
  int threads = kDefaultThreads;
  QpBackend backend = QpBackend::kDaqp;
  /// Wall-clock budget of the QP phase of a step; no new QP starts after it. 0 = none.
  double time_budget_s = kDefaultTimeBudgetS;
  /// x is in a stored region when A x <= b + membership_tol (halfspace form) or when its
  /// Euclidean distance to conv(vertices) is <= membership_tol (vertex form).
  double membership_tol = kDefaultMembershipTol;
  /// x is in X_g (LQR fallback) when A x <= b + terminal_tol.
  double terminal_tol = kDefaultTerminalTol;
  /// On-demand condensed shifted sequences kept (FIFO eviction) beyond those prepared at load.
  int shifted_cache_size = kDefaultShiftedCacheSize;
  /// Prepare at load the QPs of every shift^k(z), k = 1..N, of every stored z, so that steady
  /// operation never condenses online (and never allocates), within workspace_memory_mb.
  bool prepare_shifts = kDefaultPrepareShifts;
  /// Budget of the shifts prepared at load: shifts are prepared (shift^1 of every stored
  /// sequence first, then shift^2, ...) while the estimated memory of all workspaces stays under
  /// it; the others are condensed on first use into the cache (counted). The stored sequences'
  /// QPs are always prepared. > 0.
  double workspace_memory_mb = kDefaultWorkspaceMemoryMb;
  /// Order of the candidates' QPs (see the file comment).
  CandidateOrder candidate_order = kDefaultCandidateOrder;
  /// Test a region's rows only when x is in its bounding box (the box of its stored vertices,
  /// enlarged by 1e-3 of its extent: a region is conv(vertices), map-format.md), used only where
  /// DAQP certifies at load that the box contains the region relaxed by membership_tol (the
  /// others are tested row by row: unboxed_regions); a vertex-form region is also tested first
  /// against the box in the principal axes of its vertices and against up to 48 supporting
  /// halfspaces found at load (load_separators) before a hull query. Exactly the same candidates.
  bool membership_prefilter = kDefaultMembershipPrefilter;
  /// A worker keeps polling for work this long after its last task or a Prewarm() before it
  /// sleeps on a condition variable. [0, 0.1].
  double worker_spin_s = kDefaultWorkerSpinS;
  /// With max_qps > 0: test membership only until the task list is full (see the file
  /// comment). The same QPs in the same order; StepResult::candidates may then be incomplete.
  bool lazy_membership = kDefaultLazyMembership;
  /// Skip a task whose bound (J_z(x), or L_z(x) in the kCost and kInterval orders) is >= the
  /// cost of a finished earlier task (see the file
  /// comment). The same applied plan.
  bool bound_pruning = kDefaultBoundPruning;
  /// With threads > 1 and lazy membership in the kCost or kMap order (whose scan finds the
  /// candidates in their final order): the workers start on the candidates' QPs while the
  /// calling thread goes on with the scan. The same tasks, prune decisions and result; only
  /// the timing changes.
  bool overlap_membership = kDefaultOverlapMembership;
  /// Leave the step's report-only membership work to FinishReport() (see the file comment):
  /// the exact uncovered test after a pruned scan found nothing, and the scan that only counts
  /// candidates when the shifted sequence fills the task list. Step() then returns the same
  /// command sooner, with report_pending set; the report, once finished, is the same.
  bool report_after_command = kDefaultReportAfterCommand;
  /// Safe default input (size m); empty = zero.
  Eigen::VectorXd safe_input;
  QpSettings qp;

  /// @throws std::invalid_argument naming the first invalid field. `m` = input dimension.
  void Validate(int m) const;
};

/// Outcome of one control step. All vectors have their capacity reserved by the Controller, so
/// filling them does not allocate.
struct StepResult {
  std::int64_t utime = 0;
  Eigen::VectorXd u;          // applied input u_0 (size m); always finite
  std::vector<int> sequence;  // mode sequence of the applied plan (empty after lqr/default)
  double cost = 0.0;          // q_z(u, x) of the applied QP; +inf after a fallback
  /// Distinct mode sequences whose stored regions contain x: all of them if
  /// candidates_complete, else those the lazy membership found before it stopped (>= 1).
  int candidates = 0;
  bool candidates_complete = true;  // false: lazy membership stopped early
  int qps_solved = 0;               // QPs attempted in this step
  int qps_pruned = 0;               // tasks skipped by bound pruning (not attempted)
  int qps_feasible = 0;             // of those, status kSolved
  /// Index of the applied stored sequence in the map; -1 = the shifted previous sequence or a
  /// fallback.
  int chosen_index = -1;
  bool shifted_chosen = false;  // the shifted previous sequence won
  bool state_refused = false;   // Fallback(): no usable state this period (Step never sets it)
  bool uncovered = false;       // x lies in no stored region (reliability.md item 6)
  /// Parametric map (n_theta > 0): theta (the last n_theta coordinates of the stored state)
  /// differs from that of the previous accepted state (docs/parametric.md).
  bool theta_changed = false;
  /// theta changed and the shifted previous sequence's QP was not feasible at the new (x, theta):
  /// the previous plan was dropped before the fallbacks, so the step is a tau = 0 step (its
  /// inputs, planned for the old theta, are never applied).
  bool fresh_start = false;
  Fallback fallback = Fallback::kNone;
  /// Status of the applied QP; after a fallback, the last failing QP's status (kNotSolved if
  /// no QP ran).
  QpStatus status = QpStatus::kNotSolved;
  double total_time_s = 0.0;  // whole step (FinishReport's work not included)
  double membership_time_s = 0.0;
  /// report_after_command: candidates, candidates_complete and uncovered are not final until
  /// Controller::FinishReport() (report_time_s: its time).
  bool report_pending = false;
  double report_time_s = 0.0;
  std::vector<double> qp_times_s;     // per QP attempted, in order (shifted first)
  std::vector<QpStatus> qp_statuses;  // per QP attempted
  std::vector<double> qp_costs;       // per QP attempted (+inf unless solved)
  std::vector<int> qp_indices;        // per QP: stored index, -1 for the shifted sequence
  std::vector<double> qp_bounds;      // per QP: its unconstrained minimum J_z(x) (<= its cost)
};

/// Counters since construction or Reset().
struct ControllerStatistics {
  std::int64_t steps = 0;  // Step() and Fallback() calls that answered (a throw is no step)
  std::int64_t refused_states = 0;  // Fallback() calls: periods with no usable state
  std::int64_t uncovered_states = 0;
  std::int64_t qps_solved = 0;
  std::int64_t qps_pruned = 0;   // tasks skipped by bound pruning
  std::int64_t qp_failures = 0;  // attempted QPs not kSolved
  std::int64_t lazy_stops = 0;   // steps whose lazy membership stopped early
  std::int64_t fallback_shifted_plan = 0;
  std::int64_t fallback_lqr = 0;
  std::int64_t fallback_safe_default = 0;
  std::int64_t theta_changes = 0;  // accepted steps whose theta differed from the previous one
  std::int64_t fresh_starts = 0;   // of those: the plan dropped (StepResult::fresh_start)
  std::int64_t shifted_condensed_online = 0;  // cache misses (allocating steps)
  int prepared_qps = 0;                       // workspaces set up (stored + shifts + cache)
  int distinct_sequences = 0;                 // distinct mode sequences among the stored ones
  std::int64_t prewarms = 0;                  // Prewarm() calls
  /// Regions tested row by row at every step: prefilter off, or a vertex box not proved (by a
  /// DAQP infeasibility certificate at load) to contain the region.
  int unboxed_regions = 0;
  /// Regions stored in vertex form (tested by NearestInHull).
  int vertex_form_regions = 0;
  /// Supporting halfspaces of the vertex-form regions found at load (with membership_prefilter):
  /// they separate each from the other regions' vertices in its box.
  int load_separators = 0;
  /// NearestInHull membership queries run (vertex-form regions whose box contained x and whose
  /// last separating hyperplane did not separate x).
  std::int64_t hull_queries = 0;
  /// Vertex-form regions whose box contained x but which were proved not to contain it without a
  /// query: by their last separating hyperplane (from an earlier query that found a state
  /// outside), by the box in the principal axes of their vertices or by a load separator.
  std::int64_t hull_separated = 0;
  /// Vertex-form regions proved to contain x by the corral of their last "inside" answer (at
  /// most n + 1 of their vertices), without a query on all their vertices.
  std::int64_t hull_corral_hits = 0;
  /// Bytes held by what the load built (docs/cpp-core.md, "Memory"): the prepared QPs (their
  /// condensed matrices and solver workspaces, the solver's internal copies included; DAQP's
  /// counted from its allocation sizes, OSQP's estimated), the shifted cache's QPs, the dual
  /// cuts, the hash index, the region index (rows, boxes, axes, load separators), the region
  /// cache, the vertex costs and the step buffers. Not the map itself.
  double workspace_bytes = 0.0;
  /// QP solves at load (vertex costs and dual-cut anchors, BuildSequenceBound): at most
  /// (vertices + kMaxDualCutsPerRegion) per region, linear in the map.
  std::int64_t load_qp_solves = 0;
  /// Dual cuts kept at load (at most kMaxDualCutsPerRegion per region).
  std::int64_t load_dual_cuts = 0;
  /// Shifts of stored sequences left to on-demand condensing by workspace_memory_mb.
  int shifts_not_prepared = 0;
  // Latency of the last min(steps, kLatencyWindow) steps, seconds.
  double latency_p50_s = 0.0;
  double latency_p99_s = 0.0;
  double latency_max_s = 0.0;
};

/// The controller. Step(), Fallback() and Reset() must be called from one thread at a time.
class Controller {
 public:
  /// Loads nothing: takes a parsed map. Condenses and sets up the QP of every stored sequence
  /// (and, with prepare_shifts, of their shifts) and starts settings.threads - 1 workers.
  /// @throws std::invalid_argument for a null map or invalid settings,
  ///         std::runtime_error if a solver setup fails.
  Controller(std::shared_ptr<const ModeSequenceMap> map,
             const ControllerSettings& settings = ControllerSettings());
  ~Controller();
  Controller(const Controller&) = delete;
  Controller& operator=(const Controller&) = delete;

  /// One step of Algorithm 1 at state x (see the file comment). The returned reference stays
  /// valid until the next Step()/Fallback()/Reset(). No allocation (but on the error path).
  /// @throws std::invalid_argument naming what is wrong ("Controller::Step: x has 3 entries, the
  ///         map's state has 2", "Controller::Step: x[1] is not finite (nan)") when x does not
  ///         have n entries or has a NaN/Inf entry; the controller is then unchanged (no step, no
  ///         plan change, no statistic, the last result still valid).
  const StepResult& Step(const Eigen::Ref<const Eigen::VectorXd>& x, std::int64_t utime = 0);
  /// Same, for a raw array of `size` doubles (also throws for a null x).
  const StepResult& Step(const double* x, int size, std::int64_t utime = 0);
  /// A step of a parametric map (ModeSequenceMap::n_theta > 0, docs/parametric.md) at physical
  /// state x (n - n_theta entries) and environment parameters theta (n_theta entries): the step
  /// at the stored state (x, theta). No allocation (but on the error path).
  /// @throws std::invalid_argument as Step(x), naming x or theta: any theta on a fixed map, a
  ///         theta of the wrong size, a non-finite entry, or a parameter outside
  ///         [theta_lower, theta_upper] (named, with its box).
  const StepResult& Step(const Eigen::Ref<const Eigen::VectorXd>& x,
                         const Eigen::Ref<const Eigen::VectorXd>& theta, std::int64_t utime = 0);
  /// No usable state this period (none arrived, or the loop refused the one that did): the
  /// fallback chain without a state, exactly what a step at a refused state did before issue 25:
  /// the shifted previous plan while it lasts (its next input), else the safe default input (the
  /// terminal LQR law needs a state: never here; the plan is then forgotten). A counted step
  /// with state_refused = true (refused_states), candidates = 0 and no QP; utime is copied into
  /// the result. No allocation; never throws. The reference stays valid as Step()'s.
  const StepResult& Fallback(std::int64_t utime = 0);
  /// Whether theta is acceptable for Step(x, theta): n_theta entries, finite, inside the box.
  bool ThetaValid(const Eigen::Ref<const Eigen::VectorXd>& theta) const;

  /// For a paced loop: call shortly before the next state is expected (e.g. 0.3-1 ms ahead: long
  /// enough for the warm-up to end before it). Wakes the workers (they spin worker_spin_s from
  /// the end of the warm-up, so until the step; not with max_qps = 1, which never uses them),
  /// finishes a pending report, and brings the data of the coming step into cache by the work
  /// the step does before its command, at the state the plan predicts: the shifted sequence's QP
  /// (first, as the step does with bound pruning), the membership scan (the lazy one with lazy
  /// membership; the exact uncovered test if it finds nothing, unless report_after_command; no
  /// scan when the shifted sequence fills the task list with report_after_command) and the QP of
  /// one other candidate (the first in the order, if the scan found one and the task list has a
  /// slot for it; at most 2 QPs; their warm starts then fit the coming step). Stops when `budget_s`
  /// of wall clock is spent (checked between regions and QPs; one QP or hull query may run past
  /// it), so that it ends before the state is due: pass what is left of the lead less a margin (<=
  /// 0: only wake the workers; NaN: kDefaultPrewarmBudgetS; at most 1 s). Changes no plan and no
  /// statistics but `prewarms` (and those of a pending report, which it finishes first);
  /// allocation-free; never throws.
  void Prewarm(double budget_s = ControllerSettings::kDefaultPrewarmBudgetS);

  /// Call after the command went out: finishes the last step's report (report_after_command;
  /// nothing if none is pending): its candidates, candidates_complete and uncovered become final
  /// in the StepResult that Step() returned. It also condenses the QP of the plan's shifted
  /// sequence (which the next step solves first) when it is neither prepared at load nor
  /// cached, so that a memory budget too small for every shift (workspace_memory_mb) keeps that
  /// work off the next step (then it allocates; counted in shifted_condensed_online). Step(),
  /// Prewarm() and Reset() finish a pending report first if the caller did not (without that
  /// condensing: they stay as they were).
  void FinishReport();

  /// Forgets the previous plan (the next step is a tau = 0 step) and the statistics.
  void Reset();

  ControllerStatistics Statistics() const;
  const ModeSequenceMap& map() const { return *map_; }
  const ControllerSettings& settings() const { return settings_; }
  /// Testing hook: make every QP solve fail (kForcedFailure) from now on, or stop doing so.
  void SetForceSolverFailure(bool on);

  /// Indices of the stored regions containing x (the map Z_f(x)), in map order, by the plain
  /// test of every region (StoredSequence::Contains: the rows, or the distance to
  /// conv(vertices) in vertex form; no prefilter, no deduplication). Allocates.
  std::vector<int> Candidates(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  /// The QP order of a tau = 0 step at x: distinct candidates (first region of each sequence),
  /// ordered by settings().candidate_order, with their bounds J_z(x). Allocates.
  std::vector<std::pair<int, double>> OrderedCandidates(const Eigen::Ref<const Eigen::VectorXd>& x);

 private:
  struct Impl;
  std::shared_ptr<const ModeSequenceMap> map_;
  ControllerSettings settings_;
  std::unique_ptr<Impl> impl_;
  Eigen::VectorXd xtheta_;  // (x, theta) of Step(x, theta), n entries
};

}  // namespace modemap
