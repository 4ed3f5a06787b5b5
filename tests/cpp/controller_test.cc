#include "modemap/controller.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>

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
TEST(ControllerTest, PoolSolvesManyQpsDeterministically) {
  MODEMAP_REQUIRE_MAP(path);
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
  auto map = std::make_shared<const ModeSequenceMap>(std::move(all));
  ControllerSettings s1;
  s1.prepare_shifts = false;
  ControllerSettings s2 = s1;
  s2.threads = 2;
  Controller c1(map, s1), c2(map, s2);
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
  };
  for (Case cs : {Case{QpBackend::kDaqp, 1, true}, Case{QpBackend::kDaqp, 2, true},
                  Case{QpBackend::kOsqp, 1, false}, Case{QpBackend::kOsqp, 1, true},
                  Case{QpBackend::kOsqp, 2, true}}) {
    ControllerSettings s;
    s.backend = cs.backend;
    s.threads = cs.threads;
    s.qp.osqp_polish = cs.polish;
    Controller c(map, s);
    long steps = 0;
    for (const auto& x0 : Fig6States()) {
      Eigen::VectorXd x = x0;
      c.Reset();
      Eigen::VectorXd u(1);
      for (int t = 0; t < 30; ++t) {
        g_allocations = 0;
        g_counting = true;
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
    }
    EXPECT_EQ(c.Statistics().shifted_condensed_online, 0);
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

TEST(ControllerTest, RefusesNanAndWrongSize) {
  MODEMAP_REQUIRE_MAP(path);
  auto map = Map();
  Controller c(map);
  const StepResult& r = c.Step(Eigen::Vector2d(std::nan(""), 0.0));
  EXPECT_TRUE(r.state_refused);
  EXPECT_EQ(r.fallback, Fallback::kSafeDefault);
  EXPECT_TRUE(r.u.allFinite());
  const StepResult& r2 = c.Step(Eigen::Vector3d(0.0, 0.0, 0.0));
  EXPECT_TRUE(r2.state_refused);
  // With a plan, a refused state gets the shifted plan (it needs no state).
  c.Step(Fig6States()[3]);
  EXPECT_EQ(c.Step(Eigen::Vector2d(0.0, INFINITY)).fallback, Fallback::kShiftedPlan);
  EXPECT_EQ(c.Statistics().refused_states, 3);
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
  s.max_qps = -1;
  EXPECT_THROW(Controller(map, s), std::invalid_argument);
  EXPECT_THROW(Controller(nullptr), std::invalid_argument);
  EXPECT_STREQ(FallbackName(Fallback::kShiftedPlan), "shifted_plan");
}

}  // namespace
}  // namespace modemap
