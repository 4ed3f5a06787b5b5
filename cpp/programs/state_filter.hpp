// The controller's rule for accepting states and for answering them (docs/lcm.md,
// docs/reliability.md items 3, 12, 21 and 22), apart from LCM and the clocks so that
// state_filter_test.cpp (ctest) and tests/fuzz/state_order_fuzz.cpp (libFuzzer) can drive it
// with any sequence of messages and times:
//  - StateFilter: is a decoded state (seq, utime, n, x) accepted, or refused and why; the
//    ordering (seq +1..max_seq_jump, utime not older), stream restarts only after the restart
//    silence, the counters;
//  - the same StateFilter accepts environment_t messages (theta of a parametric map; the box
//    Theta as `lower`/`upper`: a theta outside it is refused too), and ThetaHistory keeps the
//    accepted ones for "the latest theta not newer than this state and not too old";
//  - AnswerGate: of the states that arrived since the last drain, which one gets a command now
//    (the newest valid one; else the newest refused one, unless a command went out within the
//    last period), with the superseded and unanswered ones counted.
// Header-only: modemap-controller is its user. Times are sender-controlled where they come from
// the message (seq, utime): every difference saturates instead of overflowing.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <utility>
#include <vector>

namespace modemap_programs {

// a - b saturated to the int64 range.
inline std::int64_t SaturatingSub(std::int64_t a, std::int64_t b) {
  std::int64_t r;
  if (__builtin_sub_overflow(a, b, &r)) return b < 0 ? INT64_MAX : INT64_MIN;
  return r;
}

struct StateFilterOptions {
  int n = 1;                            // the map's state dimension
  double max_state_age_s = 0.1;         // older utime (by the wall clock): stale; 0 disables
  double max_future_s = 0.1;            // utime ahead of the wall clock by more: from the future
  long max_seq_jump = 1000;             // seq ahead by more (or dropping): a new stream
  std::int64_t restart_silence_ns = 0;  // a new stream is accepted only after this silence
  // Environment parameters: the box [lower, upper] (n entries each, kept by the caller); a value
  // outside it (or NaN) is refused. nullptr: no box (states).
  const double* lower = nullptr;
  const double* upper = nullptr;
};

// The verdict on one state: refused == nullptr if accepted; restart: accepted as a new stream
// (Algorithm 1 starts over).
struct StateVerdict {
  const char* refused = nullptr;
  bool restart = false;
};

class StateFilter {
 public:
  explicit StateFilter(const StateFilterOptions& o) : o_(o) {}

  // The verdict on a decoded state received at recv_ns (CLOCK_MONOTONIC) when the wall clock
  // reads wall_us; an accepted state becomes the last one. O(n) work, no allocation.
  StateVerdict Check(std::int64_t seq, std::int64_t utime, std::int32_t n, const double* x,
                     std::size_t size, std::int64_t wall_us, std::int64_t recv_ns) {
    ++checked_;
    StateVerdict v;
    v.refused = Refusal(seq, utime, n, x, size, wall_us, recv_ns, &v.restart);
    if (v.refused) return v;
    ++accepted_;
    if (v.restart) ++restarts_;
    have_state_ = true;
    last_seq_ = seq;
    last_utime_ = utime;
    last_accepted_ns_ = recv_ns;
    return v;
  }

  bool have_state() const { return have_state_; }
  std::int64_t last_seq() const { return last_seq_; }
  std::int64_t last_utime() const { return last_utime_; }
  // For a refused restart: how long the current stream had been silent.
  std::int64_t last_silence_ns() const { return last_silence_ns_; }

  // Every checked state is counted once: checked = accepted + the seven refusals.
  long checked() const { return checked_; }
  long accepted() const { return accepted_; }
  long restarts() const { return restarts_; }  // of accepted: new streams
  long wrong_size() const { return wrong_size_; }
  long nonfinite() const { return nonfinite_; }
  long outside() const { return outside_; }  // outside the box (environment parameters only)
  long stale() const { return stale_; }
  long future() const { return future_; }
  long out_of_order() const { return out_of_order_; }
  long restarts_refused() const { return restarts_refused_; }

 private:
  const char* Refusal(std::int64_t seq, std::int64_t utime, std::int32_t n, const double* x,
                      std::size_t size, std::int64_t wall_us, std::int64_t recv_ns, bool* restart) {
    if (n != o_.n || static_cast<std::int64_t>(size) != o_.n) {
      ++wrong_size_;
      return "wrong state dimension";
    }
    for (std::size_t i = 0; i < size; ++i)
      if (!std::isfinite(x[i])) {
        ++nonfinite_;
        return "non-finite state";
      }
    if (o_.lower && o_.upper)
      for (std::size_t i = 0; i < size; ++i)
        if (!(x[i] >= o_.lower[i] && x[i] <= o_.upper[i])) {
          ++outside_;
          return "outside the map's parameter box";
        }
    const std::int64_t age_us = SaturatingSub(wall_us, utime);
    if (o_.max_state_age_s > 0 && age_us > static_cast<std::int64_t>(o_.max_state_age_s * 1e6)) {
      ++stale_;
      return "state stale";
    }
    // From the future: refused, and it does not advance the ordering (one forged utime must not
    // make every later genuine state "out of order").
    if (-age_us > static_cast<std::int64_t>(o_.max_future_s * 1e6)) {
      ++future_;
      return "state from the future (utime ahead of this clock)";
    }
    if (!have_state_) return nullptr;
    const std::int64_t dseq = SaturatingSub(seq, last_seq_);
    if (utime < last_utime_ || dseq == 0) {  // older (reordered, replayed) or a duplicate
      ++out_of_order_;
      return "state out of order";
    }
    if (dseq >= 1 && dseq <= o_.max_seq_jump) return nullptr;
    // Not older, with seq dropping (a sender restarting at 0) or jumping far ahead (a forged seq,
    // e.g. INT64_MAX or random): a new stream. While the current stream is alive (a state
    // accepted less than the restart silence ago) it is refused, so that a flood of forged states
    // cannot take over; after that silence it is accepted, counted, and Algorithm 1 starts over as
    // at tau = 0. (LCM has no authentication: a sender that reads the stream can send the next
    // seq; see docs/reliability.md item 21.)
    //
    // With a restart silence, a new stream must also show itself continuous: a restart is
    // accepted only when it continues a would-be restart seen within the silence before it (seq
    // one more, utime not older). A flood of forged states with random seq, which wins the race
    // for the first state after any silence (a sender that is starting or restarting), never
    // continues itself, so it cannot keep a genuine stream out; a genuine sender gets in one
    // state later than without the rule. (A forger that sends consecutive seq still can: LCM
    // has no authentication.)
    last_silence_ns_ = SaturatingSub(recv_ns, last_accepted_ns_);
    const bool continues = o_.restart_silence_ns == 0 || ContinuesCandidate(seq, utime, recv_ns);
    if (last_silence_ns_ < o_.restart_silence_ns || !continues) {
      RememberCandidate(seq, utime, recv_ns);
      ++restarts_refused_;
      return last_silence_ns_ < o_.restart_silence_ns
                 ? "stream restart refused (the current stream is not silent)"
                 : "stream restart refused (a new stream must show two consecutive states)";
    }
    *restart = true;
    return nullptr;
  }

  // Would-be restarts seen lately, by seq in a fixed table (no allocation; a newer one takes
  // the slot: a flood can push a genuine candidate out, and the genuine stream then gets in a
  // state later).
  struct Candidate {
    std::int64_t seq = 0, utime = 0, recv_ns = 0;
    bool used = false;
  };
  static constexpr std::size_t kCandidateSlots = 4096;
  static std::size_t Slot(std::int64_t seq) {
    return static_cast<std::size_t>((static_cast<std::uint64_t>(seq) * 0x9E3779B97F4A7C15ull) >>
                                    52);  // 12 bits: kCandidateSlots
  }
  void RememberCandidate(std::int64_t seq, std::int64_t utime, std::int64_t recv_ns) {
    Candidate& c = candidates_[Slot(seq)];
    c.seq = seq;
    c.utime = utime;
    c.recv_ns = recv_ns;
    c.used = true;
  }
  bool ContinuesCandidate(std::int64_t seq, std::int64_t utime, std::int64_t recv_ns) const {
    if (seq == INT64_MIN) return false;
    const Candidate& c = candidates_[Slot(seq - 1)];
    return c.used && c.seq == seq - 1 && c.utime <= utime &&
           SaturatingSub(recv_ns, c.recv_ns) <= o_.restart_silence_ns;
  }

  StateFilterOptions o_;
  bool have_state_ = false;
  std::int64_t last_seq_ = -1, last_utime_ = 0, last_accepted_ns_ = 0, last_silence_ns_ = 0;
  long checked_ = 0, accepted_ = 0, restarts_ = 0;
  long wrong_size_ = 0, nonfinite_ = 0, outside_ = 0, stale_ = 0, future_ = 0, out_of_order_ = 0,
       restarts_refused_ = 0;
  std::array<Candidate, kCandidateSlots> candidates_{};
};

// The environment parameters accepted by a StateFilter, newest last, in a ring of fixed capacity
// (allocated once): Select(state_utime, max_age_us) is the newest entry whose utime is not after
// the state's and at most max_age_us older (max_age_us < 0: no age bound), or nullptr (theta
// unknown: the caller uses its default). Accepted entries have non-decreasing utimes (the
// filter refuses older ones), so the newest qualifying entry is found walking back.
class ThetaHistory {
 public:
  struct Entry {
    std::int64_t seq = 0, utime = 0;
    const double* theta = nullptr;  // p values, valid until the entry is overwritten
  };

  ThetaHistory(int p, int capacity)
      : p_(p),
        cap_(capacity),
        seq_(capacity),
        utime_(capacity),
        theta_(static_cast<std::size_t>(capacity) * p) {}

  void Add(std::int64_t seq, std::int64_t utime, const double* theta) {
    const int slot = static_cast<int>(count_ % cap_);
    seq_[slot] = seq;
    utime_[slot] = utime;
    for (int i = 0; i < p_; ++i) theta_[static_cast<std::size_t>(slot) * p_ + i] = theta[i];
    ++count_;
  }

  std::optional<Entry> Select(std::int64_t state_utime, std::int64_t max_age_us) const {
    const long kept = std::min<long>(count_, cap_);
    for (long back = 1; back <= kept; ++back) {
      const int slot = static_cast<int>((count_ - back) % cap_);
      if (utime_[slot] > state_utime) continue;  // newer than the state: not yet
      if (max_age_us >= 0 && SaturatingSub(state_utime, utime_[slot]) > max_age_us)
        return std::nullopt;  // the newest not after the state is too old (older ones too)
      return Entry{seq_[slot], utime_[slot], &theta_[static_cast<std::size_t>(slot) * p_]};
    }
    return std::nullopt;
  }

  long added() const { return count_; }

 private:
  int p_, cap_;
  std::vector<std::int64_t> seq_, utime_;
  std::vector<double> theta_;
  long count_ = 0;
};

// Which of the states received since the last decision gets an answer (a command) now.
template <typename Msg>
class AnswerGate {
 public:
  enum class Answer { kNone, kValid, kRefused };

  void OfferValid(Msg&& m, std::int64_t recv_ns) {
    if (valid_) ++superseded_;  // a newer valid state of the same burst is used instead
    valid_ = std::move(m);
    valid_recv_ns_ = recv_ns;
  }
  void OfferRefused(Msg&& m, std::int64_t recv_ns, const char* reason) {
    if (refused_) ++refused_unanswered_;  // superseded by a newer one before an answer
    refused_ = std::move(m);
    refused_recv_ns_ = recv_ns;
    refused_reason_ = reason;
  }
  bool pending() const { return valid_.has_value() || refused_.has_value(); }

  // The decision, once the queue is drained (now_ns, and the time of the last published
  // command): the newest valid state (a pending refused one is then counted unanswered); else
  // the newest refused one if no command went out within the last period; else none (the
  // refused one counted unanswered). Refused input thus adds at most one command per period.
  // The chosen state stays readable (valid(), refused()) until Clear().
  Answer Decide(std::int64_t now_ns, std::int64_t last_publish_ns, std::int64_t period_ns) {
    if (valid_) {
      if (refused_) ++refused_unanswered_;
      ++valid_answered_;
      return Answer::kValid;
    }
    if (!refused_) return Answer::kNone;
    if (SaturatingSub(now_ns, last_publish_ns) >= period_ns) {
      ++refused_answered_;
      return Answer::kRefused;
    }
    ++refused_unanswered_;
    return Answer::kNone;
  }
  void Clear() {
    valid_.reset();
    refused_.reset();
  }

  const Msg& valid() const { return *valid_; }
  std::int64_t valid_recv_ns() const { return valid_recv_ns_; }
  const Msg& refused() const { return *refused_; }
  std::int64_t refused_recv_ns() const { return refused_recv_ns_; }
  const char* refused_reason() const { return refused_reason_; }

  // accepted states offered = valid_answered + superseded (+ 1 while one is pending);
  // refused states offered = refused_answered + refused_unanswered (+ 1 while one is pending).
  long valid_answered() const { return valid_answered_; }
  long superseded() const { return superseded_; }
  long refused_answered() const { return refused_answered_; }
  long refused_unanswered() const { return refused_unanswered_; }

 private:
  std::optional<Msg> valid_, refused_;
  std::int64_t valid_recv_ns_ = 0, refused_recv_ns_ = 0;
  const char* refused_reason_ = nullptr;
  long valid_answered_ = 0, superseded_ = 0, refused_answered_ = 0, refused_unanswered_ = 0;
};

}  // namespace modemap_programs
