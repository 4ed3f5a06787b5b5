#include "modemap/candidate_scan.hpp"

#include <algorithm>
#include <set>

#include "test_util.h"

namespace modemap {
namespace {

struct CountingSink : CandidateSink {
  int calls = 0;
  void OnFinal() override { ++calls; }
};

// The distinct candidates of the plain test (first region of each sequence that contains x).
std::vector<int> PlainCandidates(const ModeSequenceMap& map, const SequenceQpStore& store,
                                 const Eigen::VectorXd& x) {
  std::vector<int> out;
  std::set<int> owners;
  for (int k = 0; k < static_cast<int>(map.sequences.size()); ++k)
    if (map.sequences[k].Contains(x, 1e-9) && owners.insert(store.owner(k)).second)
      out.push_back(k);
  return out;
}

// The full scan finds the plain candidates in every order (kMap: map order; kCost: tight ones
// first, each group by bound), the lazy scan with room for all finds the same list, and with
// room for one it stops after the first (the head of the full list).
// maps/pendulum.modemap (its regions overlap: several candidates per state), in halfspace or
// vertex form.
ModeSequenceMap OverlappingMap(bool vertex_form) {
  ModeSequenceMap map = LoadMap(test::CommittedMapPath("pendulum.modemap"));
  if (vertex_form)
    for (auto& sq : map.sequences) {
      sq.region.A.resize(0, map.n);
      sq.region.b.resize(0);
    }
  return map;
}

TEST(CandidateScanTest, FullAndLazyScansFindTheCandidatesInTheirOrder) {
  for (bool vertex_form : {false, true}) {
    const ModeSequenceMap map = OverlappingMap(vertex_form);
    for (CandidateOrder order : {CandidateOrder::kMap, CandidateOrder::kCost}) {
      SequenceQpStore store(map, SequenceQpStoreSettings());
      if (order == CandidateOrder::kCost) store.BuildBounds(1, nullptr);
      const RegionIndex index(map, 1e-9, true);
      CandidateScan scan(index, &store, order, {});
      HullCounters counters;
      int several = 0, stopped = 0;
      for (const auto& sq : map.sequences) {
        for (const Eigen::VectorXd& x : test::RegionStates(sq.vertices)) {
          const std::vector<int> plain = PlainCandidates(map, store, x);
          scan.Full(x, CandidateScan::kInf, 1 << 20, nullptr, &counters);
          std::vector<int> full = scan.candidates();
          std::vector<int> sorted = full;
          std::sort(sorted.begin(), sorted.end());
          ASSERT_EQ(sorted, plain) << CandidateOrderName(order);
          if (order == CandidateOrder::kMap) EXPECT_EQ(full, plain);
          for (int k : full) EXPECT_EQ(scan.bound(k), store.stored(k)->Bound(x));
          if (order == CandidateOrder::kCost)
            for (std::size_t i = 1; i < full.size(); ++i) {
              const bool t0 = store.stored(full[i - 1])->Tight(x, 1e-9);
              const bool t1 = store.stored(full[i])->Tight(x, 1e-9);
              EXPECT_TRUE(t0 > t1 || (t0 == t1 && scan.bound(full[i - 1]) <= scan.bound(full[i])));
            }
          bool complete = false;
          CountingSink sink;
          const int found =
              scan.Lazy(x, nullptr, 1 << 20, &complete, CandidateScan::kInf, &counters, &sink);
          EXPECT_TRUE(complete);
          EXPECT_EQ(found, static_cast<int>(full.size()));
          EXPECT_EQ(scan.candidates(), full);
          if (!full.empty()) EXPECT_GE(sink.calls, 1);
          if (full.size() >= 2) {
            ++several;
            scan.Lazy(x, nullptr, 1, &complete, CandidateScan::kInf, &counters, nullptr);
            EXPECT_FALSE(complete);
            ASSERT_GE(scan.candidates().size(), 1u);
            EXPECT_EQ(scan.candidates()[0], full[0]);
            stopped += scan.candidates().size() < full.size();
          }
          // (tested_below = -inf: no region was tested before, so every one is now)
          EXPECT_EQ(scan.AnyContaining(x, -CandidateScan::kInf, &counters), !plain.empty());
          if (!plain.empty()) {  // a bound above every candidate's: they count as tested
            double above = 0.0;
            for (int k : full) above = std::max(above, 2.0 * scan.bound(k) + 1.0);
            EXPECT_FALSE(scan.AnyContaining(x, above, &counters));
          }
        }
      }
      EXPECT_GT(several, 20) << CandidateOrderName(order);
      EXPECT_GT(stopped, 10) << CandidateOrderName(order);
    }
  }
}

// A bound restricts the scan to the sequences whose L_z(x) is below it; an expired deadline
// stops it before the first region.
TEST(CandidateScanTest, BoundAndDeadlineRestrictTheScan) {
  const ModeSequenceMap map = OverlappingMap(false);
  SequenceQpStore store(map, SequenceQpStoreSettings());
  store.BuildBounds(1, nullptr);
  const RegionIndex index(map, 1e-9, true);
  CandidateScan scan(index, &store, CandidateOrder::kCost, {});
  HullCounters counters;
  std::vector<int> regions;
  regions.reserve(map.sequences.size());
  int restricted = 0;
  for (const auto& sq : map.sequences) {
    const Eigen::VectorXd x = sq.vertices.colwise().mean().transpose();
    scan.Full(x, CandidateScan::kInf, 1 << 20, nullptr, &counters);
    const std::vector<int> all = scan.candidates();
    if (all.size() < 2) continue;
    const double below = scan.bound(all[0]) + 1e-12;  // only the cheapest bound passes
    scan.Membership(x, &regions, below, &counters);
    for (int k : regions) EXPECT_LT(store.stored(k)->Bound(x), below);
    restricted += regions.size() < all.size();
    Deadline past;
    past.on = true;
    past.at = Deadline::Clock::now() - std::chrono::seconds(1);
    scan.SetDeadline(past);
    scan.Membership(x, &regions, CandidateScan::kInf, &counters);
    EXPECT_TRUE(regions.empty());
    scan.SetDeadline(Deadline());
  }
  EXPECT_GT(restricted, 3);
  EXPECT_EQ(ParseCandidateOrder("interval"), CandidateOrder::kInterval);
  EXPECT_THROW(ParseCandidateOrder("random"), std::invalid_argument);
  EXPECT_THROW(CandidateScan(index, &store, CandidateOrder::kInterval, {}),
               std::invalid_argument);  // the interval order needs the vertex costs
}

}  // namespace
}  // namespace modemap
