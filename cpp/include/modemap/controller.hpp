// Algorithm 1 of the paper: the real-time controller on a mode-sequence map.
//
// Per step at state x: (1) refuse a state of the wrong size or with NaN/Inf; (2) find the stored
// polytopes that contain x (membership: a bounding-box prefilter from the stored vertices, then
// the rows A x <= b + membership_tol of the halfspace-form regions whose box contains x, and for a
// vertex-form region -- conv(vertices), map-format.md version 2 -- the Euclidean distance from x
// to conv(vertices) <= membership_tol, by NearestInHull as a membership query with a workspace
// reserved at load; its box, the vertex box relaxed by membership_tol, is exact and needs no
// certificate; before the query, the region's last separating hyperplane -- from the last
// query that found a state outside it, kept across steps and Reset() -- may prove x outside in
// O(n), then the box in the principal axes of its vertices (exact too) in O(n^2): savings of
// work that never change a result); several polytopes of one
// mode sequence count once (the first in map order that contains x names it); (3) solve, on a persistent worker
// pool, first the QP of the shifted previous sequence (z_1, ..., z_{N-1}, mode 1) if there is
// one, then the QPs of the candidates in the candidate order (a candidate equal to the shifted
// sequence is not solved twice), stopping after `max_qps` QPs or when the time budget runs out;
// (4) apply u_0 of the cheapest solved QP, ties going to the earlier one in that order. If no QP
// was solved, the fallbacks of reliability.md item 5 run in order: the shifted previous plan (its
// next input), the terminal LQR law u = K x if x is in X_g, the safe default input.
//
// Candidate order (CandidateOrder). kCost is the default (below). kInterval sorts by an estimate inside an interval
// known to hold the QP's cost: at the bottom L_z(x) = J_z(x) + max(0, max_j a_j'x - b_j),
// kCost's lower bound J_z(x) (below) raised by the sequence's dual cuts (DualCut, condensing.hpp:
// weak duality with the multipliers of its QP at one anchor per stored vertex, 30 % of the way
// from the vertex to its region's vertex mean; exact at the anchors; O(cuts n) per candidate), at
// the top U_z(x) = sum_i w_i J_z(v_i) -- J_z (the QP's optimal cost) is convex on X_f^z and every
// stored vertex v_i of a region lies in X_f^z, so for convex weights w with x = sum_i w_i v_i the
// cost is at most U_z(x). The key is the geometric mean sqrt(L_z(x) U_z(x)) (at least L_z(x)),
// or J_z(x) itself where the unconstrained minimizer is feasible (then J_z(x) is the cost);
// candidates without a finite U_z(x) (a vertex QP not solved) go last, by L_z(x); ties by map
// index. In this order L_z(x) is also the bound of bound pruning and of the shifted-first scan
// (StepResult::qp_bounds). The vertex costs J_z(v_i) and the cuts are solved once at load (by
// DAQP whatever the backend, on `threads` threads); w are
// the corral weights of the membership query at x on the region's vertices (a fresh query, so
// the key depends only on x and the region; a halfspace-form region gets one too). When the
// order decides which QPs run -- max_qps > 0 and more candidates other than the shifted
// sequence than the QPs left for them -- U_z(x) is the tightest such bound, the convex envelope
// of the vertex costs at x (ConvexEnvelopeAt: a simplex from that corral, at most 8 (n + 1)
// pivots). Unlike J_z(x), U_z(x) sees the constraints (contact forces, friction), which is what
// decides the cost of a contact sequence.
// kCost (the default) sorts the candidates by the lower bound L_z(x): the unconstrained minimum
// of their condensed QP, J_z(x) = x'S_z x + 2 s_z'x + r_z with S_z = Y - F'H^-1 F,
// s_z = y - F'H^-1 f, r_z = y0 - f'H^-1 f (a lower bound of the QP's cost, O(n^2)), raised by
// the sequence's dual cuts as above (solved at load; the vertex costs are not needed), the
// candidates whose
// unconstrained minimizer -H^-1 (F x + f) is feasible first (T_z x <= t_z + membership_tol,
// T_z = -(G H^-1 F + E), t_z = w + G H^-1 f, O(rows n): their J_z(x) is their QP cost), ties by
// map index; all of it precomputed at load. kMap keeps map order.
// python/modemap/controller.py implements the same rules.
//
// Lazy membership (lazy_membership, with max_qps > 0): the same QPs in the same order with less
// membership work. Every region first meets only its vertex box (without a bound from the
// shifted sequence also the other exact prefilters of a vertex-form region: its cached
// separating hyperplane, principal-axes box and load separators); with kCost the order key
// (tight, J_z(x)) of every sequence with a surviving region is computed, once, and sorted, then
// sequence by sequence in that order the other prefilters (with that bound) and the expensive
// tests (rows, corral, hull query) run in that
// order -- a sequence's surviving regions in map order, the first containing x names it -- a
// group of sequences with an exactly equal key at once (then sorted by that first region, as the
// full order does), and stop after the group in which max_qps - 1 (max_qps without a previous
// plan) candidates other than the shifted sequence are found; with kMap the regions are tested in
// map order and the scan stops at that many; with kInterval (whose key needs every candidate's
// hull query) only the shortcut below applies, else every region is tested. The shifted
// sequence's regions are tested only when
// the scan did not stop (or first, when no other candidate is needed: max_qps = 1 with a plan).
// StepResult::candidates then counts the candidates found and candidates_complete says whether
// that is all of them (uncovered stays exact: a stopped scan found one).
//
// Shifted first (bound_pruning, with a previous plan): the shifted sequence's QP (task 0) is solved
// before membership, and a sequence whose J_z(x) is >= its cost (plus kPruneMargin relative) is
// not tested at all: it can neither win nor tie (ties go to the earlier task). In a closed loop
// that leaves a few of the ~40 sequences around the equilibrium of the humanoid map.
// StepResult::candidates then counts the tested ones that contain x and candidates_complete is
// false; uncovered stays exact (when none is found, every region is tested until one contains x).
//
// Report after command (report_after_command): some membership work changes no command, only the
// report: the exact uncovered test after a scan pruned by the shifted sequence's cost found
// nothing (the command is the shifted sequence's or a fallback's either way), and, when the
// shifted sequence alone fills the task list (max_qps = 1 with a plan), the scan that counts the
// candidates. Step() leaves it for FinishReport() (report_pending), which a real-time loop calls
// after it has sent the command (modemap-controller does) and Step() or Prewarm() call first if
// it did not. In closed loops on the humanoid map about 9 % of the steps leave every region, and
// their proofs were the 1-QP tail.
//
// Bound pruning (bound_pruning): J_z(x) is a lower bound of the QP's cost, so once the task list
// is fixed, task i is skipped (counted in qps_pruned) when its bound is >= the cheapest cost of
// tasks 0 .. i - threads (plus kPruneMargin relative): such a task can neither win nor tie (ties
// go to the earlier task), so the applied plan is the one of the unpruned list. The thread that
// takes task i waits until tasks 0 .. i - threads are finished (with one thread: all earlier
// tasks), so which tasks are pruned is a function of the input, not of timing.
//
// Determinism: when only max_qps limits the work (time_budget_s = 0), the result depends only on
// the input sequence (Step and Prewarm calls) and the settings, and, without bound_pruning, not on
// the thread count. With bound_pruning another thread count prunes other tasks (the lag above), so
// other QPs keep their warm starts: the same plan is chosen at the same state, its u equal up to
// the solver's rounding (DAQP) or tolerance (OSQP).
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "modemap/map_file.hpp"
#include "modemap/qp_solver.hpp"

namespace modemap {

/// Which fallback produced the applied input (reliability.md item 5).
enum class Fallback { kNone = 0, kShiftedPlan, kLqr, kSafeDefault };
/// nullptr-free names: "none", "shifted_plan", "lqr", "safe_default".
const char* FallbackName(Fallback fallback);

/// Order in which the candidates' QPs are solved (after the shifted previous sequence).
enum class CandidateOrder { kMap = 0, kCost = 1, kInterval = 2 };
/// "map" / "cost" / "interval".
const char* CandidateOrderName(CandidateOrder order);
/// Inverse of CandidateOrderName. @throws std::invalid_argument for any other name.
CandidateOrder ParseCandidateOrder(const std::string& name);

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
  static constexpr double kDefaultWorkspaceMemoryMb = 1024.0;
  static constexpr bool kDefaultLazyMembership = true;
  static constexpr bool kDefaultBoundPruning = true;
  static constexpr bool kDefaultOverlapMembership = true;
  static constexpr bool kDefaultReportAfterCommand = false;
  /// Bound pruning skips a task when bound >= best + kPruneMargin * (1 + |best|): rounding of the
  /// bound or of a solver's cost cannot turn a near-tie into a different choice.
  static constexpr double kPruneMargin = 1e-9;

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
  int qps_solved = 0;         // QPs attempted in this step
  int qps_pruned = 0;         // tasks skipped by bound pruning (not attempted)
  int qps_feasible = 0;       // of those, status kSolved
  /// Index of the applied stored sequence in the map; -1 = the shifted previous sequence or a
  /// fallback.
  int chosen_index = -1;
  bool shifted_chosen = false;  // the shifted previous sequence won
  bool state_refused = false;   // x had the wrong size or NaN/Inf
  bool uncovered = false;       // x lies in no stored region (reliability.md item 6)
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
  std::int64_t steps = 0;
  std::int64_t refused_states = 0;
  std::int64_t uncovered_states = 0;
  std::int64_t qps_solved = 0;
  std::int64_t qps_pruned = 0;   // tasks skipped by bound pruning
  std::int64_t qp_failures = 0;  // attempted QPs not kSolved
  std::int64_t lazy_stops = 0;   // steps whose lazy membership stopped early
  std::int64_t fallback_shifted_plan = 0;
  std::int64_t fallback_lqr = 0;
  std::int64_t fallback_safe_default = 0;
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
  /// Estimated bytes of the prepared workspaces (condensed matrices and solver data).
  double workspace_bytes = 0.0;
  /// Shifts of stored sequences left to on-demand condensing by workspace_memory_mb.
  int shifts_not_prepared = 0;
  // Latency of the last min(steps, kLatencyWindow) steps, seconds.
  double latency_p50_s = 0.0;
  double latency_p99_s = 0.0;
  double latency_max_s = 0.0;
};

/// The controller. Step() and Reset() must be called from one thread at a time.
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

  /// One step of Algorithm 1 at state x (see the file comment). Never throws for bad x: a state
  /// of the wrong size or with NaN/Inf is refused (state_refused) and a fallback is applied.
  /// The returned reference stays valid until the next Step()/Reset().
  const StepResult& Step(const Eigen::Ref<const Eigen::VectorXd>& x, std::int64_t utime = 0);
  /// Same, for a raw array of `size` doubles (size != n is refused like a bad state).
  const StepResult& Step(const double* x, int size, std::int64_t utime = 0);

  /// For a paced loop: call shortly before the next state is expected (e.g. 0.3-1 ms ahead: long
  /// enough for the warm-up to end before it). Wakes the workers (they spin worker_spin_s from
  /// the end of the warm-up, so until the step; not with max_qps = 1, which never uses them),
  /// finishes a pending report, and brings the data of the coming step into cache by the work
  /// the step does before its command, at the state the plan predicts: the shifted sequence's QP
  /// (first, as the step does with bound pruning), the membership scan (the lazy one with lazy
  /// membership; the exact uncovered test if it finds nothing, unless report_after_command; no
  /// scan when the shifted sequence fills the task list with report_after_command) and the QP of
  /// one other candidate (the first in the order, if the scan found one and the task list has a
  /// slot for it; at most 2 QPs; their warm starts then fit the coming step). Stops when `budget_s` of wall clock is spent (checked
  /// between regions and QPs; one QP or hull query may run past it), so that it ends before the
  /// state is due: pass what is left of the lead less a margin (<= 0: only wake the workers; NaN:
  /// kDefaultPrewarmBudgetS; at most 1 s). Changes no plan and no statistics but `prewarms`
  /// (and those of a pending report, which it finishes first); allocation-free; never throws.
  void Prewarm(double budget_s = ControllerSettings::kDefaultPrewarmBudgetS);

  /// Finishes the last step's report (report_after_command; a no-op if none is pending): its
  /// candidates, candidates_complete and uncovered become final in the StepResult that Step()
  /// returned. Step(), Prewarm() and Reset() call it first if the caller did not.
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
};

}  // namespace modemap
