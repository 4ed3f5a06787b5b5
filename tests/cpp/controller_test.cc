#include "modemap/controller.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <new>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/pwa_model.hpp"
#include "test_util.h"

// Allocation counter: every operator new and every malloc/calloc/realloc of the process (OSQP and
// DAQP allocate with malloc) is counted while g_counting is on. Not with the sanitizers, which
// own malloc.
namespace {
std::atomic<bool> g_counting{false};
std::atomic<long> g_allocations{0};
inline void Count() {
  if (g_counting.load(std::memory_order_relaxed))
    g_allocations.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

#ifndef MODEMAP_SANITIZE
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void __libc_free(void*);
void* malloc(std::size_t n) {
  Count();
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  Count();
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  Count();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
}
void* operator new(std::size_t n) {
  Count();
  void* p = __libc_malloc(n ? n : 1);
  if (!p) throw std::bad_alloc();
  return p;
}
void* operator new[](std::size_t n) { return operator new(n); }
void operator delete(void* p) noexcept { __libc_free(p); }
void operator delete[](void* p) noexcept { __libc_free(p); }
void operator delete(void* p, std::size_t) noexcept { __libc_free(p); }
void operator delete[](void* p, std::size_t) noexcept { __libc_free(p); }
#endif

namespace modemap {
namespace {

std::shared_ptr<const ModeSequenceMap> Map() {
  return std::make_shared<const ModeSequenceMap>(LoadMap(test::TestMapPath()));
}

// Fig. 6 initial states: q = 0.095, qdot = -0.5 + 0.05 i.
std::vector<Eigen::VectorXd> Fig6States() {
  std::vector<Eigen::VectorXd> out;
  for (int i = 0; i < 17; ++i) out.push_back(Eigen::Vector2d(0.095, -0.5 + 0.05 * i));
  return out;
}

struct Trace {
  std::vector<double> u;
  std::vector<std::vector<int>> z;
  std::vector<int> fallback;
};

Trace ClosedLoop(Controller* c, const PwaModel& model, Eigen::VectorXd x, int steps) {
  Trace tr;
  c->Reset();
  for (int t = 0; t < steps; ++t) {
    const StepResult& r = c->Step(x);
    tr.u.push_back(r.u[0]);
    tr.z.push_back(r.sequence);
    tr.fallback.push_back(static_cast<int>(r.fallback));
    int mode = model.ActiveMode(x, r.u);
    if (mode < 0) break;
    x = model.StepMode(mode, x, r.u);
  }
  return tr;
}

TEST(ControllerTest, DeterministicAcrossThreadCounts) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  for (int max_qps : {1, 2, 0}) {
    ControllerSettings s1;
    s1.max_qps = max_qps;
    s1.threads = 1;
    s1.bound_pruning = false;  // its lag is the thread count (see LazyAndPruningMatchTheFullPath)
    ControllerSettings s2 = s1;
    s2.threads = 2;
    Controller c1(map, s1), c2(map, s2);
    for (const auto& x0 : Fig6States()) {
      Trace a = ClosedLoop(&c1, model, x0, 40);
      Trace b = ClosedLoop(&c2, model, x0, 40);
      EXPECT_EQ(a.u, b.u) << "max_qps " << max_qps;
      EXPECT_EQ(a.z, b.z);
      EXPECT_EQ(a.fallback, b.fallback);
    }
  }
}

// Many QPs per step: a map holding all 2^N sequences, each with the whole box as region (exact
// hybrid MPC by enumeration); 1 and 2 threads must agree exactly and equal the cheapest QP.
// The cost order of QPs [first, end): candidates whose bound is their cost (unconstrained
// minimizer feasible) first, each group by increasing bound.
bool InCostOrder(const std::vector<double>& bounds, const std::vector<double>& costs,
                 std::size_t first = 0) {
  auto tight = [&](std::size_t i) {
    return std::isfinite(costs[i]) &&
           std::abs(costs[i] - bounds[i]) <= 1e-7 * (1.0 + std::abs(costs[i]));
  };
  std::size_t i = first;
  while (i < bounds.size() && tight(i)) ++i;
  const std::size_t split = i;
  for (std::size_t j = first; j + 1 < split; ++j)
    if (bounds[j] > bounds[j + 1]) return false;
  for (std::size_t j = split; j < bounds.size(); ++j) {
    if (tight(j)) return false;
    if (j + 1 < bounds.size() && bounds[j] > bounds[j + 1]) return false;
  }
  return true;
}

std::shared_ptr<const ModeSequenceMap> AllSequencesMap(const std::string& path) {
  ModeSequenceMap all = LoadMap(path);
  const StoredSequence box_template = all.sequences.front();
  all.sequences.clear();
  const int N = all.horizon;
  for (int code = 0; code < (1 << N); ++code) {
    StoredSequence s;
    for (int t = 0; t < N; ++t) s.modes.push_back((code >> t) & 1);
    s.region.A.resize(4, 2);
    s.region.A << 1, 0, 0, 1, -1, 0, 0, -1;
    s.region.b = Eigen::Vector4d::Constant(10.0);
    s.vertices = box_template.vertices;
    all.sequences.push_back(std::move(s));
  }
  return std::make_shared<const ModeSequenceMap>(std::move(all));
}

TEST(ControllerTest, PoolSolvesManyQpsDeterministically) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = AllSequencesMap(path);
  const int N = map->horizon;
  ControllerSettings s1;
  s1.prepare_shifts = false;
  s1.bound_pruning = false;  // every QP
  ControllerSettings s2 = s1;
  s2.threads = 2;
  Controller c1(map, s1), c2(map, s2);
  // The regions (boxes) are not the hulls of the vertices copied in: no prefilter for them.
  EXPECT_EQ(c1.Statistics().unboxed_regions, 1 << N);
  for (const auto& x : Fig6States()) {
    c1.Reset();
    c2.Reset();
    const StepResult& a = c1.Step(x);
    std::vector<double> costs_a = a.qp_costs;
    Eigen::VectorXd ua = a.u;
    std::vector<int> za = a.sequence;
    const StepResult& b = c2.Step(x);
    ASSERT_EQ(b.qps_solved, 1 << N);
    EXPECT_EQ(b.qp_costs, costs_a);
    EXPECT_EQ(b.sequence, za);
    EXPECT_EQ(b.u, ua);
    double best = *std::min_element(costs_a.begin(), costs_a.end());
    EXPECT_EQ(b.cost, best);
  }
}

TEST(ControllerTest, MoreQpsNeverCostMore) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings one, all;
  one.max_qps = 1;
  all.bound_pruning = false;  // every candidate's QP
  Controller c1(map, one), call(map, all);
  for (const auto& seq : map->sequences) {
    Eigen::VectorXd x = seq.vertices.colwise().mean().transpose();
    c1.Reset();
    call.Reset();
    const StepResult& r1 = c1.Step(x);
    double cost1 = r1.cost;
    const StepResult& ra = call.Step(x);
    ASSERT_EQ(ra.fallback, Fallback::kNone);
    EXPECT_LE(ra.cost, cost1 + 1e-9);
    EXPECT_EQ(ra.qps_solved, ra.candidates);
    // The chosen plan is the cheapest of the QPs solved, not merely the first feasible one.
    ASSERT_FALSE(ra.qp_costs.empty());
    EXPECT_EQ(ra.cost, *std::min_element(ra.qp_costs.begin(), ra.qp_costs.end()));
  }
}

#ifndef MODEMAP_SANITIZE
TEST(ControllerTest, PreparedStepsDoNotAllocate) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  struct Case {
    QpBackend backend;
    int threads;
    bool polish;
    int max_qps;  // > 0: lazy membership; bound pruning is on in every case
  };
  for (Case cs : {Case{QpBackend::kDaqp, 1, true, 0}, Case{QpBackend::kDaqp, 2, true, 0},
                  Case{QpBackend::kOsqp, 1, false, 0}, Case{QpBackend::kOsqp, 1, true, 0},
                  Case{QpBackend::kOsqp, 2, true, 0}, Case{QpBackend::kDaqp, 1, true, 2},
                  Case{QpBackend::kDaqp, 2, true, 3}, Case{QpBackend::kOsqp, 2, true, 2}}) {
    ControllerSettings s;
    s.backend = cs.backend;
    s.threads = cs.threads;
    s.qp.osqp_polish = cs.polish;
    s.max_qps = cs.max_qps;
    Controller c(map, s);
    long steps = 0;
    for (const auto& x0 : Fig6States()) {
      Eigen::VectorXd x = x0;
      c.Reset();
      Eigen::VectorXd u(1);
      for (int t = 0; t < 30; ++t) {
        g_allocations = 0;
        g_counting = true;
        if (t % 2 == 1) c.Prewarm();  // a paced loop's pre-warming allocates nothing either
        const StepResult& r = c.Step(x);
        g_counting = false;
        EXPECT_EQ(g_allocations.load(), 0)
            << QpBackendName(cs.backend) << " threads " << cs.threads << " step " << t;
        ++steps;
        u = r.u;
        int mode = model.ActiveMode(x, u);
        if (mode < 0) break;
        x = model.StepMode(mode, x, u);
      }
      // Periods without a state (the LCM program's Fallback()): the shifted plan, then the
      // safe default, allocation-free too.
      g_allocations = 0;
      g_counting = true;
      for (int k = 0; k <= map->horizon; ++k) c.Fallback(k);
      g_counting = false;
      EXPECT_EQ(g_allocations.load(), 0) << QpBackendName(cs.backend) << " Fallback()";
    }
    EXPECT_EQ(c.Statistics().shifted_condensed_online, 0);
    EXPECT_GT(c.Statistics().prewarms, 5);  // since the last Reset()
    EXPECT_GT(steps, 100);
  }
}

#endif

TEST(ControllerTest, ForcedSolverFailureUsesShiftedPlanThenTerminalOrDefault) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  Controller c(map);
  Eigen::VectorXd x = Fig6States()[0];
  const StepResult& r0 = c.Step(x);
  ASSERT_EQ(r0.fallback, Fallback::kNone);
  ASSERT_EQ(r0.status, QpStatus::kSolved);
  // The plan that would be applied: re-solve the winner to read u_1.
  auto ws =
      MakeQpWorkspace(QpBackend::kDaqp, std::make_shared<CondensedQp>(Condense(*map, r0.sequence)));
  ASSERT_EQ(ws->Solve(x), QpStatus::kSolved);
  Eigen::VectorXd plan = ws->u();
  std::vector<int> z0 = r0.sequence;
  x = model.Step(x, r0.u);
  c.SetForceSolverFailure(true);
  for (int k = 1; k < map->horizon; ++k) {
    const StepResult& r = c.Step(x);
    EXPECT_EQ(r.fallback, Fallback::kShiftedPlan) << "step " << k;
    EXPECT_EQ(r.status, QpStatus::kForcedFailure);
    EXPECT_NEAR(r.u[0], plan[k], 1e-9);
    EXPECT_TRUE(std::isinf(r.cost));
    EXPECT_GE(r.qps_solved, 1);
    EXPECT_EQ(r.sequence[map->horizon - k - 1], z0[map->horizon - 1]);
    x = model.Step(x, r.u);
  }
  // The plan is used up: the terminal LQR law inside X_g, else the safe default.
  const StepResult& r = c.Step(x);
  if (map->terminal_set.Contains(x, 1e-9)) {
    EXPECT_EQ(r.fallback, Fallback::kLqr);
    EXPECT_NEAR(r.u[0], (map->K * x)[0], 1e-12);
  } else {
    EXPECT_EQ(r.fallback, Fallback::kSafeDefault);
    EXPECT_EQ(r.u[0], 0.0);
  }
  EXPECT_EQ(c.Statistics().fallback_shifted_plan, map->horizon - 1);
  c.SetForceSolverFailure(false);
  EXPECT_EQ(c.Step(Fig6States()[0]).fallback, Fallback::kNone);
}

TEST(ControllerTest, UncoveredStateFallsBackAndIsReported) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings s;
  s.safe_input = Eigen::VectorXd::Constant(1, 0.25);
  Controller c(map, s);
  // A state in X_g that no stored region contains -> LQR; one outside both -> safe default.
  bool found_lqr = false;
  for (double q = -0.1; q <= 0.1 && !found_lqr; q += 0.0025) {
    for (double v = -1.0; v <= 1.0 && !found_lqr; v += 0.02) {
      Eigen::Vector2d x(q, v);
      if (!c.Candidates(x).empty() || !map->terminal_set.Contains(x, 0.0)) continue;
      c.Reset();
      const StepResult& r = c.Step(x);
      EXPECT_TRUE(r.uncovered);
      EXPECT_EQ(r.candidates, 0);
      EXPECT_EQ(r.qps_solved, 0);
      EXPECT_EQ(r.fallback, Fallback::kLqr);
      EXPECT_NEAR(r.u[0], (map->K * x)[0], 1e-12);
      found_lqr = true;
    }
  }
  EXPECT_TRUE(found_lqr) << "no uncovered state inside X_g in the test map";
  c.Reset();
  const StepResult& r = c.Step(Eigen::Vector2d(0.5, 3.0));
  EXPECT_TRUE(r.uncovered);
  EXPECT_EQ(r.fallback, Fallback::kSafeDefault);
  EXPECT_EQ(r.u[0], 0.25);
  EXPECT_EQ(c.Statistics().uncovered_states, 1);  // Reset() cleared the first
}

// report_after_command: Step() returns the same command, with the report-only membership work
// (the scan that only counts candidates when the shifted sequence fills the task list, the
// exact uncovered test after a pruned scan found nothing) left pending; FinishReport(), or the
// Prewarm() or Step() after it, makes the report the one of a step without the setting. Closed
// loops from the Fig. 6 states, with every third state pushed out (3 x, mostly in no region).
TEST(ControllerTest, ReportAfterCommandGivesTheSameCommandAndReport) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  int pending = 0, proofs = 0, scans = 0;
  for (int max_qps : {1, 2, 0}) {
    for (int threads : {1, 2}) {
      ControllerSettings s, d;
      s.max_qps = d.max_qps = max_qps;
      s.threads = d.threads = threads;
      d.report_after_command = true;
      Controller inline_report(map, s), after(map, d);
      for (const auto& x0 : Fig6States()) {
        inline_report.Reset();
        after.Reset();
        Eigen::VectorXd x = x0;
        for (int t = 0; t < 40; ++t) {
          const Eigen::VectorXd xs = t % 3 == 2 ? Eigen::VectorXd(3.0 * x) : x;
          const StepResult& ri = inline_report.Step(xs);
          const StepResult& ra = after.Step(xs);
          const std::string where = "max_qps " + std::to_string(max_qps) + " threads " +
                                    std::to_string(threads) + " t " + std::to_string(t);
          EXPECT_FALSE(ri.report_pending) << where;
          ASSERT_EQ(ra.sequence, ri.sequence) << where;
          ASSERT_EQ(ra.qp_indices, ri.qp_indices) << where;
          ASSERT_EQ(ra.fallback, ri.fallback) << where;
          ASSERT_EQ(ra.u[0], ri.u[0]) << where;
          const bool was_pending = ra.report_pending;
          const int found_before = ra.candidates;
          pending += was_pending;
          if (t % 2 == 0)
            after.FinishReport();
          else
            after.Prewarm(-1.0);  // (no warm-up: it only finishes the report)
          EXPECT_FALSE(ra.report_pending) << where;
          EXPECT_EQ(ra.candidates, ri.candidates) << where;
          EXPECT_EQ(ra.candidates_complete, ri.candidates_complete) << where;
          EXPECT_EQ(ra.uncovered, ri.uncovered) << where;
          if (was_pending && ra.uncovered) ++proofs;
          if (was_pending && found_before == 0 && ra.candidates > 0) ++scans;
          if (was_pending) EXPECT_GE(ra.report_time_s, 0.0);
          Eigen::VectorXd u = ri.u;
          const int mode = model.ActiveMode(xs, u);
          if (mode < 0) break;
          x = model.StepMode(mode, xs, u);
        }
      }
      EXPECT_EQ(after.Statistics().uncovered_states, inline_report.Statistics().uncovered_states);
      EXPECT_EQ(after.Statistics().lazy_stops, inline_report.Statistics().lazy_stops);
    }
  }
  EXPECT_GT(pending, 50);
  EXPECT_GT(proofs, 0);  // uncovered proved after the command
  EXPECT_GT(scans, 10);  // candidates counted after the command
}

// The message of the std::invalid_argument `f` throws ("" if it throws none).
template <typename F>
std::string ThrownMessage(F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(ControllerTest, StepThrowsForNanAndWrongSizeAndChangesNothing) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  Controller c(map);
  EXPECT_EQ(ThrownMessage([&] { c.Step(Eigen::Vector2d(0.0, std::nan(""))); }),
            "Controller::Step: x[1] is not finite (nan)");
  EXPECT_EQ(ThrownMessage([&] { c.Step(Eigen::Vector2d(-INFINITY, 0.0)); }),
            "Controller::Step: x[0] is not finite (-inf)");
  EXPECT_EQ(ThrownMessage([&] { c.Step(Eigen::Vector3d(0.0, 0.0, 0.0)); }),
            "Controller::Step: x has 3 entries, the map's state has 2");
  const double one = 0.0;
  EXPECT_EQ(ThrownMessage([&] { c.Step(&one, 1); }),
            "Controller::Step: x has 1 entry, the map's state has 2");
  EXPECT_EQ(ThrownMessage([&] { c.Step(nullptr, 2); }), "Controller::Step: x is null");
  EXPECT_EQ(c.Statistics().steps, 0);  // a throw is no step
  EXPECT_EQ(c.Statistics().refused_states, 0);
  // With a plan, a throw leaves it (and the last result) as they were: the next step is the same
  // as without the bad call.
  Controller plain(map);
  const StepResult& first = c.Step(Fig6States()[3]);
  plain.Step(Fig6States()[3]);
  const std::vector<int> sequence = first.sequence;
  EXPECT_THROW(c.Step(Eigen::Vector2d(0.0, INFINITY)), std::invalid_argument);
  EXPECT_EQ(first.sequence, sequence);
  const Eigen::VectorXd x1 = Fig6States()[3] * 0.9;
  const StepResult& a = c.Step(x1);
  const StepResult& b = plain.Step(x1);
  EXPECT_EQ(a.u, b.u);
  EXPECT_EQ(a.sequence, b.sequence);
  EXPECT_EQ(a.shifted_chosen, b.shifted_chosen);
  EXPECT_EQ(c.Statistics().steps, 2);
}

TEST(ControllerTest, FallbackAnswersAPeriodWithoutAState) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings s;
  s.safe_input = Eigen::VectorXd::Constant(1, 0.25);
  Controller c(map, s);
  // No plan: the safe default (the terminal LQR law needs a state).
  const StepResult& r = c.Fallback(42);
  EXPECT_TRUE(r.state_refused);
  EXPECT_EQ(r.fallback, Fallback::kSafeDefault);
  EXPECT_EQ(r.utime, 42);
  EXPECT_EQ(r.u[0], 0.25);
  EXPECT_EQ(r.candidates, 0);
  EXPECT_EQ(r.qps_solved, 0);
  EXPECT_TRUE(std::isinf(r.cost));
  // With a plan: its remaining inputs, shifted, for N - 1 periods; then the safe default.
  const StepResult& ok = c.Step(Fig6States()[3]);
  ASSERT_EQ(ok.fallback, Fallback::kNone);
  const std::vector<int> z = ok.sequence;
  const int N = map->horizon;
  for (int k = 1; k < N; ++k) {
    const StepResult& f = c.Fallback();
    EXPECT_TRUE(f.state_refused);
    ASSERT_EQ(f.fallback, Fallback::kShiftedPlan) << k;
    std::vector<int> shifted(z.begin() + k, z.end());
    shifted.resize(z.size(), 0);
    EXPECT_EQ(f.sequence, shifted) << k;
  }
  EXPECT_EQ(c.Fallback().fallback, Fallback::kSafeDefault);
  EXPECT_EQ(c.Statistics().refused_states, N + 1);
  EXPECT_EQ(c.Statistics().steps, N + 2);
  EXPECT_EQ(c.Statistics().fallback_shifted_plan, N - 1);
  EXPECT_EQ(c.Statistics().fallback_safe_default, 2);
  // After it, a step at a state is a tau = 0 step again.
  EXPECT_FALSE(c.Step(Fig6States()[3]).shifted_chosen);
}

TEST(ControllerTest, ShiftedSequencesAreCondensedOnDemandAndCached) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  ControllerSettings s;
  s.prepare_shifts = false;
  s.shifted_cache_size = 4;
  Controller c(map, s);
  Trace a = ClosedLoop(&c, model, Fig6States()[16], 30);
  long misses = c.Statistics().shifted_condensed_online;
  EXPECT_GT(misses, 0);
  ControllerSettings prepared;
  Controller c2(map, prepared);
  Trace b = ClosedLoop(&c2, model, Fig6States()[16], 30);
  EXPECT_EQ(c2.Statistics().shifted_condensed_online, 0);
  ASSERT_EQ(a.u.size(), b.u.size());
  for (std::size_t i = 0; i < a.u.size(); ++i) EXPECT_NEAR(a.u[i], b.u[i], 1e-9);
}

TEST(ControllerTest, TimeBudgetStopsTheQps) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings s;
  s.time_budget_s = 1e-12;
  Controller c(map, s);
  const StepResult& r = c.Step(Fig6States()[0]);
  EXPECT_EQ(r.qps_solved, 0);
  EXPECT_NE(r.fallback, Fallback::kNone);
}

// The prefilter (vertex boxes) finds exactly the regions of the plain row test, at random states
// of the sample box, at every vertex and just outside them.
TEST(ControllerTest, PrefilterGivesTheSameCandidates) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings with, without;
  with.candidate_order = without.candidate_order = CandidateOrder::kMap;
  with.bound_pruning = without.bound_pruning = false;  // qp_indices = every candidate
  without.membership_prefilter = false;
  Controller a(map, with), b(map, without);
  EXPECT_EQ(a.Statistics().unboxed_regions, 0);  // every vertex box proved
  EXPECT_EQ(b.Statistics().unboxed_regions, static_cast<int>(map->sequences.size()));
  std::vector<Eigen::VectorXd> states;
  std::srand(7);
  Eigen::VectorXd lo = map->sequences[0].vertices.colwise().minCoeff().transpose();
  Eigen::VectorXd hi = map->sequences[0].vertices.colwise().maxCoeff().transpose();
  for (const auto& sq : map->sequences) {
    lo = lo.cwiseMin(sq.vertices.colwise().minCoeff().transpose());
    hi = hi.cwiseMax(sq.vertices.colwise().maxCoeff().transpose());
    for (Eigen::Index v = 0; v < sq.vertices.rows(); ++v) {
      Eigen::VectorXd x = sq.vertices.row(v).transpose();
      states.push_back(x);
      states.push_back(x + 1e-7 * (x - sq.vertices.colwise().mean().transpose()));
    }
  }
  for (int i = 0; i < 3000; ++i) {
    Eigen::VectorXd r = (Eigen::VectorXd::Random(map->n).array() + 1.0) / 2.0;
    states.push_back(lo.array() + r.array() * (hi - lo).array() * 1.1 - 0.05 * (hi - lo).array());
  }
  int nonempty = 0;
  for (const auto& x : states) {
    a.Reset();
    b.Reset();
    const StepResult& ra = a.Step(x);
    std::vector<int> ia = ra.qp_indices;
    int ca = ra.candidates;
    const StepResult& rb = b.Step(x);
    ASSERT_EQ(ca, rb.candidates);
    ASSERT_EQ(ia, rb.qp_indices);
    // and the plain Polytope::Contains of every region, deduplicated by sequence
    std::vector<int> plain;  // first region of each sequence that contains x
    for (int k : a.Candidates(x)) {
      bool dup = false;
      for (int j : plain) dup = dup || map->sequences[j].modes == map->sequences[k].modes;
      if (!dup) plain.push_back(k);
    }
    ASSERT_EQ(ia, plain);
    nonempty += ca > 0;
  }
  EXPECT_GT(nonempty, 500);
}

// The vertex-form copy of the test map (format version 2, regions = conv(vertices), the same
// triangles) gives the same candidates as the halfspace form at random states away from the
// boundary, with the prefilter and without, and the same closed loops; its steps do not
// allocate (the hull workspace is reserved at load).
TEST(ControllerTest, VertexFormGivesTheSameCandidatesAndControls) {
  MODEMAP_REQUIRE_MAP(path);
  auto hmap = Map();
  auto vmap = std::make_shared<const ModeSequenceMap>(
      LoadMap(test::TestMapPath("pendulum_vertex_test.modemap")));
  ControllerSettings s, plain;
  s.candidate_order = plain.candidate_order = CandidateOrder::kCost;  // uses the cached corrals
  plain.membership_prefilter = false;
  Controller ch(hmap, s), cv(vmap, s), cv_plain(vmap, plain);
  EXPECT_EQ(cv.Statistics().vertex_form_regions, static_cast<int>(vmap->sequences.size()));
  EXPECT_EQ(ch.Statistics().vertex_form_regions, 0);
  EXPECT_EQ(cv.Statistics().unboxed_regions, 0);
  Eigen::VectorXd lo = hmap->sequences[0].vertices.colwise().minCoeff().transpose(), hi = lo;
  for (const auto& sq : hmap->sequences) {
    lo = lo.cwiseMin(sq.vertices.colwise().minCoeff().transpose());
    hi = hi.cwiseMax(sq.vertices.colwise().maxCoeff().transpose());
  }
  std::srand(11);
  int compared = 0, nonempty = 0;
  for (int i = 0; i < 3000; ++i) {
    Eigen::VectorXd r = (Eigen::VectorXd::Random(2).array() + 1.0) / 2.0;
    Eigen::VectorXd x = lo.array() + r.array() * (hi - lo).array();
    bool near_boundary = false;
    for (const auto& sq : hmap->sequences) {
      const double m =
          ((sq.region.A * x - sq.region.b).array() / sq.region.A.rowwise().norm().array())
              .maxCoeff();
      near_boundary = near_boundary || std::abs(m) < 1e-7;
    }
    if (near_boundary) continue;
    ++compared;
    const std::vector<int> expect = ch.Candidates(x);
    ASSERT_EQ(cv.Candidates(x), expect);
    ch.Reset();
    cv.Reset();
    cv_plain.Reset();
    const StepResult& rh = ch.Step(x);
    const std::vector<int> ih = rh.qp_indices;
    const double uh = rh.u[0];
    const StepResult& rv = cv.Step(x);
    ASSERT_EQ(rv.qp_indices, ih);
    ASSERT_EQ(rv.u[0], uh);
    ASSERT_EQ(cv_plain.Step(x).qp_indices, ih);
    nonempty += !expect.empty();
  }
  EXPECT_GT(compared, 2900);
  EXPECT_GT(nonempty, 200);
  EXPECT_GT(cv.Statistics().hull_queries + cv.Statistics().hull_corral_hits, 0);
  EXPECT_LT(cv.Statistics().hull_queries + cv.Statistics().hull_corral_hits,
            cv_plain.Statistics().hull_queries + cv_plain.Statistics().hull_corral_hits);
  PwaModel model(hmap);
  std::int64_t separated = 0, queries = 0, corral_hits = 0;
  for (const auto& x0 : Fig6States()) {
    Trace a = ClosedLoop(&ch, model, x0, 40);
    Trace b = ClosedLoop(&cv, model, x0, 40);
    EXPECT_EQ(a.u, b.u);
    EXPECT_EQ(a.z, b.z);
    EXPECT_EQ(a.fallback, b.fallback);
    separated += cv.Statistics().hull_separated;  // since the Reset() of this closed loop
    queries += cv.Statistics().hull_queries;
    corral_hits += cv.Statistics().hull_corral_hits;
  }
  // the cached separating hyperplanes and the principal-axes boxes spare queries, and so do the
  // corrals of the last inside answers (a closed loop's states stay in the same small simplices)
  EXPECT_GT(separated, 0);
  EXPECT_GT(queries, 0);
  EXPECT_GT(corral_hits, 0);
#ifndef MODEMAP_SANITIZE
  ControllerSettings lazy;  // lazy membership (max_qps > 0) and bound pruning, 2 threads
  lazy.max_qps = 2;
  lazy.threads = 2;
  Controller cv_lazy(vmap, lazy);
  for (Controller* c : {&cv, &cv_lazy}) {
    for (const auto& x0 : Fig6States()) {
      Eigen::VectorXd x = x0;
      c->Reset();
      for (int t = 0; t < 20; ++t) {
        g_allocations = 0;
        g_counting = true;
        if (t % 2 == 1) c->Prewarm();
        const StepResult& r = c->Step(x);
        g_counting = false;
        EXPECT_EQ(g_allocations.load(), 0) << "vertex form, step " << t;
        Eigen::VectorXd u = r.u;
        const int mode = model.ActiveMode(x, u);
        if (mode < 0) break;
        x = model.StepMode(mode, x, u);
      }
    }
  }
#endif
}

// Cost order: a tau = 0 step solves first the candidates whose bound J_z(x) is their cost, then
// the others, each group by increasing bound; every bound is below its cost; the cheapest QP is
// chosen whatever the order; map order keeps map order.
TEST(ControllerTest, CostOrderSortsByTheUnconstrainedBound) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings cost_s, map_s;
  cost_s.candidate_order = CandidateOrder::kCost;
  map_s.candidate_order = CandidateOrder::kMap;
  Controller by_cost(map, cost_s), by_map(map, map_s);
  EXPECT_EQ(by_cost.settings().candidate_order, CandidateOrder::kCost);
  int reordered = 0, checked = 0;
  std::vector<Eigen::VectorXd> states;
  for (const auto& sq : map->sequences) {
    states.push_back(sq.vertices.colwise().mean().transpose());
    for (Eigen::Index v = 0; v < sq.vertices.rows(); ++v)
      states.push_back(0.5 * (states.back() + sq.vertices.row(v).transpose()));
  }
  for (const auto& x : states) {
    by_cost.Reset();
    by_map.Reset();
    const StepResult& rc = by_cost.Step(x);
    std::vector<int> ic = rc.qp_indices;
    std::vector<double> bc = rc.qp_bounds, cc = rc.qp_costs;
    double cost_c = rc.cost;
    const StepResult& rm = by_map.Step(x);
    ASSERT_TRUE(InCostOrder(bc, cc));
    ASSERT_TRUE(std::is_sorted(rm.qp_indices.begin(), rm.qp_indices.end()));
    for (std::size_t i = 0; i < bc.size(); ++i) {
      if (std::isfinite(cc[i])) EXPECT_LE(bc[i], cc[i] + 1e-9 * std::abs(cc[i]));
    }
    std::vector<int> sorted_ic = ic;
    std::sort(sorted_ic.begin(), sorted_ic.end());
    EXPECT_EQ(sorted_ic, rm.qp_indices);  // same set, other order
    EXPECT_NEAR(cost_c, rm.cost, 1e-9 * std::abs(rm.cost));
    EXPECT_EQ(cost_c, *std::min_element(cc.begin(), cc.end()));
    reordered += ic != rm.qp_indices;
    ++checked;
    auto oc = by_cost.OrderedCandidates(x);
    ASSERT_EQ(oc.size(), ic.size());
    for (std::size_t i = 0; i < oc.size(); ++i) EXPECT_EQ(oc[i].first, ic[i]);
  }
  EXPECT_GE(checked, 78);
  // Many candidates per state: the map of all 2^N sequences (regions = the whole box, so most
  // candidates are infeasible there, unlike a real map's). The bound order differs from map order
  // and the cheapest QP is found whatever the order.
  auto all = AllSequencesMap(path);
  ControllerSettings every;
  every.prepare_shifts = false;
  Controller exact(all, every);
  for (const auto& x : Fig6States()) {
    exact.Reset();
    const StepResult& re = exact.Step(x);
    ASSERT_EQ(re.fallback, Fallback::kNone);
    ASSERT_TRUE(InCostOrder(re.qp_bounds, re.qp_costs));
    EXPECT_EQ(re.cost, *std::min_element(re.qp_costs.begin(), re.qp_costs.end()));
    reordered += !std::is_sorted(re.qp_indices.begin(), re.qp_indices.end());
  }
  EXPECT_GT(reordered, 0);
  EXPECT_THROW(ParseCandidateOrder("random"), std::invalid_argument);
  EXPECT_EQ(ParseCandidateOrder(CandidateOrderName(CandidateOrder::kMap)), CandidateOrder::kMap);
}

// Prewarm() between steps (as a paced loop calls it) changes no applied input beyond the QP
// tolerance, with 1 and 2 threads, whatever its budget (the default, none left, NaN, one
// microsecond: a warm-up stopped anywhere).
TEST(ControllerTest, PrewarmDoesNotChangeTheClosedLoop) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  PwaModel model(map);
  for (int threads : {1, 2}) {
    ControllerSettings s;
    s.threads = threads;
    Controller plain(map, s), warmed(map, s);
    for (const auto& x0 : Fig6States()) {
      plain.Reset();
      warmed.Reset();
      Eigen::VectorXd x = x0;
      for (int t = 0; t < 40; ++t) {
        const StepResult& p = plain.Step(x);
        Eigen::VectorXd u = p.u;
        std::vector<int> z = p.sequence;
        const double budgets[] = {ControllerSettings::kDefaultPrewarmBudgetS, 0.0,
                                  std::numeric_limits<double>::quiet_NaN(), 1e-6, -1.0};
        warmed.Prewarm(budgets[t % 5]);
        warmed.Prewarm();  // twice: idempotent
        const StepResult& r = warmed.Step(x);
        ASSERT_EQ(r.sequence, z) << "threads " << threads << " t " << t;
        EXPECT_NEAR(r.u[0], u[0], 1e-7) << "threads " << threads << " t " << t;
        int mode = model.ActiveMode(x, u);
        if (mode < 0) break;
        x = model.StepMode(mode, x, u);
      }
    }
    EXPECT_GT(warmed.Statistics().prewarms, 10);  // since the last Reset()
  }
}

// Lazy membership solves exactly the QPs of the full membership (same tasks, same order, so the
// same warm starts: bit-identical costs and inputs with DAQP), with fewer membership tests; bound
// pruning on top chooses the same plan, skipping tasks (qps_solved + qps_pruned = the full task
// count). On the halfspace test map and its vertex-form copy (both orders, both backends, 1 and 2
// threads) and on the map of all 2^N sequences (every state in all of them), at tau = 0 steps at
// random states and in closed loops driven by the full controller's inputs.
TEST(ControllerTest, LazyAndPruningMatchTheFullPath) {
  MODEMAP_REQUIRE_MAP(path);
  auto hmap = Map();
  auto vmap = std::make_shared<const ModeSequenceMap>(
      LoadMap(test::TestMapPath("pendulum_vertex_test.modemap")));
  auto all_map = AllSequencesMap(path);
  PwaModel model(hmap);
  Eigen::VectorXd lo = hmap->sequences[0].vertices.colwise().minCoeff().transpose(), hi = lo;
  for (const auto& sq : hmap->sequences) {
    lo = lo.cwiseMin(sq.vertices.colwise().minCoeff().transpose());
    hi = hi.cwiseMax(sq.vertices.colwise().maxCoeff().transpose());
  }
  std::srand(23);
  std::vector<Eigen::VectorXd> fresh;
  for (int i = 0; i < 300; ++i) {
    Eigen::VectorXd r = (Eigen::VectorXd::Random(2).array() + 1.0) / 2.0;
    fresh.push_back(lo.array() + r.array() * (hi - lo).array());
  }
  std::int64_t stops = 0, pruned = 0, steps = 0, incomplete_lower = 0, cheaper = 0;
  bool b_synced = true;  // the pruning controller's plan is the full controller's (this loop)
  auto run = [&](std::shared_ptr<const ModeSequenceMap> map, QpBackend backend,
                 CandidateOrder order, int max_qps, int threads, std::size_t n_fresh,
                 int loop_steps) {
    ControllerSettings full;
    full.backend = backend;
    full.candidate_order = order;
    full.max_qps = max_qps;
    full.threads = threads;
    full.lazy_membership = false;
    full.bound_pruning = false;
    full.prepare_shifts = map != all_map;
    ControllerSettings lazy = full, both = full;
    lazy.lazy_membership = true;
    both.lazy_membership = true;
    both.bound_pruning = true;
    Controller cf(map, full), cl(map, lazy), cb(map, both);
    const std::string where = std::string(QpBackendName(backend)) + " " +
                              CandidateOrderName(order) + " max_qps " + std::to_string(max_qps) +
                              " threads " + std::to_string(threads) +
                              (map == vmap      ? " vertex form"
                               : map == all_map ? " all sequences"
                                                : " halfspaces");
    Eigen::VectorXd u_full;  // the full controller's input: it drives the closed loops
    auto compare = [&](const Eigen::VectorXd& x) {
      const StepResult& f = cf.Step(x);
      const StepResult F = f;  // a copy: the reference is valid only until the next Step
      u_full = F.u;
      const StepResult& l = cl.Step(x);
      ASSERT_EQ(l.qp_indices, F.qp_indices) << where;
      if (backend == QpBackend::kDaqp) {
        ASSERT_EQ(l.qp_costs, F.qp_costs) << where;
        ASSERT_EQ(l.u, F.u) << where;
      } else {  // OSQP's step-size adaptation is timed: two identical OSQP controllers already
                // differ by up to ~4e-5 in u at times
        ASSERT_NEAR(l.u[0], F.u[0], 1e-3) << where;
      }
      ASSERT_EQ(l.chosen_index, F.chosen_index) << where;
      ASSERT_EQ(l.fallback, F.fallback) << where;
      ASSERT_EQ(l.uncovered, F.uncovered) << where;
      if (l.candidates_complete) {
        ASSERT_EQ(l.candidates, F.candidates) << where;
      } else {
        ASSERT_GT(max_qps, 0) << where;
        ASSERT_GE(l.candidates, 1) << where;
        ASSERT_LE(l.candidates, F.candidates) << where;
        incomplete_lower += l.candidates < F.candidates;
        ++stops;
      }
      if (!b_synced) {  // b's plan left F's earlier in this loop: its shifted sequence differs
        ++steps;
        return;
      }
      const StepResult& b = cb.Step(x);
      ++steps;
      pruned += F.qps_solved - b.qps_solved;  // QPs bound pruning saved
      // With a plan, the candidates whose bound is at or above the shifted sequence's cost are
      // left out before the task list (they cannot win); with max_qps > 0 their slots go to the
      // next candidates, so the plan may be cheaper than the full list's, never costlier.
      const bool freed = max_qps > 0 && !b.candidates_complete && F.candidates > 0;
      if (freed && b.sequence != F.sequence) {
        ASSERT_EQ(F.fallback, Fallback::kNone) << where;
        ASSERT_EQ(b.fallback, Fallback::kNone) << where;
        ASSERT_LE(b.cost, F.cost + 1e-9 * (1.0 + std::abs(F.cost))) << where;
        ++cheaper;
        b_synced = false;
        return;
      }
      ASSERT_EQ(b.sequence, F.sequence) << where;
      ASSERT_EQ(b.fallback, F.fallback) << where;
      ASSERT_NEAR(b.u[0], F.u[0], backend == QpBackend::kDaqp ? 1e-9 : 1e-3) << where;
      if (freed) return;
      ASSERT_EQ(b.chosen_index, F.chosen_index) << where;
      ASSERT_EQ(b.shifted_chosen, F.shifted_chosen) << where;
      ASSERT_LE(b.qps_solved + b.qps_pruned, F.qps_solved) << where;
      if (b.candidates_complete) ASSERT_EQ(b.qps_solved + b.qps_pruned, F.qps_solved) << where;
      std::size_t j = 0;  // the QPs solved are a subsequence of the full list
      for (int k : b.qp_indices) {
        while (j < F.qp_indices.size() && F.qp_indices[j] != k) ++j;
        ASSERT_LT(j, F.qp_indices.size()) << where;
        ++j;
      }
    };
    for (std::size_t i = 0; i < n_fresh && i < fresh.size(); ++i) {
      cf.Reset();
      cl.Reset();
      cb.Reset();
      b_synced = true;
      compare(fresh[i]);
      if (::testing::Test::HasFatalFailure()) return;
    }
    for (const auto& x0 : Fig6States()) {
      cf.Reset();
      cl.Reset();
      cb.Reset();
      b_synced = true;
      Eigen::VectorXd x = x0;
      for (int t = 0; t < loop_steps; ++t) {
        compare(x);
        if (::testing::Test::HasFatalFailure()) return;
        const int mode = model.ActiveMode(x, u_full);
        if (mode < 0) break;
        x = model.StepMode(mode, x, u_full);
      }
    }
    // (the interval order's key needs every candidate's query: only the max_qps = 1 shortcut)
    if (map == vmap && max_qps > 0 && max_qps < 5 && order != CandidateOrder::kInterval) {
      EXPECT_LT(cl.Statistics().hull_queries + cl.Statistics().hull_corral_hits,
                cf.Statistics().hull_queries + cf.Statistics().hull_corral_hits)
          << where;
    }
  };
  for (const auto& map : {hmap, vmap})
    for (QpBackend backend : {QpBackend::kDaqp, QpBackend::kOsqp})
      for (CandidateOrder order :
           {CandidateOrder::kInterval, CandidateOrder::kCost, CandidateOrder::kMap})
        for (int max_qps : {1, 2, 3, 5, 0})
          for (int threads : {1, 2}) {
            run(map, backend, order, max_qps, threads, 300, 30);
            if (::testing::Test::HasFatalFailure()) return;
          }
  const std::int64_t test_map_steps = steps, test_map_stops = stops;
  for (CandidateOrder order : {CandidateOrder::kCost, CandidateOrder::kMap})
    for (int max_qps : {1, 2, 5, 0})
      for (int threads : {1, 2}) {
        run(all_map, QpBackend::kDaqp, order, max_qps, threads, 20, 8);
        if (::testing::Test::HasFatalFailure()) return;
      }
  EXPECT_GT(test_map_steps, 10000);
  EXPECT_GT(test_map_stops, 1000);   // lazy membership stopped early often on the test maps...
  EXPECT_GT(incomplete_lower, 200);  // ... and on all 2^N: then it found fewer than all
  EXPECT_GT(pruned, 100000);         // bound pruning saved most of the 2^N QPs
}

// Bound pruning with 2 threads prunes tasks 0 .. i - 2 (a fixed set), so it is deterministic: two
// controllers with the same settings give identical results (pruned counts included).
TEST(ControllerTest, BoundPruningIsDeterministicWithThreads) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = AllSequencesMap(path);
  ControllerSettings s;
  s.prepare_shifts = false;
  s.threads = 2;
  Controller a(map, s), b(map, s);
  std::int64_t pruned = 0;
  for (const auto& x : Fig6States()) {
    a.Reset();
    b.Reset();
    const StepResult& ra = a.Step(x);
    const std::vector<double> costs = ra.qp_costs;
    const int npruned = ra.qps_pruned;
    const Eigen::VectorXd u = ra.u;
    const StepResult& rb = b.Step(x);
    EXPECT_EQ(rb.qps_pruned, npruned);
    EXPECT_EQ(rb.qp_costs, costs);
    EXPECT_EQ(rb.u, u);
    EXPECT_EQ(rb.qps_solved + rb.qps_pruned, 1 << map->horizon);
    pruned += npruned;
  }
  EXPECT_GT(pruned, 17 * 100);  // most of the 2^N QPs of every step
}

// Several polytopes of one sequence share one workspace and are one candidate.
TEST(ControllerTest, DuplicateSequencesShareOneWorkspace) {
  MODEMAP_REQUIRE_MAP(path);
  ModeSequenceMap m = LoadMap(path);
  const int stored = static_cast<int>(m.sequences.size());
  std::vector<StoredSequence> copy = m.sequences;
  for (auto& sq : copy) m.sequences.push_back(sq);  // every sequence twice
  auto doubled = std::make_shared<const ModeSequenceMap>(std::move(m));
  ControllerSettings s;
  s.prepare_shifts = false;
  Controller c(doubled, s), single(Map(), s);
  EXPECT_EQ(c.Statistics().prepared_qps, single.Statistics().prepared_qps);
  EXPECT_EQ(c.Statistics().distinct_sequences, single.Statistics().distinct_sequences);
  for (int k = 0; k < stored; ++k) {
    Eigen::VectorXd x = doubled->sequences[k].vertices.colwise().mean().transpose();
    c.Reset();
    single.Reset();
    const StepResult& a = c.Step(x);
    for (int i : a.qp_indices) EXPECT_LT(i, stored);
    std::vector<int> ia = a.qp_indices;
    double cost = a.cost;
    const StepResult& b = single.Step(x);
    EXPECT_EQ(ia, b.qp_indices);
    EXPECT_EQ(cost, b.cost);
  }
}

TEST(ControllerTest, SettingsAreValidated) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  ControllerSettings s;
  s.threads = 0;
  EXPECT_THROW(Controller(map, s), std::invalid_argument);
  s = ControllerSettings();
  s.safe_input = Eigen::VectorXd::Zero(3);
  EXPECT_THROW(Controller(map, s), std::invalid_argument);
  s = ControllerSettings();
  s.worker_spin_s = -1.0;
  EXPECT_THROW(Controller(map, s), std::invalid_argument);
  s = ControllerSettings();
  s.max_qps = -1;
  EXPECT_THROW(Controller(map, s), std::invalid_argument);
  EXPECT_THROW(Controller(nullptr), std::invalid_argument);
  EXPECT_STREQ(FallbackName(Fallback::kShiftedPlan), "shifted_plan");
}

// A parametric map (issue 22): Step(x, theta) is the step at the stored state (x, theta); a
// theta of the wrong size, not finite or outside the box is refused like a bad state, and so is
// any theta on a fixed map.
TEST(ControllerTest, ParametricStepTakesThetaApartAndRefusesABadOne) {
  MODEMAP_REQUIRE_MAP(path);
  auto pmap = std::make_shared<const ModeSequenceMap>(
      LoadMap(test::TestMapPath("pendulum_wall_test.modemap")));
  ASSERT_EQ(pmap->n, 3);
  ASSERT_EQ(pmap->n_theta, 1);
  EXPECT_EQ(pmap->parameter_names.at(0), "d [rad]");
  EXPECT_DOUBLE_EQ(pmap->theta_lower[0], 0.07);
  EXPECT_DOUBLE_EQ(pmap->theta_upper[0], 0.11);
  EXPECT_DOUBLE_EQ(pmap->theta_nominal[0], 0.1);
  Controller a(pmap), b(pmap);
  Eigen::VectorXd x(2), theta(1), full(3);
  int solved = 0;
  for (double d : {0.07, 0.085, 0.1, 0.11}) {
    for (double q : {-0.05, 0.0, 0.06}) {
      x << q, 0.2;
      theta << d;
      full << q, 0.2, d;
      a.Reset();
      b.Reset();
      const StepResult ra = a.Step(x, theta);
      const StepResult& rb = b.Step(full);
      EXPECT_FALSE(ra.state_refused);
      ASSERT_EQ(ra.u.size(), 1);
      EXPECT_DOUBLE_EQ(ra.u[0], rb.u[0]);
      EXPECT_EQ(ra.sequence, rb.sequence);
      solved += ra.fallback == Fallback::kNone;
    }
  }
  EXPECT_GE(solved, 6);
  x << 0.0, 0.0;
  for (double bad : {0.2, 0.0, std::numeric_limits<double>::quiet_NaN()}) {
    theta << bad;
    EXPECT_FALSE(a.ThetaValid(theta));
    const std::string what = ThrownMessage([&] { a.Step(x, theta); });
    if (std::isnan(bad))
      EXPECT_EQ(what, "Controller::Step: theta[0] is not finite (nan)");
    else
      EXPECT_NE(what.find("theta[0], parameter 'd [rad]' = "), std::string::npos) << what;
    if (!std::isnan(bad)) EXPECT_NE(what.find("is outside its box ["), std::string::npos) << what;
  }
  Eigen::VectorXd two(2);
  two << 0.1, 0.1;
  EXPECT_EQ(ThrownMessage([&] { a.Step(x, two); }),
            "Controller::Step: theta has 2 entries, the map has 1 parameter");
  Eigen::VectorXd three(3);
  three << 0.0, 0.0, 0.0;
  theta << 0.1;
  EXPECT_EQ(ThrownMessage([&] { a.Step(three, theta); }),
            "Controller::Step: x has 3 entries, the map's physical state has 2 (n = 3 with 1 "
            "parameter)");  // x has the stored state's size
  x << 0.0, NAN;
  EXPECT_EQ(ThrownMessage([&] { a.Step(x, theta); }), "Controller::Step: x[1] is not finite (nan)");
  x << 0.0, 0.0;
  auto fixed = Map();
  Controller c(fixed);
  EXPECT_NE(ThrownMessage([&] {
              c.Step(x, theta);
            }).find("Controller::Step: theta given, but the map has no parameters"),
            std::string::npos);  // a fixed map takes no theta
  EXPECT_FALSE(c.ThetaValid(theta));
}

// Issue 22: Theorem 1 holds while theta is constant. When theta changes, the shifted sequence
// (whose QP the step solves at the new (x, theta), theta being part of the stored state) is kept
// only if that QP is feasible; otherwise the step is a fresh start: the old plan is dropped, so
// the fallback chain never applies inputs planned for the old theta. A state jump at the same
// theta keeps today's rule (the previous plan stays the first fallback).
TEST(ControllerTest, ThetaChangeKeepsTheShiftedPlanOnlyIfFeasibleAtTheNewTheta) {
  MODEMAP_REQUIRE_MAP(path);
  auto pmap = std::make_shared<const ModeSequenceMap>(
      LoadMap(test::TestMapPath("pendulum_wall_test.modemap")));
  Controller c(pmap);
  Eigen::VectorXd x(2), theta(1);
  x << 0.05, 0.1;
  theta << 0.1;
  ASSERT_EQ(c.Step(x, theta).fallback, Fallback::kNone);
  EXPECT_FALSE(c.Step(x, theta).theta_changed);  // same theta: no change
  // Every QP fails from now on: nothing is feasible, the fallback chain answers.
  c.SetForceSolverFailure(true);
  const StepResult& same = c.Step(x, theta);
  EXPECT_FALSE(same.theta_changed);
  EXPECT_FALSE(same.fresh_start);
  EXPECT_EQ(same.fallback, Fallback::kShiftedPlan);  // the plan of this theta is still valid
  theta << 0.08;
  const StepResult& moved = c.Step(x, theta);
  EXPECT_TRUE(moved.theta_changed);
  EXPECT_TRUE(moved.fresh_start);
  EXPECT_NE(moved.fallback, Fallback::kShiftedPlan);  // the old theta's plan is never applied
  EXPECT_EQ(c.Statistics().theta_changes, 1);
  EXPECT_EQ(c.Statistics().fresh_starts, 1);
  c.SetForceSolverFailure(false);

  // With real QPs, over states and theta changes: fresh_start exactly when theta changed and the
  // shifted sequence's QP was not solved; the shifted sequence, when feasible, competes as usual.
  int fresh = 0, kept = 0;
  for (double q : {-0.04, 0.0, 0.04, 0.06, 0.075, 0.09})
    for (double v : {0.0, 0.25, 0.5})
      for (double d0 : {0.07, 0.09, 0.11}) {
        for (double d1 : {0.07, 0.085, 0.11}) {
          c.Reset();
          x << q, v;
          theta << d0;
          if (c.Step(x, theta).fallback != Fallback::kNone) continue;
          theta << d1;
          const StepResult& r = c.Step(x, theta);
          EXPECT_EQ(r.theta_changed, d0 != d1);
          bool shifted_solved = false;
          for (std::size_t i = 0; i < r.qp_indices.size(); ++i)
            shifted_solved =
                shifted_solved || (r.qp_indices[i] < 0 && r.qp_statuses[i] == QpStatus::kSolved);
          EXPECT_EQ(r.fresh_start, d0 != d1 && !shifted_solved) << q << " " << d0 << " " << d1;
          if (r.fresh_start) {
            ++fresh;
            EXPECT_FALSE(r.shifted_chosen);
            EXPECT_NE(r.fallback, Fallback::kShiftedPlan);
          } else if (d0 != d1) {
            ++kept;
          }
        }
      }
  EXPECT_GT(kept, 0);
  EXPECT_GT(fresh, 0);  // e.g. (0.06, 0.25) planned at d = 0.09, the wall moved to 0.07
  std::printf("theta changes: %d kept the shifted sequence, %d fresh starts\n", kept, fresh);
}

}  // namespace
}  // namespace modemap
