// Shared pieces of modemap-sim and modemap-controller: strict LCM decoding (reliability.md item
// 8), clocks, signal handling, command-line parsing and latency statistics. Header-only: the two
// programs are its only users.
#pragma once

#include <poll.h>
#include <sched.h>
#include <sys/mman.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <lcm/lcm-cpp.hpp>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/latency_window.hpp"
#include "state_filter.hpp"

namespace modemap_programs {

// Channels (docs/architecture.md, "Interfaces users rely on").
constexpr const char* kStateChannel = "MODEMAP_STATE";
constexpr const char* kCommandChannel = "MODEMAP_COMMAND";
constexpr const char* kStatusChannel = "MODEMAP_STATUS";
constexpr const char* kPushChannel = "MODEMAP_PUSH";
// Parametric maps (docs/parametric.md): theta from whoever knows the world, and what the
// controller's step used.
constexpr const char* kEnvironmentChannel = "MODEMAP_ENVIRONMENT";
constexpr const char* kEnvironmentStatusChannel = "MODEMAP_ENVIRONMENT_STATUS";

// Exit codes shared by both programs (docs/lcm.md).
constexpr int kExitOk = 0;           // run succeeded (or stopped by SIGINT/SIGTERM, controller)
constexpr int kExitFlagged = 1;      // sim: ran, but left the domains / missed commands
constexpr int kExitUsage = 2;        // bad command line or map file
constexpr int kExitLcm = 3;          // LCM could not be initialised or failed
constexpr int kExitInterrupted = 4;  // sim: stopped by a signal before --steps were done

// Largest array length accepted in a message: far above any robot's state, far below anything
// whose allocation could hurt.
constexpr int kMaxArrayLength = 4096;
// Messages queued per subscription before LCM drops (its default is 30): every message of a burst
// is seen and counted (bad, refused, or superseded), within a bounded memory.
constexpr int kQueueCapacity = 1024;

// ---------------------------------------------------------------------------------------------
// Clocks.
inline std::int64_t WallUs() {
  timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000 + ts.tv_nsec / 1000;
}
inline std::int64_t SteadyNs() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}
// Sleeps until the absolute CLOCK_MONOTONIC time t_ns (returns early on a signal).
inline void SleepUntilNs(std::int64_t t_ns) {
  timespec ts;
  ts.tv_sec = t_ns / 1000000000;
  ts.tv_nsec = t_ns % 1000000000;
  clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
}

// ---------------------------------------------------------------------------------------------
// SIGINT / SIGTERM: set a flag that the loops poll (at least every 100 ms).
inline volatile std::sig_atomic_t g_stop_signal = 0;
inline void OnStopSignal(int sig) { g_stop_signal = sig; }
inline void InstallStopHandlers() {
  struct sigaction sa;
  std::memset(&sa, 0, sizeof(sa));
  sa.sa_handler = OnStopSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}
inline bool StopRequested() { return g_stop_signal != 0; }

// Waits up to timeout_ns for LCM input and dispatches every message already queued (so that a
// burst is drained at once: the caller acts on the newest state only), at most kQueueCapacity
// per call (a flood arriving as fast as it is handled must not keep the caller from answering
// the valid state among it). Returns the number of messages handled, or -1 on an LCM error.
inline int HandleFor(lcm::LCM& lc, std::int64_t timeout_ns) {
  pollfd pfd{lc.getFileno(), POLLIN, 0};
  int timeout_ms =
      static_cast<int>(std::clamp<std::int64_t>((timeout_ns + 999999) / 1000000, 0, 100));
  int r = poll(&pfd, 1, timeout_ms);
  if (r < 0) return errno == EINTR ? 0 : -1;
  int handled = 0;
  while (r > 0 && (pfd.revents & POLLIN) && handled < kQueueCapacity) {
    if (lc.handle() != 0) return -1;
    ++handled;
    pfd.revents = 0;
    r = poll(&pfd, 1, 0);
  }
  return handled;
}

// ---------------------------------------------------------------------------------------------
// --rt-priority: SCHED_FIFO for this thread and the threads it creates afterwards (LCM's receive
// thread, the controller's workers), and memory locked, as real-time controllers run. Needs root
// or CAP_SYS_NICE; on failure a warning, and the run goes on at normal priority. The kernel's RT
// throttling (sched_rt_runtime_us) still leaves the rest of the machine its share.
inline void EnableRealtime(int priority, const char* prog) {
  if (priority <= 0) return;
  sched_param sp{};
  sp.sched_priority = priority;
  if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
    std::fprintf(stderr,
                 "%s: warning: SCHED_FIFO priority %d refused (%s); running at normal priority\n",
                 prog, priority, std::strerror(errno));
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
    std::fprintf(stderr, "%s: warning: mlockall failed (%s)\n", prog, std::strerror(errno));
}

// ---------------------------------------------------------------------------------------------
// Strict decoding. LCM's generated decode() returns < 0 on a wrong fingerprint or too few bytes,
// but it resizes arrays to whatever length field it reads (a negative or huge length throws or
// allocates gigabytes) and it ignores trailing bytes. So: check the array length fields first,
// decode into a fresh object, then require the whole buffer to be consumed and the arrays to have
// their declared sizes.
enum class DecodeError { kOk = 0, kTooShort, kFingerprint, kBadLength, kTruncated, kTrailingBytes };
inline const char* DecodeErrorMessage(DecodeError e) {
  switch (e) {
    case DecodeError::kOk:
      return "ok";
    case DecodeError::kTooShort:
      return "shorter than the fingerprint";
    case DecodeError::kFingerprint:
      return "wrong fingerprint (not this message type)";
    case DecodeError::kBadLength:
      return "negative or oversized array length";
    case DecodeError::kTruncated:
      return "truncated";
    case DecodeError::kTrailingBytes:
      return "trailing bytes";
  }
  return "?";
}

inline std::int32_t ReadBigEndianI32(const std::uint8_t* p) {
  return static_cast<std::int32_t>((std::uint32_t(p[0]) << 24) | (std::uint32_t(p[1]) << 16) |
                                   (std::uint32_t(p[2]) << 8) | std::uint32_t(p[3]));
}

// The LCM fingerprint of an encoded message: its first 8 bytes, big-endian (0 if shorter).
inline std::uint64_t Fingerprint(const void* data, int size) {
  const auto* bytes = static_cast<const std::uint8_t*>(data);
  std::uint64_t hash = 0;
  for (int i = 0; i < 8 && i < size; ++i) hash = (hash << 8) | bytes[i];
  return size >= 8 ? hash : 0;
}

// docs/versioning.md: a message on a modemap channel whose fingerprint is no known version of the
// channel's type (a released type is never changed in place; a new version is a new type, which
// the programs list here when they learn it). Every type is at version 1 today, so the known
// versions are the generated types themselves. The words are the Python log reader's
// (modemap.lcm_loop.unknown_message_report). Counted by the caller; printed for the first
// `quiet_after` ones (all with `verbose`), never fatal.
inline void ReportUnknownVersion(const char* prog, const char* channel, const char* type,
                                 const void* data, int size, long count, bool verbose,
                                 long quiet_after = 20) {
  if (!verbose && count > quiet_after) return;
  if (size < 8)
    std::fprintf(stderr,
                 "%s: message on %s is not a modemap %s of any known version (%d bytes, shorter "
                 "than a fingerprint)\n",
                 prog, channel, type, size);
  else
    std::fprintf(stderr,
                 "%s: message on %s is not a modemap %s of any known version (fingerprint "
                 "0x%016llx)\n",
                 prog, channel, type, static_cast<unsigned long long>(Fingerprint(data, size)));
  if (!verbose && count == quiet_after)
    std::fprintf(stderr, "%s: (further unknown messages on %s are counted, not printed)\n", prog,
                 channel);
}
inline bool IsUnknownVersion(DecodeError e) {
  return e == DecodeError::kFingerprint || e == DecodeError::kTooShort;
}

// `length_offset`: byte offset (fingerprint included) of the message's array length field, which
// precedes its only array, of `elem_size`-byte elements.
template <typename Msg>
DecodeError DecodeStrict(const void* data, int size, int length_offset, int elem_size, Msg* out) {
  const auto* bytes = static_cast<const std::uint8_t*>(data);
  if (size < 8) return DecodeError::kTooShort;
  std::int64_t hash = 0;
  for (int i = 0; i < 8; ++i) hash = (hash << 8) | bytes[i];
  if (hash != Msg::getHash()) return DecodeError::kFingerprint;
  if (size < length_offset + 4) return DecodeError::kTruncated;
  std::int32_t len = ReadBigEndianI32(bytes + length_offset);
  if (len < 0 || len > kMaxArrayLength) return DecodeError::kBadLength;
  if (static_cast<std::int64_t>(len) * elem_size > size - length_offset - 4)
    return DecodeError::kTruncated;
  *out = Msg();
  int used = out->decode(data, 0, size);
  if (used < 0) return DecodeError::kTruncated;
  if (used != size) return DecodeError::kTrailingBytes;
  return DecodeError::kOk;
}

// Layout of a message type's only array, derived from the generated code (not hand-written, so a
// changed .lcm file cannot silently break decoding): `resize(msg, k)` sets the length field to k
// and the array to k elements. Encoding k = 0 and k = 1 differ first in the low byte of the
// big-endian int32 length field, and in size by one element.
struct ArrayLayout {
  int length_offset = -1;  // byte offset of the length field, fingerprint included
  int elem_size = 0;       // bytes per array element
};
template <typename Msg, typename Resize>
ArrayLayout DeriveArrayLayout(Resize resize) {
  Msg a = Msg(), b = Msg();  // value-initialised: every other field zero in both
  resize(a, 0);
  resize(b, 1);
  std::vector<std::uint8_t> ea(a.getEncodedSize()), eb(b.getEncodedSize());
  a.encode(ea.data(), 0, static_cast<int>(ea.size()));
  b.encode(eb.data(), 0, static_cast<int>(eb.size()));
  ArrayLayout l;
  l.elem_size = static_cast<int>(eb.size()) - static_cast<int>(ea.size());
  for (std::size_t i = 0; i < ea.size() && i < eb.size(); ++i)
    if (ea[i] != eb[i]) {
      l.length_offset = static_cast<int>(i) - 3;
      break;
    }
  return l;
}
template <typename Msg>
DecodeError DecodeStrict(const void* data, int size, const ArrayLayout& l, Msg* out) {
  return DecodeStrict(data, size, l.length_offset, l.elem_size, out);
}

// ---------------------------------------------------------------------------------------------
// Overflow-safe time arithmetic: a - b saturated to the int64 range (utime is sender-controlled).
inline std::int64_t SatSub(std::int64_t a, std::int64_t b) { return SaturatingSub(a, b); }

// ---------------------------------------------------------------------------------------------
// Latency statistics over a fixed window: the library's (one implementation).
using LatencyWindow = modemap::LatencyWindow;

// ---------------------------------------------------------------------------------------------
// Command line.
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

inline std::vector<double> ParseVector(const std::string& text, const std::string& what) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (item.empty()) continue;
    char* end = nullptr;
    double d = std::strtod(item.c_str(), &end);
    if (end == item.c_str() || *end != '\0' || !std::isfinite(d))
      throw UsageError(what + ": '" + item + "' is not a finite number");
    v.push_back(d);
  }
  if (v.empty()) throw UsageError(what + ": expected comma-separated numbers, got '" + text + "'");
  return v;
}

inline double ParseDouble(const std::string& text, const std::string& what) {
  char* end = nullptr;
  double d = std::strtod(text.c_str(), &end);
  if (text.empty() || *end != '\0' || !std::isfinite(d))
    throw UsageError(what + ": '" + text + "' is not a finite number");
  return d;
}

// A number as a usage error shows it (%g: "5", "1.01", "-0.1").
inline std::string Shown(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

inline long ParseInt(const std::string& text, const std::string& what) {
  char* end = nullptr;
  long v = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0') throw UsageError(what + ": '" + text + "' is not an integer");
  return v;
}

// Minimal argument reader: --name VALUE or --name=VALUE, and flags.
class Args {
 public:
  Args(int argc, char** argv) : args_(argv + 1, argv + argc) {}
  bool Done() const { return pos_ >= args_.size(); }
  // The current token's option name ("--steps" of "--steps=5").
  std::string Name() const {
    const std::string& a = args_[pos_];
    auto eq = a.find('=');
    return a.rfind("--", 0) == 0 && eq != std::string::npos ? a.substr(0, eq) : a;
  }
  void Skip() { ++pos_; }
  std::string Value() {
    const std::string a = args_[pos_++];
    auto eq = a.find('=');
    if (a.rfind("--", 0) == 0 && eq != std::string::npos) return a.substr(eq + 1);
    if (pos_ >= args_.size()) throw UsageError(a + " needs a value");
    return args_[pos_++];
  }

 private:
  std::vector<std::string> args_;
  std::size_t pos_ = 0;
};

}  // namespace modemap_programs
