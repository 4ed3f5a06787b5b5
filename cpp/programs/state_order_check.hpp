// A model of modemap-controller's state input (state_filter.hpp: StateFilter + AnswerGate, driven
// as the program drives them) and the invariants it must keep, for state_filter_test.cpp (seeded
// random sequences, ctest) and tests/fuzz/state_order_fuzz.cpp (libFuzzer):
//  A. a genuine continuous stream (seq +1, utime one period later, one state per period) is
//     never refused nor left unanswered because of interleaved *blind* forgeries: states that do
//     not continue the stream (seq outside (last, last + max_seq_jump], utime older, stale, from
//     the future, of the wrong size, non-finite);
//  B. refused input adds at most one command per period: a command answering a refused state
//     goes out only when no command went out within the last period;
//  C. the counters add up: every checked state is accepted or refused for exactly one reason,
//     and every offered state is answered, superseded or counted unanswered.
// (A forgery that continues the stream, seq in the window and a current utime, is accepted like
// a genuine state: LCM cannot authenticate senders, docs/reliability.md item 21.)
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "state_filter.hpp"

namespace modemap_programs {

struct ModelState {
  std::int64_t seq = 0, utime = 0;
  std::int32_t n = 0;
  std::vector<double> x;
};

class StateOrderModel {
 public:
  static constexpr std::int64_t kPeriodNs = 10000000;  // 10 ms
  static constexpr std::int64_t kWallBaseUs = 1700000000000000;
  static constexpr int kN = 2;

  StateOrderModel()
      : filter_(StateFilterOptions{kN, 0.1, 0.1, 1000, 50000000}) {}  // 100 ms, 1000, 50 ms

  // Forgery kinds; the parameters are arbitrary (any bits), mapped into the kind's range.
  enum Kind {
    kBlindSeq,
    kSeqDrop,
    kOlder,
    kDuplicate,
    kStale,
    kFuture,
    kWrongSize,
    kNonFinite,
    kKinds
  };

  // The next genuine state, one period after the previous one.
  void Genuine() {
    now_ns_ = (genuine_count_ + 1) * kPeriodNs;
    ModelState s{genuine_seq_, Wall(), kN, {0.1, -0.2}};
    const bool accepted = Offer(std::move(s), /*genuine=*/true);
    if (!accepted) Fail("genuine state " + std::to_string(genuine_seq_) + " refused");
    ++genuine_seq_;
    ++genuine_count_;
  }

  // A forgery of `kind` at fraction `at` (0..1) of the period after the last genuine state.
  void Forge(unsigned kind, std::uint64_t a, std::uint64_t b, double at) {
    if (!(at >= 0 && at < 1)) at = 0.5;
    now_ns_ = genuine_count_ * kPeriodNs + static_cast<std::int64_t>(at * kPeriodNs) + 1;
    const std::int64_t last = genuine_seq_ - 1, jump = 1000;
    ModelState s{last, Wall(), kN, {0.0, 0.0}};
    switch (kind % kKinds) {
      case kBlindSeq:  // any seq outside (last, last + jump]
        s.seq = static_cast<std::int64_t>(a);
        if (s.seq > last && SaturatingSub(s.seq, last) <= jump) s.seq = last + jump + 1 + (a % 7);
        break;
      case kSeqDrop:
        s.seq = last - 1 - static_cast<std::int64_t>(a % 100000);
        break;
      case kOlder:  // a seq in the window, an older utime
        s.seq = last + 1 + static_cast<std::int64_t>(a % jump);
        s.utime = last_genuine_utime_ - 1 - static_cast<std::int64_t>(b % 1000000);
        break;
      case kDuplicate:
        s.seq = last;
        break;
      case kStale:
        s.seq = last + 1 + static_cast<std::int64_t>(a % jump);
        s.utime = Wall() - 100001 - static_cast<std::int64_t>(b % 1000000000);
        break;
      case kFuture:
        s.seq = static_cast<std::int64_t>(a);
        s.utime = Wall() + 100001 + static_cast<std::int64_t>(b % 1000000000);
        break;
      case kWrongSize:
        s.seq = last + 1;
        s.n = static_cast<std::int32_t>(a % 5);
        s.x.assign(b % 5, 0.0);
        if (s.n == kN && s.x.size() == static_cast<std::size_t>(kN)) s.n = kN + 1;
        break;
      case kNonFinite:
        s.seq = last + 1;
        s.x[a % kN] = (b & 1) ? std::numeric_limits<double>::quiet_NaN()
                              : std::numeric_limits<double>::infinity();
        break;
    }
    if (genuine_count_ == 0 && kind % kKinds != kWrongSize && kind % kKinds != kNonFinite &&
        kind % kKinds != kStale && kind % kKinds != kFuture)
      return;  // before the stream, a forgery is simply the first state: not a forgery
    if (Offer(std::move(s), /*genuine=*/false))
      Fail("a blind forgery (kind " + std::to_string(kind % kKinds) + ") was accepted");
  }

  // Any state (no genuine stream: invariants B and C only), `advance_ns` after the previous
  // message (the clock never goes back), utime `utime_offset_us` from the wall clock.
  void Raw(std::int64_t seq, std::int64_t utime_offset_us, std::int32_t n, bool finite,
           std::int64_t advance_ns) {
    raw_ = true;
    now_ns_ += advance_ns < 0 ? 0 : advance_ns % (10 * kPeriodNs);
    ModelState s{seq, SaturatingSub(Wall(), -utime_offset_us), n, {}};
    s.x.assign(n >= 0 && n <= kN + 1 ? n : 1, finite ? 0.5 : std::nan(""));
    Offer(std::move(s), /*genuine=*/false);
  }

  // The program drains LCM's queue and decides; the model does so after every genuine state
  // (the program runs in real time) and wherever the caller asks.
  void Drain() {
    const auto answer = gate_.Decide(now_ns_, last_publish_ns_, kPeriodNs);
    if (answer == Gate::Answer::kValid) {
      if (!raw_ && gate_.valid().seq != awaiting_genuine_)
        Fail("answered state " + std::to_string(gate_.valid().seq) + ", not the genuine " +
             std::to_string(awaiting_genuine_));
      awaiting_genuine_ = -1;
      Publish();
    } else if (answer == Gate::Answer::kRefused) {
      if (SaturatingSub(now_ns_, last_publish_ns_) < kPeriodNs)
        Fail("a refused state was answered within a period of the last command");
      Publish();
    }
    gate_.Clear();
  }

  // Checks the counters (C) and that every genuine state was answered; "" when all held.
  std::string Finish() {
    Drain();
    if (awaiting_genuine_ >= 0) Fail("a genuine state was not answered");
    const StateFilter& f = filter_;
    if (f.checked() != f.accepted() + f.wrong_size() + f.nonfinite() + f.outside() + f.stale() +
                           f.future() + f.out_of_order() + f.restarts_refused())
      Fail("the filter's counters do not add up");
    if (f.checked() != offered_) Fail("a state was not checked exactly once");
    if (f.accepted() != gate_.valid_answered() + gate_.superseded())
      Fail("an accepted state was neither answered nor superseded");
    if (offered_ - f.accepted() != gate_.refused_answered() + gate_.refused_unanswered())
      Fail("a refused state was neither answered nor counted unanswered");
    if (commands_ != gate_.valid_answered() + gate_.refused_answered())
      Fail("commands differ from the answers");
    if (!raw_ && f.restarts() != 0) Fail("a forgery restarted the stream");
    return failure_;
  }

  long commands() const { return commands_; }
  long refused() const { return offered_ - filter_.accepted(); }
  const std::string& failure() const { return failure_; }

 private:
  using Gate = AnswerGate<ModelState>;

  std::int64_t Wall() const { return kWallBaseUs + now_ns_ / 1000; }
  void Fail(const std::string& why) {
    if (failure_.empty()) failure_ = why;
  }

  bool Offer(ModelState&& s, bool genuine) {
    ++offered_;
    const StateVerdict v =
        filter_.Check(s.seq, s.utime, s.n, s.x.data(), s.x.size(), Wall(), now_ns_);
    if (v.refused) {
      gate_.OfferRefused(std::move(s), now_ns_, v.refused);
      return false;
    }
    if (genuine) {
      if (awaiting_genuine_ >= 0) Fail("a genuine state was superseded before its answer");
      awaiting_genuine_ = s.seq;
      last_genuine_utime_ = s.utime;
    }
    gate_.OfferValid(std::move(s), now_ns_);
    if (genuine) Drain();  // the program answers it at once
    return true;
  }

  void Publish() {
    ++commands_;
    last_publish_ns_ = now_ns_;
  }

  StateFilter filter_;
  Gate gate_;
  std::int64_t now_ns_ = 0, last_publish_ns_ = std::numeric_limits<std::int64_t>::min() / 2;
  std::int64_t genuine_seq_ = 0, genuine_count_ = 0, last_genuine_utime_ = 0;
  std::int64_t awaiting_genuine_ = -1;
  long offered_ = 0, commands_ = 0;
  bool raw_ = false;
  std::string failure_;
};

}  // namespace modemap_programs
