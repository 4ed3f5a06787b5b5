#include "modemap/map_file.hpp"

#include <cmath>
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
