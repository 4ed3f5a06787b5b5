// The controller's state input rule (state_filter.hpp) as properties over seeded random message
// sequences (state_order_check.hpp has the model and the invariants A, B, C), and a few fixed
// cases of the rule itself (restart after the silence, the counters).
#include <cstdio>
#include <random>

#include "expect.hpp"
#include "state_order_check.hpp"

namespace mp = modemap_programs;

namespace {

using ::modemap_programs::test::failures;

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
  EXPECT(check(0, 20, 20).refused);     // a restart 10 ms after the last state
  EXPECT(check(9, 25, 200).refused);    // 175 ms ahead of the wall clock: the future
  EXPECT(!check(9, 30, 30).refused);    // the refused one did not advance the ordering
  EXPECT(check(3000, 40, 40).refused);  // a jump: a new stream, refused
  // 51 ms of silence: a new stream, but it must show two consecutive states first
  EXPECT(check(0, 81, 81).refused);
  EXPECT(check(555555, 82, 82).refused);        // a forgery with a random seq does not continue it
  const mp::StateVerdict v = check(1, 91, 91);  // continues seq 0: accepted as a restart
  EXPECT(!v.refused && v.restart);
  EXPECT(f.checked() == 9 && f.accepted() == 4 && f.restarts() == 1 && f.restarts_refused() == 4 &&
         f.future() == 1);
  // A flood of random-seq forgeries after a silence (a sender starting or restarting) never
  // continues itself; the genuine stream gets in at its second state, under the flood.
  std::uint64_t r = 12345;
  auto forged = [&](std::int64_t t_ms) {
    r = r * 6364136223846793005ull + 1442695040888963407ull;
    return check(static_cast<std::int64_t>(r >> 20), t_ms, t_ms);
  };
  for (std::int64_t t = 200; t < 260; ++t) EXPECT(forged(t).refused);  // silence > 50 ms before
  EXPECT(check(50000, 260, 260).refused);  // the genuine sender restarting: a candidate
  for (std::int64_t t = 261; t < 270; ++t) EXPECT(forged(t).refused);
  const mp::StateVerdict g = check(50001, 270, 270);
  EXPECT(!g.refused && g.restart);
  EXPECT(f.restarts() == 2);
}

// Environment parameters (issue 22): the same StateFilter with the box Theta, and ThetaHistory's
// choice, over 300 random sequences of 1000 environment messages (NaN, outside the box, wrong p,
// older, duplicates, jumps, from the future) and states at random utimes: every refusal is
// counted once, a theta outside the box or non-finite is never accepted, and the theta chosen
// for a state is the newest accepted one not after it and not older than the bound (a brute
// force over the kept entries), else none.
void EnvironmentParameters() {
  const double lower[2] = {0.07, -1.0}, upper[2] = {0.11, 1.0};
  const std::int64_t wall0 = 1700000000000000, ms = 1000000;
  const int cap = 16;
  long accepted = 0, refused = 0, chosen = 0, unknown = 0;
  for (unsigned seed = 0; seed < 300; ++seed) {
    std::mt19937_64 rng(5000 + seed);
    std::uniform_real_distribution<double> unit(0, 1);
    mp::StateFilter f(mp::StateFilterOptions{2, 0.1, 0.1, 1000, 50 * ms, lower, upper});
    mp::ThetaHistory h(2, cap);
    struct Kept {
      std::int64_t seq, utime;
      double t0, t1;
    };
    std::vector<Kept> kept;
    std::int64_t seq = 0, t_ms = 0;
    for (int k = 0; k < 1000; ++k) {
      t_ms += static_cast<std::int64_t>(rng() % 12);
      seq += rng() % 10 == 0 ? static_cast<std::int64_t>(rng() % 3000) - 1000 : 1;
      double th[3] = {0.07 + 0.04 * unit(rng), 2 * unit(rng) - 1, 0.0};
      if (rng() % 15 == 0) th[rng() % 2] = std::nan("");
      if (rng() % 15 == 0) th[0] = rng() % 2 ? 0.2 : 0.0;  // outside the box
      const std::int32_t p = rng() % 25 == 0 ? static_cast<std::int32_t>(rng() % 4) : 2;
      const std::int64_t utime_ms = t_ms + static_cast<std::int64_t>(rng() % 300) - 150;
      const mp::StateVerdict v =
          f.Check(seq, wall0 + utime_ms * 1000, p, th, static_cast<std::size_t>(p < 3 ? p : 3),
                  wall0 + t_ms * 1000, t_ms * ms);
      if (v.refused) {
        ++refused;
      } else {
        ++accepted;
        EXPECT(p == 2 && std::isfinite(th[0]) && std::isfinite(th[1]));
        EXPECT(th[0] >= lower[0] && th[0] <= upper[0] && th[1] >= lower[1] && th[1] <= upper[1]);
        EXPECT(kept.empty() || wall0 + utime_ms * 1000 >= kept.back().utime);
        h.Add(seq, wall0 + utime_ms * 1000, th);
        kept.push_back({seq, wall0 + utime_ms * 1000, th[0], th[1]});
      }
      // A state at a random utime near now, the age bound 30 ms (or none)
      const std::int64_t state_utime =
          wall0 + (t_ms + static_cast<std::int64_t>(rng() % 80) - 60) * 1000;
      const std::int64_t max_age = rng() % 5 == 0 ? -1 : 30000;
      const auto got = h.Select(state_utime, max_age);
      const Kept* want = nullptr;
      const std::size_t first = kept.size() > cap ? kept.size() - cap : 0;
      for (std::size_t i = kept.size(); i-- > first;)
        if (kept[i].utime <= state_utime) {
          if (max_age < 0 || state_utime - kept[i].utime <= max_age) want = &kept[i];
          break;
        }
      EXPECT(got.has_value() == (want != nullptr));
      if (got && want) {
        EXPECT(got->seq == want->seq && got->utime == want->utime);
        EXPECT(got->theta[0] == want->t0 && got->theta[1] == want->t1);
        ++chosen;
      } else {
        ++unknown;
      }
    }
    EXPECT(f.checked() == f.accepted() + f.wrong_size() + f.nonfinite() + f.outside() + f.stale() +
                              f.future() + f.out_of_order() + f.restarts_refused());
    EXPECT(f.outside() > 0 && f.nonfinite() > 0 && f.wrong_size() > 0);
  }
  std::printf(
      "environment: %ld accepted, %ld refused; theta chosen for %ld states, unknown for "
      "%ld; all as the brute force\n",
      accepted, refused, chosen, unknown);
}

}  // namespace

int main() {
  FixedCases();
  EnvironmentParameters();
  GenuineStreamAmongBlindForgeries();
  ArbitrarySequences();
  if (failures) {
    std::fprintf(stderr, "%d failures\n", failures);
    return 1;
  }
  std::printf("state filter: all properties hold\n");
  return 0;
}
