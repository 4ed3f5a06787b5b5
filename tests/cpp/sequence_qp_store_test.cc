#include "modemap/sequence_qp_store.hpp"

#include <set>

#include "modemap/plan.hpp"
#include "test_util.h"

namespace modemap {
namespace {

TEST(SequenceQpStoreTest, OneWorkspacePerDistinctSequenceAndItsShifts) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  const int N = map.horizon;
  SequenceQpStore store(map, SequenceQpStoreSettings());
  std::set<std::vector<int>> distinct;
  for (const auto& s : map.sequences) distinct.insert(s.modes);
  EXPECT_EQ(store.distinct(), static_cast<int>(distinct.size()));
  ASSERT_EQ(store.regions(), static_cast<int>(map.sequences.size()));
  for (int k = 0; k < store.regions(); ++k) {
    EXPECT_EQ(store.stored(k)->z(), map.sequences[k].modes);
    EXPECT_EQ(store.Find(map.sequences[k].modes.data()), store.stored(k));
    const int o = store.owner(k);
    EXPECT_LE(o, k);
    EXPECT_EQ(store.stored(o), store.stored(k));
    EXPECT_EQ(store.stored(k)->owner_region, o);
    const std::vector<int>& group = store.regions_of(o);
    EXPECT_NE(std::find(group.begin(), group.end(), k), group.end());
    // With prepare_shifts every shift of a stored sequence is prepared: no online condensing.
    std::vector<int> z(N);
    for (int step = 1; step <= N; ++step) {
      ShiftSequence(map.sequences[k].modes.data(), N, step, z.data());
      ASSERT_NE(store.Find(z.data()), nullptr) << "region " << k << " shift " << step;
    }
  }
  EXPECT_GT(store.prepared(), store.distinct());
  EXPECT_EQ(store.shifts_not_prepared(), 0);
  EXPECT_GT(store.workspace_bytes(), 0.0);
}

TEST(SequenceQpStoreTest, OnlineShiftsAreCachedFifoAndCounted) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  const int N = map.horizon;
  SequenceQpStoreSettings s;
  s.prepare_shifts = false;
  s.cache_size = 1;
  SequenceQpStore store(map, s);
  EXPECT_EQ(store.prepared(), store.distinct());
  // Two sequences not stored: all modes 1 but the last (mode 2) and the last two.
  std::vector<int> a(N, 0), b(N, 0);
  a[N - 1] = 1;
  b[N - 1] = b[N - 2] = 1;
  ASSERT_EQ(store.Find(a.data()), nullptr);
  ASSERT_EQ(store.Find(b.data()), nullptr);
  std::int64_t online = 0;
  SequenceQp* qa = store.Lookup(a.data(), &online);
  EXPECT_EQ(qa->z(), a);
  EXPECT_EQ(qa->owner_region, -1);
  EXPECT_EQ(store.Lookup(a.data(), &online), qa);  // cached
  EXPECT_EQ(online, 1);
  const double bytes = store.workspace_bytes();
  store.Lookup(b.data(), &online);  // evicts a (cache of one)
  EXPECT_EQ(online, 2);
  EXPECT_EQ(store.Find(a.data()), nullptr);
  EXPECT_NE(store.Find(b.data()), nullptr);
  EXPECT_EQ(store.prepared(), store.distinct() + 1);
  EXPECT_NEAR(store.workspace_bytes(), bytes, 1e-6 * bytes);  // one cache entry either way
  // A budget below one stored sequence's QPs prepares no shift.
  SequenceQpStoreSettings tiny;
  tiny.workspace_memory_mb = 1e-6;
  SequenceQpStore small(map, tiny);
  EXPECT_EQ(small.prepared(), small.distinct());
  EXPECT_GT(small.shifts_not_prepared(), 0);
}

TEST(SequenceQpStoreTest, ForcedFailureReachesEveryWorkspaceAndIsUndone) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(path);
  SequenceQpStore store(map, SequenceQpStoreSettings());
  const Eigen::VectorXd x = map.sequences[0].vertices.colwise().mean().transpose();
  QpWorkspace& ws = *store.stored(0)->ws;
  ASSERT_EQ(ws.Solve(x), QpStatus::kSolved);
  const double cost = ws.cost();
  store.SetForceFailure(true);
  EXPECT_EQ(ws.Solve(x), QpStatus::kForcedFailure);
  std::int64_t online = 0;
  std::vector<int> z(map.horizon, 1);
  SequenceQpStoreSettings lazy;
  lazy.prepare_shifts = false;
  SequenceQpStore other(map, lazy);
  other.SetForceFailure(true);
  EXPECT_EQ(other.Lookup(z.data(), &online)->ws->Solve(x), QpStatus::kForcedFailure);  // future
  store.SetForceFailure(false);
  ASSERT_EQ(ws.Solve(x), QpStatus::kSolved);
  EXPECT_EQ(ws.cost(), cost);
}

}  // namespace
}  // namespace modemap
