#include "modemap/map_file.hpp"

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <random>

#include "test_util.h"

namespace modemap {
namespace {

void PutU32(std::vector<std::uint8_t>* b, std::size_t off, std::uint32_t v) {
  for (int k = 0; k < 4; ++k) (*b)[off + k] = static_cast<std::uint8_t>(v >> (8 * k));
}

void FixCrc(std::vector<std::uint8_t>* b) {
  PutU32(b, b->size() - 4, Crc32(b->data(), b->size() - 4));
}

std::uint32_t ReadBytesU32(const std::vector<std::uint8_t>& b, std::size_t off) {
  std::uint32_t v = 0;
  for (int k = 0; k < 4; ++k) v |= static_cast<std::uint32_t>(b[off + k]) << (8 * k);
  return v;
}

MapError ErrorOf(const std::vector<std::uint8_t>& b, std::size_t* offset = nullptr) {
  try {
    ParseMap(b.data(), b.size());
  } catch (const MapFileError& e) {
    if (offset) *offset = e.offset();
    return e.error();
  }
  ADD_FAILURE() << "accepted";
  return MapError::kIo;
}

TEST(Crc32Test, MatchesZlibCheckValue) {
  const char* s = "123456789";
  EXPECT_EQ(Crc32(reinterpret_cast<const std::uint8_t*>(s), 9), 0xCBF43926u);
  EXPECT_EQ(Crc32(nullptr, 0), 0u);
}

TEST(MapFileTest, LoadsPythonWritersFile) {
  MODEMAP_REQUIRE_MAP(path);
  ModeSequenceMap map = LoadMap(path);
  EXPECT_EQ(map.n, 2);
  EXPECT_EQ(map.m, 1);
  EXPECT_EQ(map.horizon, 10);
  EXPECT_EQ(map.n_modes(), 2);
  ASSERT_GT(map.sequences.size(), 0u);
  for (const auto& s : map.sequences) {
    EXPECT_EQ(static_cast<int>(s.modes.size()), map.horizon);
    for (Eigen::Index v = 0; v < s.vertices.rows(); ++v) {
      EXPECT_TRUE(s.region.Contains(s.vertices.row(v).transpose(), 1e-6));
    }
  }
  EXPECT_EQ(map.metadata_json.front(), '{');
}

// Format version 2: the Python writer's vertex-form copy of the test map loads with 0-row
// regions and the same vertices, and StoredSequence::Contains agrees with the halfspace form
// (the regions are triangles: conv(vertices) is the same set) away from the boundary.
TEST(MapFileTest, LoadsVertexFormCopy) {
  MODEMAP_REQUIRE_MAP(path);
  const ModeSequenceMap h = LoadMap(path);
  const ModeSequenceMap v = LoadMap(test::TestMapPath("pendulum_vertex_test.modemap"));
  ASSERT_EQ(h.sequences.size(), v.sequences.size());
  const std::vector<std::uint8_t> bytes =
      test::ReadBytes(test::TestMapPath("pendulum_vertex_test.modemap"));
  EXPECT_EQ(bytes[8], 2);  // version 2
  std::srand(3);
  HullWorkspace ws;
  int inside = 0, compared = 0;
  for (std::size_t k = 0; k < v.sequences.size(); ++k) {
    const StoredSequence& sv = v.sequences[k];
    const StoredSequence& sh = h.sequences[k];
    EXPECT_TRUE(sv.vertex_form());
    EXPECT_FALSE(sh.vertex_form());
    EXPECT_EQ(sv.region.rows(), 0);
    EXPECT_EQ(sv.region.dim(), 2);
    EXPECT_EQ(sv.modes, sh.modes);
    EXPECT_EQ(sv.vertices, sh.vertices);
    const Eigen::VectorXd lo = sh.vertices.colwise().minCoeff().transpose();
    const Eigen::VectorXd hi = sh.vertices.colwise().maxCoeff().transpose();
    for (int i = 0; i < 200; ++i) {
      Eigen::VectorXd r = (Eigen::VectorXd::Random(2).array() + 1.0) / 2.0;
      Eigen::VectorXd x =
          lo.array() - 0.2 * (hi - lo).array() + 1.4 * r.array() * (hi - lo).array();
      // skip states within 1e-7 of the boundary (the two tests measure the tolerance differently)
      const double margin =
          ((sh.region.A * x - sh.region.b).array() / sh.region.A.rowwise().norm().array())
              .maxCoeff();
      if (std::abs(margin) < 1e-7) continue;
      ++compared;
      const bool in = sh.Contains(x, 1e-9);
      inside += in;
      EXPECT_EQ(sv.Contains(x, 1e-9, ws), in) << "sequence " << k;
      EXPECT_EQ(sv.Contains(x), in);
    }
    for (Eigen::Index j = 0; j < sv.vertices.rows(); ++j)
      EXPECT_TRUE(sv.Contains(sv.vertices.row(j).transpose(), 1e-9, ws));
  }
  EXPECT_GT(compared, 1000);
  EXPECT_GT(inside, 100);
  EXPECT_LT(inside, compared - 100);
}

// A region with 0 rows: vertex form in version 2, refused in version 1; 0 vertices refused in
// both; a wrong column count refused.
TEST(MapFileTest, VertexFormRules) {
  MODEMAP_REQUIRE_MAP(path);
  const std::string vpath = test::TestMapPath("pendulum_vertex_test.modemap");
  const std::vector<std::uint8_t> good = test::ReadBytes(vpath);
  const ModeSequenceMap map = LoadMap(vpath);
  const StoredSequence& last = map.sequences.back();
  // the last region: u32 0, u32 n, then the vertex matrix up to the checksum
  const std::size_t rat = good.size() - 4 - (8 + 8 * last.vertices.size()) - 8;
  ASSERT_EQ(ReadBytesU32(good, rat), 0u);
  ASSERT_EQ(ReadBytesU32(good, rat + 4), 2u);
  std::size_t off = 0;
  {  // the same bytes as version 1: 0 rows are an empty polytope (the first region's offset)
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 8, 1);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kEmptyPolytope);
    EXPECT_LT(off, rat);
  }
  {  // region in R^3
    std::vector<std::uint8_t> b = good;
    PutU32(&b, rat + 4, 3);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kDimensions);
    EXPECT_EQ(off, rat);
  }
  {  // no vertices: 0 x 2 vertex matrix
    std::vector<std::uint8_t> b(good.begin(), good.begin() + rat + 8);
    b.resize(rat + 16 + 4, 0);
    PutU32(&b, rat + 12, 2);
    const std::uint64_t size = b.size();
    for (int i = 0; i < 8; ++i) b[16 + i] = static_cast<std::uint8_t>(size >> (8 * i));
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kEmptyPolytope);
    EXPECT_EQ(off, rat + 8);
  }
  {  // NaN vertex
    std::vector<std::uint8_t> b = good;
    const double nan = std::numeric_limits<double>::quiet_NaN();
    std::memcpy(&b[b.size() - 4 - 8], &nan, 8);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kNonFinite);
    EXPECT_EQ(off, rat + 16);
  }
}

TEST(MapFileTest, RefusesEachMalformation) {
  MODEMAP_REQUIRE_MAP(path);
  const std::vector<std::uint8_t> good = test::ReadBytes(path);
  ASSERT_NO_THROW(ParseMap(good.data(), good.size()));
  std::size_t off = 0;
  {  // truncated below the header
    std::vector<std::uint8_t> b(good.begin(), good.begin() + 20);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kTruncated);
  }
  {  // truncated file
    std::vector<std::uint8_t> b(good.begin(), good.end() - 9);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kTruncated);
    EXPECT_EQ(off, 16u);
  }
  {  // trailing bytes
    std::vector<std::uint8_t> b = good;
    b.push_back(0);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kTrailingBytes);
  }
  {  // magic
    std::vector<std::uint8_t> b = good;
    b[3] = 'X';
    EXPECT_EQ(ErrorOf(b, &off), MapError::kMagic);
    EXPECT_EQ(off, 0u);
  }
  {  // version (1 and 2 are read)
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 8, 3);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kVersion);
    EXPECT_EQ(off, 8u);
  }
  {  // checksum (one payload bit)
    std::vector<std::uint8_t> b = good;
    b[good.size() / 2] ^= 0x10;
    EXPECT_EQ(ErrorOf(b, &off), MapError::kChecksum);
    EXPECT_EQ(off, good.size() - 4);
  }
  {  // dimensions: n = 3 in the header
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 24, 3);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kDimensions);
  }
  {  // zero horizon
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 36, 0);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kDimensions);
    EXPECT_EQ(off, 36u);
  }
  {  // non-finite: the last f64 of the last sequence's vertices
    std::vector<std::uint8_t> b = good;
    double nan = std::numeric_limits<double>::quiet_NaN();
    std::memcpy(&b[b.size() - 4 - 8], &nan, 8);
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kNonFinite);
  }
  {  // one more sequence announced than stored
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 40, static_cast<std::uint32_t>(LoadMap(path).sequences.size() + 1));
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kTruncated);
  }
  {  // one less: bytes left before the checksum
    std::vector<std::uint8_t> b = good;
    PutU32(&b, 40, static_cast<std::uint32_t>(LoadMap(path).sequences.size() - 1));
    FixCrc(&b);
    EXPECT_EQ(ErrorOf(b, &off), MapError::kTrailingBytes);
  }
  EXPECT_THROW(LoadMap("/nonexistent/map.modemap"), MapFileError);
}

// Fuzz-ish: bit flips at many offsets (with the checksum repaired, so the parser itself is
// exercised) and every truncation length never crash; they are refused or parse to a map.
TEST(MapFileTest, CorruptedCopiesNeverCrash) {
  MODEMAP_REQUIRE_MAP(path);
  const std::vector<std::uint8_t> good = test::ReadBytes(path);
  std::mt19937 rng(1234);
  int refused = 0, accepted = 0;
  for (std::size_t off = 0; off + 4 < good.size(); off += 1) {
    for (int rep = 0; rep < 2; ++rep) {
      std::vector<std::uint8_t> b = good;
      b[off] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
      if (rep == 1) b[off] = static_cast<std::uint8_t>(rng());
      if (off >= 16) FixCrc(&b);
      try {
        ModeSequenceMap m = ParseMap(b.data(), b.size());
        ++accepted;
        EXPECT_EQ(m.n, 2);
      } catch (const MapFileError& e) {
        ++refused;
        EXPECT_NE(std::string(e.what()).find("map file"), std::string::npos);
      }
    }
  }
  for (std::size_t len = 0; len < good.size(); len += 7) {
    std::vector<std::uint8_t> b(good.begin(), good.begin() + len);
    EXPECT_THROW(ParseMap(b.data(), b.size()), MapFileError);
  }
  EXPECT_GT(refused, 100);
  RecordProperty("accepted", accepted);
}

}  // namespace
}  // namespace modemap
