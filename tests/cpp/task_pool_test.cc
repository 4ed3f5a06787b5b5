#include "modemap/task_pool.hpp"

#include <cmath>

#include "test_util.h"

namespace modemap {
namespace {

int store_capacity(const SequenceQpStore& store) { return store.regions() + 1; }

struct Outcome {
  std::vector<QpStatus> status;
  std::vector<double> cost;
  std::vector<char> pruned;
};

// The QPs of every distinct stored sequence at x, solved by a pool of `threads`.
Outcome Solve(const SequenceQpStore& store, TaskPool* pool, const Eigen::VectorXd& x,
              bool overlap) {
  pool->NewStep(&x, TaskPool::Clock::now(), 0.0);
  pool->BeginList(nullptr, 1 << 20);
  if (overlap) pool->Start();
  for (int k = 0; k < store.regions(); ++k) {
    if (store.owner(k) != k) continue;
    pool->Append(store.stored(k), k, store.stored(k)->Bound(x));
    if (overlap) pool->Publish();
  }
  if (overlap)
    pool->Finish();
  else
    pool->Run();
  Outcome r;
  for (int i = 0; i < pool->size(); ++i) {
    r.status.push_back(pool->status(i));
    r.cost.push_back(pool->cost(i));
    r.pruned.push_back(pool->pruned(i));
  }
  return r;
}

// Without pruning every task is solved, with the same results on 1 and 3 threads and with the
// list published while the workers run; with pruning a task is skipped exactly when its bound is
// >= the cheapest cost of tasks 0 .. i - threads (deterministic: the same on repeated runs).
TEST(TaskPoolTest, SameResultsOnAnyThreadCountAndPruningByTheLaggedBest) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  SequenceQpStoreSettings s;
  s.prepare_shifts = false;
  SequenceQpStore one_store(map, s), pool_store(map, s);
  TaskPool one(1, 0.0, false, store_capacity(one_store));
  TaskPool three(3, 1e-4, false, store_capacity(pool_store));
  int pruned_total = 0, tasks = 0;
  for (const auto& sq : map.sequences) {
    const Eigen::VectorXd x = sq.vertices.colwise().mean().transpose();
    const Outcome a = Solve(one_store, &one, x, false);
    const Outcome b = Solve(pool_store, &three, x, false);
    const Outcome c = Solve(pool_store, &three, x, true);
    ASSERT_EQ(a.status, b.status);
    ASSERT_EQ(a.status, c.status);
    for (std::size_t i = 0; i < a.cost.size(); ++i) {
      EXPECT_FALSE(a.pruned[i] || b.pruned[i] || c.pruned[i]);
      if (std::isfinite(a.cost[i])) EXPECT_NEAR(a.cost[i], b.cost[i], 1e-9 * (1 + a.cost[i]));
    }
    for (int threads : {1, 2}) {
      SequenceQpStore st(map, s);
      TaskPool pruning(threads, 1e-4, true, store_capacity(st));
      const Outcome p = Solve(st, &pruning, x, false);
      const Outcome q = Solve(st, &pruning, x, false);
      EXPECT_EQ(p.pruned, q.pruned);
      double best = std::numeric_limits<double>::infinity();
      for (int i = 0; i < pruning.size(); ++i) {
        if (i - threads >= 0) best = std::min(best, a.cost[i - threads]);
        const bool expect = std::isfinite(best) && pruning.bound(i) >= PruneThreshold(best);
        EXPECT_EQ(p.pruned[i] != 0, expect) << "task " << i << " threads " << threads;
        if (!p.pruned[i]) EXPECT_EQ(p.status[i], a.status[i]);
        pruned_total += p.pruned[i];
        ++tasks;
      }
    }
  }
  EXPECT_GT(pruned_total, tasks / 4);
}

// A spent time budget starts no QP; the shifted sequence run first counts as task 0.
TEST(TaskPoolTest, BudgetAndShiftedFirst) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  SequenceQpStore store(map, SequenceQpStoreSettings());
  TaskPool pool(2, 1e-4, false, store_capacity(store));
  const Eigen::VectorXd x = map.sequences[0].vertices.colwise().mean().transpose();
  pool.NewStep(&x, TaskPool::Clock::now() - std::chrono::seconds(1), 1e-3);
  pool.BeginList(nullptr, 4);
  for (int k = 0; k < 4; ++k) pool.Append(store.stored(k), k, 0.0);
  EXPECT_FALSE(pool.HasRoom());
  pool.Run();
  for (int i = 0; i < pool.size(); ++i) EXPECT_EQ(pool.status(i), QpStatus::kNotSolved);
  pool.NewStep(&x, TaskPool::Clock::now(), 0.0);
  SequenceQp* shifted = store.stored(0);
  pool.RunFirst(shifted, shifted->Bound(x));
  EXPECT_EQ(pool.status(0), QpStatus::kSolved);
  pool.BeginList(shifted, 2);
  pool.Append(store.stored(1), 1, store.stored(1)->Bound(x));
  pool.Run();
  ASSERT_EQ(pool.size(), 2);
  EXPECT_EQ(pool.index(0), -1);
  EXPECT_EQ(pool.index(1), 1);
  EXPECT_NE(pool.status(1), QpStatus::kNotSolved);
}

}  // namespace
}  // namespace modemap
