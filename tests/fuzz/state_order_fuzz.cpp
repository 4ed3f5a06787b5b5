// libFuzzer target: the controller's state input rule (cpp/programs/state_filter.hpp) driven by
// arbitrary bytes through the model of cpp/programs/state_order_check.hpp. Each 26-byte record is
// one event: a genuine state (the stream goes on), a blind forgery of any kind and parameters,
// a drain, or (after a first byte 0xff) an arbitrary state with no genuine stream. A broken
// invariant (a genuine state refused or unanswered, a refused state answered within a period of
// the last command, counters that do not add up) traps. Built and run by tools/fuzz.py.
#include <cstdint>
#include <cstdio>
#include <cstring>

#include "state_order_check.hpp"

namespace mp = modemap_programs;

namespace {
std::uint64_t Take64(const std::uint8_t* p) {
  std::uint64_t v;
  std::memcpy(&v, p, 8);
  return v;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  mp::StateOrderModel model;
  const bool raw = size > 0 && data[0] == 0xff;
  constexpr std::size_t kRecord = 26;
  for (std::size_t at = raw ? 1 : 0; at + kRecord <= size && at < 26 * 4000; at += kRecord) {
    const std::uint8_t* r = data + at;
    const std::uint64_t a = Take64(r + 2), b = Take64(r + 10), c = Take64(r + 18);
    if (raw) {
      model.Raw(static_cast<std::int64_t>(a), static_cast<std::int64_t>(b) % 1000000000,
                static_cast<std::int32_t>(r[0] % 5), (r[1] & 7) != 0, static_cast<std::int64_t>(c));
      if (r[1] & 8) model.Drain();
    } else if (r[0] % 4 == 0) {
      model.Genuine();
    } else if (r[0] % 4 == 3) {
      model.Drain();
    } else {
      model.Forge(r[1], a, b, static_cast<double>(c % 1000) / 1000.0);
    }
    if (!model.failure().empty()) break;
  }
  const std::string why = model.Finish();
  if (!why.empty()) {
    std::fprintf(stderr, "state order invariant broken: %s\n", why.c_str());
    __builtin_trap();
  }
  return 0;
}
