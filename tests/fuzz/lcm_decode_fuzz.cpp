// libFuzzer target: the strict LCM decoders of the programs (cpp/programs/lcm_util.hpp) for
// state_t, command_t and push_t on arbitrary bytes. A decoded message must re-encode to exactly
// the input; anything else must be refused without a crash or a large allocation. The first byte
// picks the type; the rest is the message, with the type's fingerprint written in front half of
// the time so that the fuzzer gets past the fingerprint check. Built and run by tools/fuzz.py.
#include <cstdint>
#include <vector>

#include "lcm_util.hpp"
#include "modemap_lcm/command_t.hpp"
#include "modemap_lcm/push_t.hpp"
#include "modemap_lcm/state_t.hpp"

namespace mp = modemap_programs;

namespace {

template <typename Msg, typename Resize>
void Check(const std::uint8_t* data, std::size_t size, bool fix_hash, Resize resize) {
  static const mp::ArrayLayout layout = mp::DeriveArrayLayout<Msg>(resize);
  std::vector<std::uint8_t> b(data, data + size);
  if (fix_hash && b.size() >= 8) {
    const std::uint64_t h = static_cast<std::uint64_t>(Msg::getHash());
    for (int i = 0; i < 8; ++i) b[i] = static_cast<std::uint8_t>(h >> (56 - 8 * i));
  }
  Msg out;
  if (mp::DecodeStrict(b.data(), static_cast<int>(b.size()), layout, &out) == mp::DecodeError::kOk) {
    std::vector<std::uint8_t> again(out.getEncodedSize());
    if (again.size() != b.size()) __builtin_trap();
    out.encode(again.data(), 0, static_cast<int>(again.size()));
    if (again != b) __builtin_trap();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1 || size > (1 << 16)) return 0;
  const bool fix = data[0] & 0x80;
  switch (data[0] % 3) {
    case 0:
      Check<modemap_lcm::state_t>(data + 1, size - 1, fix, [](modemap_lcm::state_t& m, int k) { m.n = k; m.x.resize(k); });
      break;
    case 1:
      Check<modemap_lcm::command_t>(data + 1, size - 1, fix, [](modemap_lcm::command_t& m, int k) { m.m = k; m.u.resize(k); });
      break;
    default:
      Check<modemap_lcm::push_t>(data + 1, size - 1, fix, [](modemap_lcm::push_t& m, int k) { m.n = k; m.dx.resize(k); });
  }
  return 0;
}
