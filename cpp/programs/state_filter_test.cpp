// The controller's state input rule (state_filter.hpp) as properties over seeded random message
// sequences (state_order_check.hpp has the model and the invariants A, B, C), and a few fixed
// cases of the rule itself (restart after the silence, the counters).
#include <cstdio>
#include <random>

#include "state_order_check.hpp"

namespace mp = modemap_programs;

namespace {

int failures = 0;
#define EXPECT(cond)                                                           \
  do {                                                                         \
    if (!(cond)) {                                                             \
      std::fprintf(stderr, "%s:%d: expected %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                              \
    }                                                                          \
  } while (0)

// A: 300 genuine streams of 400 states, each period 0..6 blind forgeries of random kinds at
// random times, with random drains among them.
void GenuineStreamAmongBlindForgeries() {
  long forged = 0, commands = 0;
  for (unsigned seed = 0; seed < 300; ++seed) {
    std::mt19937_64 rng(seed);
    mp::StateOrderModel model;
    for (int k = 0; k < 400; ++k) {
      model.Genuine();
      const int count = static_cast<int>(rng() % 7);
      for (int j = 0; j < count; ++j) {
        model.Forge(static_cast<unsigned>(rng()), rng(), rng(),
                    std::uniform_real_distribution<double>(0, 1)(rng));
        ++forged;
        if (rng() % 3 == 0) model.Drain();
      }
    }
    const std::string why = model.Finish();
    if (!why.empty()) std::fprintf(stderr, "seed %u: %s\n", seed, why.c_str());
    EXPECT(why.empty());
    EXPECT(model.commands() == 400);  // the genuine answers and nothing else
    commands += model.commands();
  }
  std::printf("genuine streams: %ld forgeries interleaved, %ld commands, all genuine answered\n",
              forged, commands);
}

// B and C: 300 sequences of 2000 arbitrary states (seq, utime, size, values, arrival times).
void ArbitrarySequences() {
  long refused = 0, commands = 0;
  for (unsigned seed = 0; seed < 300; ++seed) {
    std::mt19937_64 rng(1000 + seed);
    mp::StateOrderModel model;
    std::int64_t seq = 0;
    for (int k = 0; k < 2000; ++k) {
      switch (rng() % 4) {
        case 0:
          seq += 1;
          break;
        case 1:
          seq = static_cast<std::int64_t>(rng());
          break;
        case 2:
          seq -= static_cast<std::int64_t>(rng() % 3);
          break;
        default:
          seq += static_cast<std::int64_t>(rng() % 2000);
          break;
      }
      const std::int64_t offset = static_cast<std::int64_t>(rng() % 400001) - 200000;
      model.Raw(seq, rng() % 50 == 0 ? static_cast<std::int64_t>(rng()) : offset,
                rng() % 20 == 0 ? static_cast<std::int32_t>(rng() % 4) : 2, rng() % 30 != 0,
                static_cast<std::int64_t>(rng() % (3 * mp::StateOrderModel::kPeriodNs)));
      if (rng() % 2 == 0) model.Drain();
    }
    const std::string why = model.Finish();
    if (!why.empty()) std::fprintf(stderr, "seed %u: %s\n", 1000 + seed, why.c_str());
    EXPECT(why.empty());
    refused += model.refused();
    commands += model.commands();
  }
  std::printf("arbitrary sequences: %ld refused states, %ld commands; counters add up\n", refused,
              commands);
}

// The rule's fixed cases: a restart is refused while the stream is alive and accepted after
// the silence; a forgery from the future does not advance the ordering.
void FixedCases() {
  const std::int64_t ms = 1000000, wall0 = 1700000000000000;
  mp::StateFilter f(mp::StateFilterOptions{1, 0.1, 0.1, 1000, 50 * ms});
  const double x = 1.0;
  auto check = [&](std::int64_t seq, std::int64_t t_ms, std::int64_t utime_ms) {
    return f.Check(seq, wall0 + utime_ms * 1000, 1, &x, 1, wall0 + t_ms * 1000, t_ms * ms);
  };
  EXPECT(!check(7, 0, 0).refused);
  EXPECT(!check(8, 10, 10).refused);
  EXPECT(check(0, 20, 20).refused);             // a restart 10 ms after the last state
  EXPECT(check(9, 25, 200).refused);            // 175 ms ahead of the wall clock: the future
  EXPECT(!check(9, 30, 30).refused);            // the refused one did not advance the ordering
  EXPECT(check(3000, 40, 40).refused);          // a jump: a new stream, refused
  const mp::StateVerdict v = check(0, 81, 81);  // 51 ms of silence: accepted as a restart
  EXPECT(!v.refused && v.restart);
  EXPECT(f.checked() == 7 && f.accepted() == 4 && f.restarts() == 1 && f.restarts_refused() == 2 &&
         f.future() == 1);
}

}  // namespace

int main() {
  FixedCases();
  GenuineStreamAmongBlindForgeries();
  ArbitrarySequences();
  if (failures) {
    std::fprintf(stderr, "%d failures\n", failures);
    return 1;
  }
  std::printf("state filter: all properties hold\n");
  return 0;
}
