// Strict LCM decoding (lcm_util.hpp, reliability.md item 8): each kind of malformed message gets
// its error, and 100000 seeded random corruptions of each message type decode or are refused
// without a crash, a huge allocation or an inconsistent array (run under MODEMAP_SANITIZE too).
#include <cstdio>
#include <random>
#include <vector>

#include "expect.hpp"
#include "lcm_util.hpp"
#include "modemap_lcm/command_t.hpp"
#include "modemap_lcm/environment_t.hpp"
#include "modemap_lcm/push_t.hpp"
#include "modemap_lcm/state_t.hpp"

namespace mp = modemap_programs;

namespace {

using ::modemap_programs::test::failures;

template <typename Msg>
std::vector<std::uint8_t> Encode(const Msg& m) {
  std::vector<std::uint8_t> b(m.getEncodedSize());
  m.encode(b.data(), 0, static_cast<int>(b.size()));
  return b;
}

void PutI32(std::vector<std::uint8_t>* b, int at, std::int32_t v) {
  auto u = static_cast<std::uint32_t>(v);
  for (int i = 0; i < 4; ++i) (*b)[at + i] = static_cast<std::uint8_t>(u >> (24 - 8 * i));
}

// Array layouts as the programs derive them from the generated code (lcm_util.hpp).
const mp::ArrayLayout kStateLayout =
    mp::DeriveArrayLayout<modemap_lcm::state_t>([](modemap_lcm::state_t& m, int k) {
      m.n = k;
      m.x.resize(k);
    });
const mp::ArrayLayout kCommandLayout =
    mp::DeriveArrayLayout<modemap_lcm::command_t>([](modemap_lcm::command_t& m, int k) {
      m.m = k;
      m.u.resize(k);
    });
const mp::ArrayLayout kPushLayout =
    mp::DeriveArrayLayout<modemap_lcm::push_t>([](modemap_lcm::push_t& m, int k) {
      m.n = k;
      m.dx.resize(k);
    });
const mp::ArrayLayout kEnvironmentLayout =
    mp::DeriveArrayLayout<modemap_lcm::environment_t>([](modemap_lcm::environment_t& m, int k) {
      m.p = k;
      m.theta.resize(k);
    });
const int kStateLen = kStateLayout.length_offset, kCommandLen = kCommandLayout.length_offset,
          kPushLen = kPushLayout.length_offset, kEnvironmentLen = kEnvironmentLayout.length_offset;

// The derived offset must be where the generated encoder writes the length: for several lengths
// and distinctive values in every other field, the big-endian int32 there equals the length.
template <typename Msg, typename Fill>
void CheckLayout(const mp::ArrayLayout& l, Fill fill) {
  EXPECT(l.length_offset >= 8 && l.elem_size == 8);
  for (int k : {0, 1, 3, 77}) {
    Msg m;
    fill(m, k);
    const auto b = Encode(m);
    EXPECT(mp::ReadBigEndianI32(b.data() + l.length_offset) == k);
    Msg out;
    EXPECT(mp::DecodeStrict(b.data(), static_cast<int>(b.size()), l, &out) == mp::DecodeError::kOk);
  }
}

template <typename Msg>
void Fuzz(const std::vector<std::uint8_t>& good, int length_offset, std::mt19937* rng) {
  for (int it = 0; it < 100000; ++it) {
    std::vector<std::uint8_t> b = good;
    switch ((*rng)() % 5) {
      case 0:
        for (int j = 0, k = 1 + (*rng)() % 4; j < k; ++j)
          b[(*rng)() % b.size()] ^= 1 + (*rng)() % 255;
        break;
      case 1:
        b.resize((*rng)() % b.size());
        break;
      case 2:
        for (int j = 0, k = 1 + (*rng)() % 16; j < k; ++j)
          b.push_back(static_cast<std::uint8_t>((*rng)()));
        break;
      case 3:
        PutI32(&b, length_offset, static_cast<std::int32_t>((*rng)()));
        break;
      default:
        b.resize((*rng)() % 200);
        for (auto& c : b) c = static_cast<std::uint8_t>((*rng)());
    }
    Msg out;
    if (mp::DecodeStrict(b.data(), static_cast<int>(b.size()), length_offset, 8, &out) ==
        mp::DecodeError::kOk)
      EXPECT(static_cast<int>(out.getEncodedSize()) == static_cast<int>(b.size()));
  }
}

}  // namespace

int main() {
  modemap_lcm::state_t s;
  s.utime = 1;
  s.seq = 2;
  s.step = 2;
  s.n = 2;
  s.x = {0.1, -0.2};
  s.mode = 0;
  s.outside = false;
  s.pushed = false;
  const auto good = Encode(s);
  modemap_lcm::state_t out;
  auto dec = [&](std::vector<std::uint8_t> b) {
    return mp::DecodeStrict(b.data(), static_cast<int>(b.size()), kStateLen, 8, &out);
  };
  EXPECT(dec(good) == mp::DecodeError::kOk && out.n == 2 && out.x.size() == 2 && out.x[1] == -0.2);
  EXPECT(dec({good.begin(), good.begin() + 5}) == mp::DecodeError::kTooShort);
  auto b = good;
  b[0] ^= 1;
  EXPECT(dec(b) == mp::DecodeError::kFingerprint);
  EXPECT(dec({good.begin(), good.end() - 1}) == mp::DecodeError::kTruncated);
  b = good;
  b.push_back(0);
  EXPECT(dec(b) == mp::DecodeError::kTrailingBytes);
  b = good;
  PutI32(&b, kStateLen, -3);
  EXPECT(dec(b) == mp::DecodeError::kBadLength);
  PutI32(&b, kStateLen, 1 << 30);
  EXPECT(dec(b) == mp::DecodeError::kBadLength);
  PutI32(&b, kStateLen, 3);  // claims more doubles than the bytes hold
  EXPECT(dec(b) == mp::DecodeError::kTruncated);
  modemap_lcm::command_t c;
  EXPECT(mp::DecodeStrict(good.data(), static_cast<int>(good.size()), kCommandLen, 8, &c) ==
         mp::DecodeError::kFingerprint);

  modemap_lcm::command_t cmd;
  cmd.utime = 1;
  cmd.seq = 0;
  cmd.state_seq = 2;
  cmd.state_utime = 1;
  cmd.m = 1;
  cmd.u = {0.5};
  cmd.source = 0;
  modemap_lcm::push_t push;
  push.utime = 1;
  push.seq = 0;
  push.n = 2;
  push.dx = {0.0, 0.3};
  CheckLayout<modemap_lcm::state_t>(kStateLayout, [](modemap_lcm::state_t& m, int k) {
    m.utime = 0x0102030405060708;
    m.seq = -1;
    m.step = 0x7f7f7f7f7f7f7f7f;
    m.n = k;
    m.x.assign(k, -1.0);
    m.mode = -1;
    m.outside = true;
    m.pushed = true;
  });
  CheckLayout<modemap_lcm::command_t>(kCommandLayout, [](modemap_lcm::command_t& m, int k) {
    m.utime = 0x0102030405060708;
    m.seq = -1;
    m.state_seq = -2;
    m.state_utime = 0x7f7f7f7f7f7f7f7f;
    m.m = k;
    m.u.assign(k, -1.0);
    m.source = -1;
  });
  CheckLayout<modemap_lcm::push_t>(kPushLayout, [](modemap_lcm::push_t& m, int k) {
    m.utime = 0x0102030405060708;
    m.seq = -1;
    m.n = k;
    m.dx.assign(k, -1.0);
  });
  CheckLayout<modemap_lcm::environment_t>(kEnvironmentLayout,
                                          [](modemap_lcm::environment_t& m, int k) {
                                            m.utime = 0x0102030405060708;
                                            m.seq = -1;
                                            m.p = k;
                                            m.theta.assign(k, -1.0);
                                          });
  // Overflow-safe differences of sender-controlled times.
  EXPECT(mp::SatSub(0, INT64_MIN) == INT64_MAX);
  EXPECT(mp::SatSub(INT64_MIN, 1) == INT64_MIN);
  EXPECT(mp::SatSub(1700000000000000, INT64_MIN) == INT64_MAX);
  EXPECT(mp::SatSub(5, 7) == -2);
  std::mt19937 rng(0);
  Fuzz<modemap_lcm::state_t>(good, kStateLen, &rng);
  Fuzz<modemap_lcm::command_t>(Encode(cmd), kCommandLen, &rng);
  Fuzz<modemap_lcm::push_t>(Encode(push), kPushLen, &rng);
  modemap_lcm::environment_t env;
  env.utime = 1;
  env.seq = 0;
  env.p = 1;
  env.theta = {0.1};
  Fuzz<modemap_lcm::environment_t>(Encode(env), kEnvironmentLen, &rng);
  if (failures == 0) std::printf("lcm decode: all checks passed\n");
  return failures == 0 ? 0 : 1;
}
