#include "modemap/region_index.hpp"

#include <cmath>

#include "test_util.h"

namespace modemap {
namespace {

// Every prefilter is exact and the cached certificates change no answer: at each test state,
// the box, the separators and RegionCache::Contains agree with StoredSequence::Contains, in both
// forms of the map, with the prefilter on and off.
TEST(RegionIndexTest, PrefiltersAndCacheGiveThePlainMembership) {
  MODEMAP_REQUIRE_MAP(path);
  for (const char* file : {"pendulum_test.modemap", "pendulum_vertex_test.modemap"}) {
    const ModeSequenceMap map = LoadMap(test::TestMapPath(file));
    for (bool prefilter : {true, false}) {
      const RegionIndex index(map, 1e-9, prefilter);
      RegionCache cache(index, /*record_weights=*/false);
      HullCounters counters;
      int inside = 0, outside = 0, pruned = 0;
      for (const auto& sq : map.sequences) {
        for (const Eigen::VectorXd& x : test::RegionStates(sq.vertices)) {
          for (int k = 0; k < index.size(); ++k) {
            const bool plain = map.sequences[k].Contains(x, 1e-9);
            const bool box = index.BoxOutside(k, x);
            const bool separated = !box && cache.SeparatedOutside(k, x, &counters);
            const bool got = !box && !separated && cache.Contains(k, x, &counters);
            ASSERT_EQ(got, plain) << file << " region " << k << " prefilter " << prefilter;
            inside += plain;
            outside += !plain;
            pruned += box || separated;
          }
        }
      }
      EXPECT_GT(inside, 100) << file;
      EXPECT_GT(outside, 1000) << file;
      if (prefilter) EXPECT_GT(pruned, outside / 2) << file;  // most outside answers are cheap
      if (!prefilter) EXPECT_EQ(index.load_separators(), 0);
      if (index.vertex_form_regions() > 0) {
        EXPECT_GT(counters.queries, 0);
        EXPECT_GT(counters.corral_hits + counters.separated, 0);
      }
    }
  }
}

// Each load separator d.z >= h is a supporting halfspace of its own region: every stored vertex
// satisfies it (h = min_j d.v_j exactly), and one vertex attains it.
TEST(RegionIndexTest, LoadSeparatorsHoldAtTheirRegionsOwnVertices) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap map = LoadMap(test::TestMapPath("pendulum_vertex_test.modemap"));
  const RegionIndex index(map, 1e-9, true);
  ASSERT_EQ(index.vertex_form_regions(), index.size());
  ASSERT_GT(index.load_separators(), 0);
  int checked = 0;
  for (int k = 0; k < index.size(); ++k) {
    const Eigen::MatrixXd& V = map.sequences[k].vertices;
    for (int r = index.separators_begin(k); r < index.separators_end(k); ++r) {
      const Eigen::VectorXd d = index.separator_normal(r);
      EXPECT_NEAR(d.norm(), 1.0, 1e-12);
      const Eigen::VectorXd p = V * d;
      EXPECT_GE(p.minCoeff(), index.separator_offset(r)) << "region " << k;
      EXPECT_EQ(p.minCoeff(), index.separator_offset(r)) << "region " << k;
      ++checked;
    }
    // The vertices themselves are never separated.
    RegionCache cache(index, false);
    HullCounters counters;
    for (Eigen::Index v = 0; v < V.rows(); ++v) {
      const Eigen::VectorXd x = V.row(v).transpose();
      EXPECT_FALSE(index.BoxOutside(k, x));
      EXPECT_FALSE(index.AxesOrSeparatorOutside(k, x)) << "region " << k << " vertex " << v;
    }
  }
  EXPECT_EQ(checked, index.load_separators());
}

// record_weights: the corral and convex weights of the query that found x inside combine to x.
TEST(RegionIndexTest, RecordedWeightsAreConvexAndCombineToTheState) {
  MODEMAP_REQUIRE_MAP(path);
  for (const char* file : {"pendulum_test.modemap", "pendulum_vertex_test.modemap"}) {
    const ModeSequenceMap map = LoadMap(test::TestMapPath(file));
    const RegionIndex index(map, 1e-9, true);
    RegionCache cache(index, /*record_weights=*/true);
    HullCounters counters;
    int recorded = 0;
    for (int k = 0; k < index.size(); ++k) {
      const Eigen::MatrixXd& V = map.sequences[k].vertices;
      const Eigen::VectorXd x = 0.5 * (V.colwise().mean().transpose() + V.row(0).transpose());
      ASSERT_TRUE(cache.Contains(k, x, &counters)) << file << " region " << k;
      const int count = cache.weights_count(k);
      ASSERT_GT(count, 0);
      Eigen::VectorXd y = Eigen::VectorXd::Zero(x.size());
      double sum = 0.0;
      for (int i = 0; i < count; ++i) {
        EXPECT_GE(cache.weights(k)[i], 0.0);
        sum += cache.weights(k)[i];
        y += cache.weights(k)[i] * V.row(cache.corral(k)[i]).transpose();
      }
      EXPECT_NEAR(sum, 1.0, 1e-12);
      EXPECT_LE((y - x).norm(), 1e-9);
      ++recorded;
    }
    EXPECT_EQ(recorded, index.size());
  }
}

}  // namespace
}  // namespace modemap
