// Algorithm 1 as orchestration over its units (see controller.hpp for the contract and
// docs/cpp-core.md for the layout): the step's phases, Prewarm, the report and the statistics.
#include "modemap/controller.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <stdexcept>
#include <string>

#include "hot_path.hpp"
#include "modemap/candidate_scan.hpp"
#include "modemap/latency_window.hpp"
#include "modemap/region_index.hpp"
#include "modemap/sequence_qp_store.hpp"
#include "modemap/task_pool.hpp"

namespace modemap {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kInf = std::numeric_limits<double>::infinity();
// QPs solved by Prewarm() at the predicted state: the shifted sequence and one candidate.
constexpr int kPrewarmQps = 2;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// An upper bound of the bytes the load keeps besides the prepared QPs (counted in
// workspace_bytes, so the budget leaves room for them): the dual cuts (at most
// kMaxDualCutsPerRegion of n + 1 doubles a region), the vertex costs (kInterval), the region
// index and cache (rows, boxes, axes, separators, corrals: 4 (rows + vertices + 2n + 64) (n + 1)
// doubles a region, a generous bound of RegionIndex::bytes + RegionCache::bytes) and the step
// buffers.
double LoadReserveBytes(const ModeSequenceMap& map, const ControllerSettings& s) {
  const double n = map.n;
  double bytes = 0.0, max_vertices = 1.0;
  for (const StoredSequence& sq : map.sequences) {
    const double v = static_cast<double>(sq.vertices.rows());
    max_vertices = std::max(max_vertices, v);
    bytes += 8.0 * std::min(v, static_cast<double>(kMaxDualCutsPerRegion)) * (n + 1.0);
    if (s.candidate_order == CandidateOrder::kInterval) bytes += 8.0 * v + 32.0;
    bytes += 32.0 * (sq.region.rows() + v + 2.0 * n + 64.0) * (n + 1.0) + 64.0;  // (+ index)
  }
  const double regions = static_cast<double>(map.sequences.size()) + 1.0;
  return bytes + 32.0 * (n + 2.0) * (max_vertices + n + 2.0) +
         8.0 * (6.0 * regions + map.horizon * map.m + 3.0 * n + map.m) + 8.0 * map.horizon;
}

SequenceQpStoreSettings StoreSettings(const ModeSequenceMap& map, const ControllerSettings& s) {
  SequenceQpStoreSettings out;
  out.reserved_bytes = LoadReserveBytes(map, s);
  out.backend = s.backend;
  out.qp = s.qp;
  out.prepare_shifts = s.prepare_shifts;
  out.workspace_memory_mb = s.workspace_memory_mb;
  out.cache_size = s.shifted_cache_size;
  return out;
}

// kInterval: the QP cost at each stored vertex of each region; kCost: the dual cuts only.
std::vector<Eigen::VectorXd> BuildBounds(SequenceQpStore* store, const ControllerSettings& s) {
  std::vector<Eigen::VectorXd> vertex_costs;
  if (s.candidate_order == CandidateOrder::kInterval)
    store->BuildBounds(s.threads, &vertex_costs);
  else if (s.candidate_order == CandidateOrder::kCost)
    store->BuildBounds(s.threads, nullptr);
  return vertex_costs;
}

}  // namespace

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
    throw std::invalid_argument(
        "ControllerSettings.candidate_order must be kMap, kCost or kInterval");
  if (!(workspace_memory_mb > 0.0) || !std::isfinite(workspace_memory_mb))
    throw std::invalid_argument(
        "ControllerSettings.workspace_memory_mb must be positive and finite");
  if (shifted_cache_size < 1)
    throw std::invalid_argument("ControllerSettings.shifted_cache_size must be >= 1");
  if (safe_input.size() != 0 && safe_input.size() != m)
    throw std::invalid_argument("ControllerSettings.safe_input must be empty or have size m = " +
                                std::to_string(m));
  if (safe_input.size() != 0 && !safe_input.allFinite())
    throw std::invalid_argument("ControllerSettings.safe_input must be finite");
  qp.Validate();
}

struct Controller::Impl final : CandidateSink {
  const ModeSequenceMap& map;
  const ControllerSettings& settings;
  const int n, m, N;
  SequenceQpStore store;
  RegionIndex index;
  CandidateScan scan;
  TaskPool pool;
  Plan plan;

  // Step state (sized at construction).
  StepResult result;
  Eigen::VectorXd x_buf, prewarm_x, safe_input;
  // Parametric maps: theta of the last accepted state (theta_changed).
  Eigen::VectorXd last_theta;
  bool have_theta = false;
  std::vector<int> shift_buf, next_shift_buf, prewarm_regions;
  // report_after_command: the report work the last step left (FinishReport).
  enum PendingReport { kNoReport, kReportProof, kReportScan };
  PendingReport pending_report = kNoReport;
  const SequenceQp* report_shifted = nullptr;
  double report_below = kInf;
  // The task list being built from the scan's candidates (AppendCandidates).
  const SequenceQp* list_shifted = nullptr;
  std::size_t listed_candidates = 0;  // scan.candidates()[0, listed_candidates) were considered
  // Overlapped membership in this step: the lazy scan's final groups go to the workers at once.
  bool overlapping = false;
  Clock::time_point step_start;

  // Statistics.
  double plan_bytes = 0.0;  // the step buffers above (estimated)
  ControllerStatistics stats;
  HullCounters hull;
  LatencyWindow latencies{ControllerSettings::kLatencyWindow};

  Impl(const ModeSequenceMap& mp, const ControllerSettings& s)
      : map(mp),
        settings(s),
        n(mp.n),
        m(mp.m),
        N(mp.horizon),
        store(mp, StoreSettings(mp, s)),
        index(mp, s.membership_tol, s.membership_prefilter),
        scan(index, &store, s.candidate_order, BuildBounds(&store, s)),
        pool(s.threads, s.worker_spin_s, s.bound_pruning,
             static_cast<int>(mp.sequences.size()) + 1),
        plan(mp.horizon, mp.m) {
    const int cap = static_cast<int>(mp.sequences.size()) + 1;
    prewarm_regions.reserve(mp.sequences.size());
    prewarm_x = Eigen::VectorXd::Zero(n);
    x_buf = Eigen::VectorXd::Zero(n);
    last_theta = Eigen::VectorXd::Zero(mp.n_theta);
    shift_buf.assign(N, 0);
    next_shift_buf.assign(N, 0);
    safe_input = s.safe_input.size() ? s.safe_input : Eigen::VectorXd::Zero(m);
    result.u = Eigen::VectorXd::Zero(m);
    result.sequence.reserve(N);
    result.qp_times_s.reserve(cap);
    result.qp_statuses.reserve(cap);
    result.qp_costs.reserve(cap);
    result.qp_indices.reserve(cap);
    result.qp_bounds.reserve(cap);
  }

  bool Lazy() const { return settings.lazy_membership && settings.max_qps > 0; }
  int Limit() const {
    return settings.max_qps == 0 ? std::numeric_limits<int>::max() : settings.max_qps;
  }

  // The candidates found since the last call join the task list (the shifted sequence not
  // twice).
  MODEMAP_HOT void AppendCandidates() {
    const std::vector<int>& cands = scan.candidates();
    for (; listed_candidates < cands.size() && pool.HasRoom(); ++listed_candidates) {
      const int k = cands[listed_candidates];
      SequenceQp* p = store.stored(k);
      if (p == list_shifted) continue;
      pool.Append(p, k, scan.bound(k));
    }
  }
  // CandidateSink (overlapped membership): the candidates found so far are final in order.
  MODEMAP_HOT void OnFinal() override {
    if (!overlapping) return;
    AppendCandidates();
    pool.Publish();
  }

  MODEMAP_HOT void ClearResult(std::int64_t utime) {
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
    r.theta_changed = false;
    r.fresh_start = false;
    r.fallback = Fallback::kNone;
    r.status = QpStatus::kNotSolved;
    r.membership_time_s = 0.0;
    r.report_pending = false;
    r.report_time_s = 0.0;
  }

  // A step at x_raw: n finite entries (checked by Controller::Step).
  MODEMAP_HOT const StepResult& Step(const double* x_raw, std::int64_t utime) {
    FinishReport(/*after_command=*/false);  // (a caller's own FinishReport prepared the shift)
    step_start = Clock::now();
    ClearResult(utime);
    ++stats.steps;
    for (int i = 0; i < n; ++i) x_buf[i] = x_raw[i];
    if (map.n_theta > 0) {
      // Theorem 1 holds while theta is constant; a change is handled in ApplyCheapest.
      const auto theta = x_buf.tail(map.n_theta);
      result.theta_changed = have_theta && theta != last_theta;
      if (result.theta_changed) ++stats.theta_changes;
      last_theta = theta;
      have_theta = true;
    }
    pool.NewStep(&x_buf, step_start, settings.time_budget_s);

    // The shifted previous sequence (condensed here on a cache miss, outside membership_time).
    const auto lookup_start = Clock::now();
    SequenceQp* shifted = nullptr;
    if (plan.valid()) {
      plan.Shifted(shift_buf.data());
      shifted = store.Lookup(shift_buf.data(), &stats.shifted_condensed_online);
    }
    // Shifted first (bound_pruning, a plan): its QP, task 0, is solved before membership; a
    // sequence with L_z(x) >= its cost (+ kPruneMargin relative) can neither win nor tie (ties
    // go to the earlier task), so its regions are not tested.
    double below = kInf;
    if (shifted && settings.bound_pruning) {
      pool.RunFirst(shifted, shifted->Bound(x_buf));
      if (pool.status(0) == QpStatus::kSolved) below = PruneThreshold(pool.cost(0));
    }
    const auto membership_start = Clock::now();
    Membership(shifted, below);
    result.membership_time_s =
        Seconds(Clock::now() - membership_start) + Seconds(lookup_start - step_start);
    if (overlapping) {
      OnFinal();
      pool.Finish();
      overlapping = false;
    } else {
      AppendCandidates();
      pool.Run();
    }
    ApplyCheapest();
    Finish();
    return result;
  }

  // No usable state this period (Controller::Fallback): the fallback chain without a state.
  MODEMAP_HOT const StepResult& Fallback(std::int64_t utime) {
    FinishReport(/*after_command=*/false);
    step_start = Clock::now();
    ClearResult(utime);
    ++stats.steps;
    result.state_refused = true;
    ++stats.refused_states;
    ApplyFallbacks(nullptr);
    Finish();
    return result;
  }

  // The membership phase of a step: the task list (shifted sequence first), the candidates in
  // their order -- lazily if the scan may stop, overlapped with the QPs if it can -- and the
  // report (now, or left for FinishReport).
  MODEMAP_HOT void Membership(SequenceQp* shifted, double below) {
    StepResult& r = result;
    const int limit = Limit();
    pool.BeginList(shifted, limit);
    list_shifted = shifted;
    listed_candidates = 0;
    overlapping = settings.overlap_membership && Lazy() && pool.has_workers() &&
                  settings.candidate_order != CandidateOrder::kInterval &&
                  limit - (shifted ? 1 : 0) >= 2;
    if (overlapping) pool.Start();
    const int need = limit - (shifted ? 1 : 0);
    if (Lazy() && need == 0) {
      // The shifted sequence fills the task list: the scan only reports (FinishReport).
      r.candidates = 0;
      r.candidates_complete = false;
      pending_report = kReportScan;
    } else if (Lazy()) {
      bool complete = true;
      r.candidates = scan.Lazy(x_buf, shifted, need, &complete, below, &hull, this);
      r.candidates_complete = complete;
      if (!complete) ++stats.lazy_stops;
    } else {
      scan.Full(x_buf, below, settings.max_qps == 0 ? std::numeric_limits<int>::max() : need,
                shifted, &hull);
      r.candidates = static_cast<int>(scan.candidates().size());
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
  }

  // The cheapest solved QP (ties go to the earlier task) is applied and becomes the plan; else
  // the fallbacks.
  MODEMAP_HOT void ApplyCheapest() {
    StepResult& r = result;
    int best = -1;
    for (int i = 0; i < pool.size(); ++i) {
      if (pool.pruned(i)) {
        ++r.qps_pruned;
        continue;
      }
      if (pool.status(i) == QpStatus::kNotSolved) continue;
      ++r.qps_solved;
      r.qp_times_s.push_back(pool.time(i));
      r.qp_statuses.push_back(pool.status(i));
      r.qp_costs.push_back(pool.cost(i));
      r.qp_indices.push_back(pool.index(i));
      r.qp_bounds.push_back(pool.bound(i));
      if (pool.status(i) == QpStatus::kSolved) {
        ++r.qps_feasible;
        if (best < 0 || pool.cost(i) < pool.cost(best)) best = i;
      } else {
        ++stats.qp_failures;
        r.status = pool.status(i);
      }
    }
    stats.qps_solved += r.qps_solved;
    stats.qps_pruned += r.qps_pruned;
    if (r.theta_changed && plan.valid()) {
      // A new theta: the shifted sequence is kept only if its QP (solved at the new (x, theta),
      // theta being part of the stored state) is feasible; otherwise this is a fresh start
      // (tau = 0): the plan of the old theta is dropped, so that no fallback applies its inputs.
      bool shifted_feasible = false;
      for (int i = 0; i < pool.size(); ++i)
        shifted_feasible = shifted_feasible || (pool.index(i) < 0 && !pool.pruned(i) &&
                                                pool.status(i) == QpStatus::kSolved);
      if (!shifted_feasible) {
        plan.Clear();
        r.fresh_start = true;
        ++stats.fresh_starts;
      }
    }
    if (best < 0) {
      ApplyFallbacks(&x_buf);
      return;
    }
    const QpWorkspace& ws = *pool.qp(best)->ws;
    r.u = ws.u().head(m);
    r.cost = pool.cost(best);
    r.status = QpStatus::kSolved;
    r.chosen_index = pool.index(best);
    r.shifted_chosen = pool.index(best) < 0;
    r.sequence.assign(ws.qp().z.begin(), ws.qp().z.end());
    plan.Adopt(ws.qp().z, ws.u());
  }

  void ApplyFallbacks(const Eigen::VectorXd* x) {
    StepResult& r = result;
    r.cost = kInf;
    r.chosen_index = -1;
    r.shifted_chosen = false;
    r.fallback = ApplyFallback(&plan, map, x, settings.terminal_tol, safe_input, &r.u, &r.sequence);
    switch (r.fallback) {
      case Fallback::kShiftedPlan:
        ++stats.fallback_shifted_plan;
        break;
      case Fallback::kLqr:
        ++stats.fallback_lqr;
        break;
      default:
        ++stats.fallback_safe_default;
    }
  }

  MODEMAP_HOT void Finish() {
    result.total_time_s = Seconds(Clock::now() - step_start);
    latencies.Add(result.total_time_s);
  }

  // The report work of the last step (Step), at its state x_buf: the scan that only counts
  // candidates (kReportScan), then the uncovered decision. `after_command`: left by Step for
  // after its command (report_after_command), timed in report_time_s; else part of the step's
  // membership.
  MODEMAP_HOT void FinishReport(bool after_command = true) {
    if (after_command) PrepareNextShift();
    if (pending_report == kNoReport) return;
    const auto t0 = Clock::now();
    StepResult& r = result;
    if (pending_report == kReportScan) {
      bool complete = true;
      r.candidates = scan.Lazy(x_buf, report_shifted, 0, &complete, report_below, &hull, nullptr);
      r.candidates_complete = complete && !(report_below < kInf);
      if (!complete) ++stats.lazy_stops;
    }
    r.uncovered = r.candidates == 0 &&
                  !(report_below < kInf && scan.AnyContaining(x_buf, report_below, &hull));
    if (r.uncovered) ++stats.uncovered_states;
    pending_report = kNoReport;
    report_shifted = nullptr;
    r.report_pending = false;
    r.report_time_s = after_command ? Seconds(Clock::now() - t0) : 0.0;
  }

  // After the command (the loop's idle time until the next state): the QP of the plan's shifted
  // sequence, which the next step solves first, condensed now if neither prepared at load nor
  // cached, so that a memory budget too small for every shift (workspace_memory_mb) does not put
  // the condensing on the next step's critical path. Counted in shifted_condensed_online; a
  // failing setup is left to the next step (which reports it as it always did).
  void PrepareNextShift() {
    if (!plan.valid()) return;
    plan.Shifted(next_shift_buf.data());
    if (store.Find(next_shift_buf.data())) return;
    try {
      store.Lookup(next_shift_buf.data(), &stats.shifted_condensed_online);
    } catch (const std::exception&) {
    }
  }

  void Prewarm(double budget_s) {
    ++stats.prewarms;
    const auto start = Clock::now();
    WakeWorkers();
    FinishReport(/*after_command=*/false);  // (before the warm-up: it shares its buffers)
    if (std::isnan(budget_s)) budget_s = ControllerSettings::kDefaultPrewarmBudgetS;
    if (!(budget_s > 0.0)) return;  // too late for any warm-up: the workers are awake
    budget_s = std::min(budget_s, 1.0);
    Deadline deadline;
    deadline.on = true;
    deadline.at = start + std::chrono::duration_cast<Clock::duration>(
                              std::chrono::duration<double>(budget_s));
    scan.SetDeadline(deadline);
    PrewarmWork(deadline);
    scan.SetDeadline(Deadline());
    WakeWorkers();  // again: they spin worker_spin_s from the end of the warm-up
  }

  // Not with max_qps = 1, where every step runs its one task on the calling thread.
  void WakeWorkers() {
    if (settings.max_qps != 1) pool.Wake();
  }

  // Prewarm's work, the step's at the predicted state, until the deadline. Its membership work
  // counts in a scratch HullCounters: Prewarm changes no statistics but `prewarms`.
  void PrewarmWork(const Deadline& deadline) {
    // The state the plan predicts (nominal model, mode z_0 of the plan); else the last state.
    prewarm_x = x_buf;
    SequenceQp* shifted = nullptr;
    if (plan.valid()) {
      plan.Predict(map, x_buf, &prewarm_x);
      plan.Shifted(shift_buf.data());
      shifted = store.Find(shift_buf.data());  // never condenses (Find does not allocate)
    }
    // As the step: with bound pruning the shifted sequence's QP first, its cost the bound below
    // which the membership scan tests (at most kPrewarmQps QPs in all).
    int solved = 0;
    double below = kInf;
    if (shifted) {
      if (shifted->ws->Solve(prewarm_x, 0.0) == QpStatus::kSolved && settings.bound_pruning)
        below = PruneThreshold(shifted->ws->cost());
      ++solved;
    }
    HullCounters scratch;
    // What the step does before its command: with report_after_command neither the uncovered
    // proof nor, when the shifted sequence fills the task list, the scan (FinishReport's).
    const bool proof = !settings.report_after_command;
    prewarm_regions.clear();
    if (Lazy() && shifted && settings.max_qps == 1 && settings.report_after_command) {
      // nothing: the step's scan only reports
    } else if (Lazy()) {
      // The membership work the step will do there; then the QPs of its task list's head.
      bool complete = true;
      const int found = scan.Lazy(prewarm_x, shifted, settings.max_qps - (shifted ? 1 : 0),
                                  &complete, below, &scratch, nullptr);
      prewarm_regions.assign(scan.candidates().begin(), scan.candidates().end());  // reserved
      if (found == 0 && below < kInf && proof) scan.AnyContaining(prewarm_x, below, &scratch);
    } else {
      scan.Membership(prewarm_x, &prewarm_regions, below, &scratch);
      if (prewarm_regions.empty() && below < kInf && proof)
        scan.AnyContaining(prewarm_x, below, &scratch);
    }
    if (shifted && settings.max_qps == 1) return;  // (no candidate QP follows)
    for (int k : prewarm_regions) {
      if (solved >= kPrewarmQps || deadline.Expired()) break;
      SequenceQp* p = store.stored(k);
      if (p == shifted) continue;
      volatile double sink = p->Bound(prewarm_x);
      (void)sink;
      p->ws->Solve(prewarm_x, 0.0);
      ++solved;
    }
  }

  void Reset() {
    FinishReport(/*after_command=*/false);
    plan.Clear();
    plan_bytes =
        8.0 * (static_cast<double>(map.sequences.size() + 1) * 6 + N * m + n * 3 + m) + 4.0 * N * 2;
    have_theta = false;
    stats = ControllerStatistics();
    hull = HullCounters();
    latencies.Clear();
  }

  ControllerStatistics Statistics() {
    ControllerStatistics s = stats;
    s.prepared_qps = store.prepared();
    s.distinct_sequences = store.distinct();
    s.unboxed_regions = index.unboxed_regions();
    s.vertex_form_regions = index.vertex_form_regions();
    s.load_separators = index.load_separators();
    s.hull_queries = hull.queries;
    s.hull_separated = hull.separated;
    s.hull_corral_hits = hull.corral_hits;
    // Everything built at load (docs/cpp-core.md, "Memory").
    s.workspace_bytes = store.workspace_bytes() + static_cast<double>(index.bytes()) +
                        static_cast<double>(scan.bytes()) + plan_bytes;
    s.load_qp_solves = store.load_work().qp_solves;
    s.load_dual_cuts = store.load_work().cuts;
    s.shifts_not_prepared = store.shifts_not_prepared();
    s.latency_p50_s = latencies.Percentile(0.50);
    s.latency_p99_s = latencies.Percentile(0.99);
    s.latency_max_s = latencies.Percentile(1.0);  // (the window's)
    return s;
  }
};

Controller::Controller(std::shared_ptr<const ModeSequenceMap> map,
                       const ControllerSettings& settings)
    : map_(std::move(map)), settings_(settings) {
  if (!map_) throw std::invalid_argument("Controller: map is null");
  settings_.Validate(map_->m);
  try {
    impl_ = std::make_unique<Impl>(*map_, settings_);
  } catch (const OutOfMemoryError&) {
    throw;
  } catch (const std::bad_alloc&) {
    throw OutOfMemoryError(
        "out of memory building the controller (region index, candidate scan, task pool or "
        "step buffers; " +
        std::to_string(map_->sequences.size()) + " regions)");
  }
  xtheta_ = Eigen::VectorXd::Zero(map_->n);
}

bool Controller::ThetaValid(const Eigen::Ref<const Eigen::VectorXd>& theta) const {
  if (map_->n_theta == 0 || theta.size() != map_->n_theta) return false;
  for (Eigen::Index i = 0; i < theta.size(); ++i)
    if (!(theta[i] >= map_->theta_lower[i] && theta[i] <= map_->theta_upper[i])) return false;
  return true;  // (a NaN fails both comparisons)
}

namespace {

// The error path of Step's argument checks (it may allocate: the message).
std::string Shown(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[32];  // the shortest of %.15g .. %.17g that reads back as v
  for (int digits = 15; digits <= 17; ++digits) {
    std::snprintf(buf, sizeof buf, "%.*g", digits, v);
    if (std::strtod(buf, nullptr) == v) break;
  }
  return buf;
}

[[noreturn]] void ThrowSize(const char* name, Eigen::Index size, const std::string& expected) {
  throw std::invalid_argument(std::string("Controller::Step: ") + name + " has " +
                              std::to_string(size) + (size == 1 ? " entry, " : " entries, ") +
                              expected);
}

// Throws unless v[0, size) is finite, naming the first entry that is not ("x[1]").
void CheckFinite(const char* name, const double* v, Eigen::Index size) {
  for (Eigen::Index i = 0; i < size; ++i)
    if (!std::isfinite(v[i]))
      throw std::invalid_argument(std::string("Controller::Step: ") + name + "[" +
                                  std::to_string(i) + "] is not finite (" + Shown(v[i]) + ")");
}

}  // namespace

const StepResult& Controller::Step(const Eigen::Ref<const Eigen::VectorXd>& x,
                                   const Eigen::Ref<const Eigen::VectorXd>& theta,
                                   std::int64_t utime) {
  const ModeSequenceMap& mp = *map_;
  const int nx = mp.n - mp.n_theta;
  if (mp.n_theta == 0)
    throw std::invalid_argument(
        "Controller::Step: theta given, but the map has no parameters (a fixed map: call "
        "Step(x))");
  if (theta.size() != mp.n_theta)
    ThrowSize("theta", theta.size(),
              "the map has " + std::to_string(mp.n_theta) +
                  (mp.n_theta == 1 ? " parameter" : " parameters"));
  if (x.size() != nx)
    ThrowSize("x", x.size(),
              "the map's physical state has " + std::to_string(nx) +
                  " (n = " + std::to_string(mp.n) + " with " + std::to_string(mp.n_theta) +
                  (mp.n_theta == 1 ? " parameter)" : " parameters)"));
  CheckFinite("x", x.data(), x.size());
  CheckFinite("theta", theta.data(), theta.size());
  for (int i = 0; i < mp.n_theta; ++i)
    if (!(theta[i] >= mp.theta_lower[i] && theta[i] <= mp.theta_upper[i]))
      throw std::invalid_argument(
          "Controller::Step: theta[" + std::to_string(i) + "], parameter '" +
          (i < static_cast<int>(mp.parameter_names.size()) ? mp.parameter_names[i]
                                                           : std::string("?")) +
          "' = " + Shown(theta[i]) + " is outside its box [" + Shown(mp.theta_lower[i]) + ", " +
          Shown(mp.theta_upper[i]) + "]");
  xtheta_.head(nx) = x;
  xtheta_.tail(mp.n_theta) = theta;
  return impl_->Step(xtheta_.data(), utime);
}

Controller::~Controller() = default;

const StepResult& Controller::Step(const Eigen::Ref<const Eigen::VectorXd>& x, std::int64_t utime) {
  return Step(x.data(), static_cast<int>(x.size()), utime);
}

const StepResult& Controller::Step(const double* x, int size, std::int64_t utime) {
  if (size != map_->n) ThrowSize("x", size, "the map's state has " + std::to_string(map_->n));
  if (x == nullptr && size > 0) throw std::invalid_argument("Controller::Step: x is null");
  CheckFinite("x", x, size);
  return impl_->Step(x, utime);
}

const StepResult& Controller::Fallback(std::int64_t utime) { return impl_->Fallback(utime); }

void Controller::Reset() { impl_->Reset(); }

void Controller::FinishReport() { impl_->FinishReport(); }

void Controller::Prewarm(double budget_s) { impl_->Prewarm(budget_s); }

std::vector<std::pair<int, double>> Controller::OrderedCandidates(
    const Eigen::Ref<const Eigen::VectorXd>& x) {
  std::vector<std::pair<int, double>> out;
  if (x.size() != map_->n || !x.allFinite()) return out;
  const Eigen::VectorXd xv = x;
  const int need = settings_.max_qps == 0 ? std::numeric_limits<int>::max() : settings_.max_qps;
  impl_->scan.Full(xv, kInf, need, nullptr, &impl_->hull);
  for (int k : impl_->scan.candidates()) out.emplace_back(k, impl_->scan.bound(k));
  return out;
}

void Controller::SetForceSolverFailure(bool on) { impl_->store.SetForceFailure(on); }

ControllerStatistics Controller::Statistics() const { return impl_->Statistics(); }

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
