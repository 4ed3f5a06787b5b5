// modemap-sim: the PWA system (1) of a map file, simulated and exchanged over LCM.
//
// Each step k it publishes state_t (seq = k) on MODEMAP_STATE, takes the command_t answering it
// from MODEMAP_COMMAND, and steps x+ = A_i x + B_i u + c_i in the mode whose domain holds (x, u).
// --lockstep waits for the answer (deterministic); otherwise it runs in real time at the sampling
// period divided by --speed, holding the last input when the answer is late or missing. Pushes
// (state increments) come from --push STEP:dx1,... and from MODEMAP_PUSH; a push of the wrong
// size, non-finite, or whose result exceeds the push bound (kPushBoundFactor x the largest scale
// of the map's domains) is refused and counted, so the state stays finite. A parametric map
// (docs/parametric.md): the world's theta (--theta, changed by --environment STEP:theta) is the
// constant last part of the stored state; each step publishes environment_t (theta) on
// MODEMAP_ENVIRONMENT, then state_t with the physical state x alone. See docs/lcm.md.
#include <unistd.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <lcm/lcm-cpp.hpp>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "lcm_util.hpp"
#include "modemap/map_file.hpp"
#include "modemap/pwa_model.hpp"
#include "modemap_lcm/command_t.hpp"
#include "modemap_lcm/environment_t.hpp"
#include "modemap_lcm/push_t.hpp"
#include "modemap_lcm/state_t.hpp"

namespace mp = modemap_programs;

namespace {

// A pushed state must satisfy |x_i| <= kPushBoundFactor x S, S = max(1, max_j |b_j| / ||a_j||_inf
// over the rows a_j' (x, u) <= b_j of every mode's domain): far outside every domain, far below
// an overflow (the map's numbers are <= 1e12).
constexpr double kPushBoundFactor = 1e3;
// MODEMAP_PUSH messages queued between two steps; more are refused (bounded memory).
constexpr std::size_t kMaxQueuedPushes = 1024;

constexpr const char* kUsage = R"(usage: modemap-sim --map FILE [options]

Simulates the PWA system stored in a modemap map file and exchanges state and commands over LCM
(publishes MODEMAP_STATE, subscribes to MODEMAP_COMMAND and MODEMAP_PUSH).

options:
  --map FILE              map file (.modemap) whose PWA system is simulated (required)
  --x0 V,V,...            initial state (default: the origin)
  --steps N               number of steps to simulate (default 300)
  --lockstep              publish, wait for the command answering that state, step (deterministic)
  --speed F               real-time mode: run F times faster than the sampling period (default 1)
  --period-ms T           sampling period (default: the map's metadata sampling_period_s, else 10)
  --push STEP:D,D,...     add the state increment D to x before publishing state STEP (repeatable;
                          a parametric map: D of the physical state x)
  --theta V,V,...         parametric map: the world's parameters at step 0 (default: the map's
                          nominal theta); inside the map's box
  --environment STEP:V,.. parametric map: the world's parameters from step STEP on (repeatable);
                          each step publishes environment_t before state_t
  --command-timeout-ms T  lockstep: wait this long for a command before counting it missing
                          (default 1000)
  --max-missing K         stop after K consecutive missing commands (default 5; 0 = never)
  --start-timeout-ms T    wait up to T for the controller's first message before step 0
                          (default 5000; 0 = start at once)
  --stop-outside          stop when (x, u) leaves every domain (default: flag it and go on)
  --log-csv FILE          write one row per step: step, utime, x, u, mode, flags, latency
  --json                  print a one-line JSON summary on stdout at the end
  --rt-priority P         run with SCHED_FIFO priority P (1-99) and locked memory (root); 0 = off
  --lcm-url URL           LCM provider URL (default: LCM's default, or $LCM_DEFAULT_URL)
  --quiet                 only errors and the summary on stderr
  --help                  this text

exit codes: 0 all steps done, every (x, u) inside a domain, every command on time;
            1 done, but (x, u) left every domain or commands were late/missing (reported);
            2 bad command line or map file; 3 LCM failure; 4 stopped by SIGINT/SIGTERM.
)";

struct Options {
  std::string map_path;
  std::vector<double> x0;
  long steps = 300;
  bool lockstep = false;
  double speed = 1.0;
  double period_s = 0.0;
  std::multimap<long, std::vector<double>> pushes;
  std::vector<double> theta;
  std::map<long, std::vector<double>> environment;
  double command_timeout_s = 1.0;
  long max_missing = 5;
  double start_timeout_s = 5.0;
  bool stop_outside = false;
  std::string log_csv;
  bool json = false;
  std::string lcm_url;
  int rt_priority = 0;
  bool quiet = false;
};

Options ParseOptions(int argc, char** argv) {
  Options o;
  mp::Args a(argc, argv);
  while (!a.Done()) {
    const std::string name = a.Name();
    if (name == "--help" || name == "-h") {
      std::fputs(kUsage, stdout);
      std::exit(mp::kExitOk);
    } else if (name == "--map") {
      o.map_path = a.Value();
    } else if (name == "--x0") {
      o.x0 = mp::ParseVector(a.Value(), "--x0");
    } else if (name == "--steps") {
      o.steps = mp::ParseInt(a.Value(), "--steps");
      if (o.steps < 0) throw mp::UsageError("--steps must be >= 0");
    } else if (name == "--lockstep") {
      o.lockstep = true;
      a.Skip();
    } else if (name == "--speed") {
      o.speed = mp::ParseDouble(a.Value(), "--speed");
      if (!(o.speed > 0 && o.speed <= 1e6)) throw mp::UsageError("--speed must be in (0, 1e6]");
    } else if (name == "--period-ms") {
      o.period_s = mp::ParseDouble(a.Value(), "--period-ms") * 1e-3;
      if (!(o.period_s >= 1e-6 && o.period_s <= 10))
        throw mp::UsageError("--period-ms must be in [0.001, 10000] (1 us to 10 s)");
    } else if (name == "--push") {
      const std::string v = a.Value();
      auto colon = v.find(':');
      if (colon == std::string::npos)
        throw mp::UsageError("--push expects STEP:D,D,..., got '" + v + "'");
      long step = mp::ParseInt(v.substr(0, colon), "--push STEP");
      if (step < 0) throw mp::UsageError("--push STEP must be >= 0");
      o.pushes.emplace(step, mp::ParseVector(v.substr(colon + 1), "--push increment"));
    } else if (name == "--theta") {
      o.theta = mp::ParseVector(a.Value(), "--theta");
    } else if (name == "--environment") {
      const std::string v = a.Value();
      auto colon = v.find(':');
      if (colon == std::string::npos)
        throw mp::UsageError("--environment expects STEP:V,V,..., got '" + v + "'");
      long step = mp::ParseInt(v.substr(0, colon), "--environment STEP");
      if (step < 0) throw mp::UsageError("--environment STEP must be >= 0");
      o.environment[step] = mp::ParseVector(v.substr(colon + 1), "--environment theta");
    } else if (name == "--command-timeout-ms") {
      o.command_timeout_s = mp::ParseDouble(a.Value(), "--command-timeout-ms") * 1e-3;
      if (!(o.command_timeout_s > 0)) throw mp::UsageError("--command-timeout-ms must be > 0");
    } else if (name == "--max-missing") {
      o.max_missing = mp::ParseInt(a.Value(), "--max-missing");
    } else if (name == "--start-timeout-ms") {
      o.start_timeout_s = mp::ParseDouble(a.Value(), "--start-timeout-ms") * 1e-3;
    } else if (name == "--stop-outside") {
      o.stop_outside = true;
      a.Skip();
    } else if (name == "--log-csv") {
      o.log_csv = a.Value();
    } else if (name == "--json") {
      o.json = true;
      a.Skip();
    } else if (name == "--rt-priority") {
      o.rt_priority = static_cast<int>(mp::ParseInt(a.Value(), "--rt-priority"));
      if (o.rt_priority < 0 || o.rt_priority > 99)
        throw mp::UsageError("--rt-priority must be in 0..99");
    } else if (name == "--lcm-url") {
      o.lcm_url = a.Value();
    } else if (name == "--quiet") {
      o.quiet = true;
      a.Skip();
    } else {
      throw mp::UsageError("unknown option '" + name + "' (see --help)");
    }
  }
  if (o.map_path.empty()) throw mp::UsageError("--map FILE is required (see --help)");
  return o;
}

std::string VecStr(const Eigen::VectorXd& v) {
  std::string s = "(";
  char buf[32];
  for (int i = 0; i < v.size(); ++i) {
    std::snprintf(buf, sizeof buf, "%s%.6g", i ? ", " : "", v[i]);
    s += buf;
  }
  return s + ")";
}

// The mode whose domain (x, u) violates least (the active mode when the violation is <= tol).
int NearestMode(const modemap::ModeSequenceMap& map, const Eigen::VectorXd& xu, double* violation) {
  int best = 0;
  double best_v = INFINITY;
  for (int i = 0; i < map.n_modes(); ++i) {
    const auto& d = map.modes[i].domain;
    double v = (d.A * xu - d.b).maxCoeff();
    if (v < best_v) {
      best_v = v;
      best = i;
    }
  }
  *violation = best_v;
  return best;
}

class Sim {
 public:
  Sim(const Options& o, std::shared_ptr<const modemap::ModeSequenceMap> map, lcm::LCM* lc)
      : o_(o), map_(std::move(map)), model_(map_), lc_(lc) {
    n_ = map_->n;
    m_ = map_->m;
    p_ = map_->n_theta;
    nx_ = n_ - p_;
    theta_ = p_ > 0 ? Eigen::VectorXd(map_->theta_nominal) : Eigen::VectorXd();
    if (p_ > 0 && !o_.theta.empty())
      theta_ = Eigen::Map<const Eigen::VectorXd>(o_.theta.data(), p_);
    lc_->subscribe(mp::kCommandChannel, &Sim::OnCommand, this)
        ->setQueueCapacity(mp::kQueueCapacity);
    lc_->subscribe(mp::kPushChannel, &Sim::OnPush, this)->setQueueCapacity(mp::kQueueCapacity);
    u_hold_ = Eigen::VectorXd::Zero(m_);
    double scale = 1.0;
    for (const auto& md : map_->modes)
      for (int j = 0; j < md.domain.A.rows(); ++j) {
        const double a = md.domain.A.row(j).cwiseAbs().maxCoeff();
        if (a > 0) scale = std::max(scale, std::abs(md.domain.b[j]) / a);
      }
    push_bound_ = kPushBoundFactor * scale;
  }

  int Run(Eigen::VectorXd x) {
    std::ofstream csv;
    if (!OpenLog(&csv)) return mp::kExitUsage;
    period_ = o_.period_s / o_.speed;
    if (!o_.quiet)
      std::fprintf(stderr,
                   "modemap-sim: %s, n = %d, m = %d, %d modes, %ld steps, %s (period %.3f ms%s)\n",
                   o_.map_path.c_str(), n_, m_, map_->n_modes(), o_.steps,
                   o_.lockstep ? "lockstep" : "real time", o_.period_s * 1e3,
                   o_.lockstep ? "" : (", speed " + std::to_string(o_.speed)).c_str());
    WaitForController();

    t0_ = mp::SteadyNs();
    int exit_code = mp::kExitOk;
    long k = 0;
    for (;; ++k) {
      if (mp::StopRequested()) {
        std::fprintf(stderr, "modemap-sim: stopped by signal at step %ld of %ld\n", k, o_.steps);
        exit_code = mp::kExitInterrupted;
        break;
      }
      const bool pushed = ApplyPushes(k, &x);
      if (p_ > 0) {
        ApplyEnvironment(k, &x);
        PublishEnvironment();
      }
      std::int64_t published_ns = 0;
      const modemap_lcm::state_t st = PublishState(k, x, pushed, &published_ns);
      if (k >= o_.steps) {
        // Final state: publish it (the log then holds it) and give the controller a moment to
        // answer so that recorded runs end with a command; the answer is not applied.
        WaitForAnswer(published_ns +
                      static_cast<std::int64_t>(std::min(o_.command_timeout_s, 0.2) * 1e9));
        break;
      }
      Eigen::VectorXd u;
      double latency_us = NAN;
      int source = -1;
      const Flow got = Command(k, published_ns, &u, &latency_us, &source, &exit_code);
      if (got == Flow::kSkip) continue;  // (a stop: reported at the top of the loop)
      if (got == Flow::kStop) {
        if (exit_code == mp::kExitFlagged)  // (the log holds the step that stopped it)
          Write(csv, k, st.utime, x, u, mode_, outside_, pushed, false, source, latency_us);
        break;
      }
      if (StepPlant(k, csv, st.utime, pushed, source, latency_us, u, &x, &exit_code) ==
          Flow::kStopAfter) {
        ++k;
        break;
      }
      if (!o_.lockstep) Pace(k);
    }
    long done = std::min(k, o_.steps);
    if (exit_code == mp::kExitOk && (outside_steps_ > 0 || missing_ > 0 || late_ > 0))
      exit_code = mp::kExitFlagged;
    Summary(done, x, exit_code);
    return exit_code;
  }

 private:
  // What the loop does after a phase.
  enum class Flow { kNext, kSkip, kStop, kStopAfter };

  bool OpenLog(std::ofstream* csv) {
    if (o_.log_csv.empty()) return true;
    csv->open(o_.log_csv);
    if (!*csv) {
      std::fprintf(stderr, "modemap-sim: cannot write %s\n", o_.log_csv.c_str());
      return false;
    }
    *csv << "step,utime";
    for (int i = 0; i < nx_; ++i) *csv << ",x" << i;
    for (int i = 0; i < p_; ++i) *csv << ",theta" << i;
    for (int i = 0; i < m_; ++i) *csv << ",u" << i;
    *csv << ",mode,outside,pushed,command,source,latency_us\n";
    return true;
  }

  // Pushes scheduled for step k, and those received since the last step.
  bool ApplyPushes(long k, Eigen::VectorXd* x) {
    bool pushed = false;
    auto range = o_.pushes.equal_range(k);
    for (auto it = range.first; it != range.second; ++it)
      pushed |= ApplyPush(x, it->second, "scheduled");
    for (const auto& dx : received_pushes_) pushed |= ApplyPush(x, dx, "MODEMAP_PUSH");
    received_pushes_.clear();
    return pushed;
  }

  // The world's theta from step k on (--environment), written into the stored state (x, theta).
  void ApplyEnvironment(long k, Eigen::VectorXd* x) {
    auto it = o_.environment.find(k);
    if (it != o_.environment.end()) {
      theta_ = Eigen::Map<const Eigen::VectorXd>(it->second.data(), p_);
      ++environment_changes_;
      if (!o_.quiet)
        std::fprintf(stderr, "modemap-sim: step %ld: theta = %s\n", k, VecStr(theta_).c_str());
    }
    x->tail(p_) = theta_;
  }

  void PublishEnvironment() {
    modemap_lcm::environment_t env;
    env.utime = mp::WallUs();
    env.seq = environment_seq_++;
    env.p = p_;
    env.theta.assign(theta_.data(), theta_.data() + p_);
    lc_->publish(mp::kEnvironmentChannel, &env);
  }

  modemap_lcm::state_t PublishState(long k, const Eigen::VectorXd& x, bool pushed,
                                    std::int64_t* published_ns) {
    modemap_lcm::state_t st;
    st.utime = mp::WallUs();
    st.seq = k;
    st.step = k;
    st.n = nx_;  // a parametric map: the physical state only (theta is in environment_t)
    st.x.assign(x.data(), x.data() + nx_);
    st.mode = mode_;
    st.outside = outside_;
    st.pushed = pushed;
    awaiting_seq_ = k;
    answer_.reset();
    *published_ns = mp::SteadyNs();
    lc_->publish(mp::kStateChannel, &st);
    return st;
  }

  // The command answering state k (or the held input when none came in time).
  Flow Command(long k, std::int64_t published_ns, Eigen::VectorXd* u, double* latency_us,
               int* source, int* exit_code) {
    const std::int64_t deadline =
        o_.lockstep ? published_ns + static_cast<std::int64_t>(o_.command_timeout_s * 1e9)
                    : t0_ + static_cast<std::int64_t>((k + 1) * period_ * 1e9);
    if (WaitForAnswer(deadline) < 0) {
      std::fprintf(stderr, "modemap-sim: LCM failed while waiting for commands\n");
      *exit_code = mp::kExitLcm;
      return Flow::kStop;
    }
    if (mp::StopRequested()) return Flow::kSkip;
    *u = u_hold_;
    if (answer_) {
      *u = Eigen::Map<const Eigen::VectorXd>(answer_->u.data(), m_);
      *latency_us = (answer_ns_ - published_ns) * 1e-3;
      latencies_.Add(*latency_us);
      *source = answer_->source;
      consecutive_missing_ = 0;
    } else {
      ++missing_;
      ++consecutive_missing_;
      if (!o_.quiet || consecutive_missing_ == 1)
        std::fprintf(stderr, "modemap-sim: step %ld: no command for state %ld %s; holding u = %s\n",
                     k, k, o_.lockstep ? "within the timeout" : "before the next period",
                     VecStr(*u).c_str());
      if (o_.max_missing > 0 && consecutive_missing_ >= o_.max_missing) {
        std::fprintf(stderr,
                     "modemap-sim: %ld consecutive commands missing: is modemap-controller "
                     "running on the same LCM URL? stopping\n",
                     consecutive_missing_);
        *exit_code = mp::kExitFlagged;
        return Flow::kStop;
      }
    }
    u_hold_ = *u;
    return Flow::kNext;
  }

  // Step (1) in the mode whose domain holds (x, u), logging the step.
  Flow StepPlant(long k, std::ofstream& csv, std::int64_t utime, bool pushed, int source,
                 double latency_us, const Eigen::VectorXd& u, Eigen::VectorXd* x, int* exit_code) {
    Eigen::VectorXd xu(n_ + m_);
    xu << *x, u;
    double violation = 0;
    int i =
        model_.ActiveMode(*x, u);  // the first mode whose domain holds (x, u), as PwaSystem.step
    outside_ = i < 0;
    if (outside_) i = NearestMode(*map_, xu, &violation);
    Write(csv, k, utime, *x, u, i, outside_, pushed, answer_.has_value(), source, latency_us);
    if (outside_) {
      ++outside_steps_;
      if (!was_outside_ || !o_.quiet)
        std::fprintf(stderr,
                     "modemap-sim: step %ld: (x, u) = (%s, %s) is outside every domain "
                     "(nearest: mode %d '%s', violated by %.3g)%s\n",
                     k, VecStr(*x).c_str(), VecStr(u).c_str(), i + 1, map_->modes[i].name.c_str(),
                     violation, o_.stop_outside ? "; stopping" : "; stepping its dynamics anyway");
      if (o_.stop_outside) return Flow::kStopAfter;
    }
    was_outside_ = outside_;
    if (mode_ >= 0 && i != mode_) ++mode_switches_;
    mode_ = i;
    *x = model_.StepMode(i, *x, u);
    if (!x->allFinite()) {
      std::fprintf(stderr, "modemap-sim: step %ld: the state became non-finite; stopping\n", k);
      *exit_code = mp::kExitFlagged;
      return Flow::kStopAfter;
    }
    return Flow::kNext;
  }

  // Real time: state k+1 is due at t0 + (k + 1) period; a late simulator skips ahead rather
  // than publishing a burst.
  void Pace(long k) {
    std::int64_t due = t0_ + static_cast<std::int64_t>((k + 1) * period_ * 1e9);
    std::int64_t now = mp::SteadyNs();
    if (now > due + static_cast<std::int64_t>(period_ * 1e9)) {
      ++sim_overruns_;
      t0_ += now - due;  // shift the schedule: the missed periods are not stepped in a burst
    } else {
      mp::SleepUntilNs(due);
    }
  }

  void WaitForController() {
    // The controller publishes a status (safe default) every period before it has a state; wait
    // for any message on its channels so that step 0 is not lost to start-up order.
    if (o_.start_timeout_s <= 0) return;
    heard_controller_ = false;
    std::int64_t until = mp::SteadyNs() + static_cast<std::int64_t>(o_.start_timeout_s * 1e9);
    while (!heard_controller_ && !mp::StopRequested() && mp::SteadyNs() < until)
      mp::HandleFor(*lc_, until - mp::SteadyNs());
    if (!heard_controller_ && !o_.quiet)
      std::fprintf(stderr, "modemap-sim: no controller heard within %.1f s; starting anyway\n",
                   o_.start_timeout_s);
  }

  // Handles LCM until the answer to awaiting_seq_ is in or CLOCK_MONOTONIC passes deadline_ns.
  int WaitForAnswer(std::int64_t deadline_ns) {
    while (!answer_ && !mp::StopRequested()) {
      std::int64_t left = deadline_ns - mp::SteadyNs();
      if (left <= 0) break;
      if (mp::HandleFor(*lc_, left) < 0) return -1;
    }
    return 0;
  }

  // Refuses (counts, reports the first 20) a push: false.
  bool RefusePush(const char* from, const std::string& why) {
    if (pushes_refused_ < 20 || !o_.quiet)
      std::fprintf(stderr, "modemap-sim: %s push refused: %s\n", from, why.c_str());
    ++pushes_refused_;
    return false;
  }

  bool ApplyPush(Eigen::VectorXd* x, const std::vector<double>& dx, const char* from) {
    if (static_cast<int>(dx.size()) != nx_)
      return RefusePush(from, std::to_string(dx.size()) + " entries, the state dimension is " +
                                  std::to_string(nx_));
    const Eigen::Map<const Eigen::VectorXd> d(dx.data(), nx_);
    if (!d.allFinite()) return RefusePush(from, "non-finite increment " + VecStr(d));
    Eigen::VectorXd pushed = *x;
    pushed.head(nx_) += d;
    if (!pushed.allFinite() || pushed.cwiseAbs().maxCoeff() > push_bound_) {
      char buf[64];
      std::snprintf(buf, sizeof buf, "%.3g", push_bound_);
      return RefusePush(from, "the pushed state " + VecStr(pushed) +
                                  " exceeds the bound |x_i| <= " + buf +
                                  " (1000 x the scale of the map's domains)");
    }
    *x = pushed;
    ++pushes_;
    if (!o_.quiet)
      std::fprintf(stderr, "modemap-sim: %s push %s applied, x = %s\n", from,
                   VecStr(Eigen::Map<const Eigen::VectorXd>(dx.data(), nx_)).c_str(),
                   VecStr(*x).c_str());
    return true;
  }

  void OnCommand(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    heard_controller_ = true;
    modemap_lcm::command_t cmd;
    auto err = mp::DecodeStrict(rbuf->data, rbuf->data_size, command_layout_, &cmd);
    if (err != mp::DecodeError::kOk || cmd.m != m_ || static_cast<int>(cmd.u.size()) != m_ ||
        !Eigen::Map<const Eigen::VectorXd>(cmd.u.data(), cmd.u.size()).allFinite()) {
      ++bad_messages_;
      if (mp::IsUnknownVersion(err)) {  // docs/versioning.md: named by channel and fingerprint
        ++unknown_versions_;
        if (!o_.quiet)
          mp::ReportUnknownVersion("modemap-sim", mp::kCommandChannel, "command_t", rbuf->data,
                                   static_cast<int>(rbuf->data_size), unknown_versions_, false);
      } else if (!o_.quiet)
        std::fprintf(stderr, "modemap-sim: dropped a bad MODEMAP_COMMAND message (%s)\n",
                     err != mp::DecodeError::kOk ? mp::DecodeErrorMessage(err)
                                                 : "wrong size or non-finite u");
      return;
    }
    if (cmd.state_seq < 0) return;  // safe default before the first state
    if (cmd.state_seq == awaiting_seq_ && !answer_) {
      answer_ = cmd;
      answer_ns_ = mp::SteadyNs();
    } else if (cmd.state_seq < awaiting_seq_) {
      ++late_;  // answers a state already stepped past
    }
  }

  void OnPush(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    modemap_lcm::push_t p;
    auto err = mp::DecodeStrict(rbuf->data, rbuf->data_size, push_layout_, &p);
    if (err != mp::DecodeError::kOk) {
      ++bad_messages_;
      if (mp::IsUnknownVersion(err)) {
        ++unknown_versions_;
        mp::ReportUnknownVersion("modemap-sim", mp::kPushChannel, "push_t", rbuf->data,
                                 static_cast<int>(rbuf->data_size), unknown_versions_, false);
      } else {
        std::fprintf(stderr, "modemap-sim: dropped a bad MODEMAP_PUSH message (%s)\n",
                     mp::DecodeErrorMessage(err));
      }
      return;
    }
    // size, finiteness and the bound: checked when applied (ApplyPush), refused and counted there
    if (received_pushes_.size() >= kMaxQueuedPushes) {
      RefusePush("MODEMAP_PUSH", "more than 1024 pushes queued before one step");
      return;
    }
    received_pushes_.push_back(std::move(p.dx));
  }

  void Write(std::ofstream& csv, long k, std::int64_t utime, const Eigen::VectorXd& x,
             const Eigen::VectorXd& u, int mode, bool outside, bool pushed, bool answered,
             int source, double latency_us) {
    if (!csv.is_open()) return;
    csv << k << ',' << utime;
    char buf[40];
    for (int i = 0; i < x.size(); ++i) {
      std::snprintf(buf, sizeof buf, ",%.17g", x[i]);
      csv << buf;
    }
    for (int i = 0; i < u.size(); ++i) {
      std::snprintf(buf, sizeof buf, ",%.17g", u[i]);
      csv << buf;
    }
    csv << ',' << mode << ',' << int(outside) << ',' << int(pushed) << ','
        << (answered ? "received" : "missing") << ',' << source << ',';
    if (std::isfinite(latency_us)) csv << latency_us;
    csv << '\n';
  }

  void Summary(long steps, const Eigen::VectorXd& stored, int exit_code) {
    const Eigen::VectorXd x = stored.head(nx_);  // the physical state (theta apart)
    const bool any = latencies_.count() > 0;
    double p50 = any ? latencies_.Percentile(0.5) : NAN,
           p99 = any ? latencies_.Percentile(0.99) : NAN;
    double mx = any ? latencies_.Max() : NAN;
    std::fprintf(
        stderr,
        "modemap-sim: %ld steps, final state %s (norm %.3g), %ld mode switches, %ld pushes, "
        "%ld pushes refused, %ld steps outside every domain, %ld commands missing, %ld late, %ld "
        "bad messages (%ld of no known message version); state->command latency p50 %.1f us, p99 "
        "%.1f us, max %.1f us\n",
        steps, VecStr(x).c_str(), x.norm(), mode_switches_, pushes_, pushes_refused_,
        outside_steps_, missing_, late_, bad_messages_, unknown_versions_, p50, p99, mx);
    if (o_.json) {
      auto num = [](double v) {
        return std::isfinite(v) ? std::to_string(v) : std::string("null");
      };
      std::string xs, ts;
      for (int i = 0; i < x.size(); ++i) xs += (i ? "," : "") + num(x[i]);
      for (int i = 0; i < p_; ++i) ts += (i ? "," : "") + num(theta_[i]);
      std::printf(
          "{\"success\": %s, \"exit_code\": %d, \"steps\": %ld, \"final_state\": [%s], "
          "\"final_state_norm\": %s, \"mode_switches\": %ld, \"pushes\": %ld, \"pushes_refused\": "
          "%ld, "
          "\"outside_steps\": %ld, \"commands_missing\": %ld, \"commands_late\": %ld, "
          "\"bad_messages\": %ld, \"unknown_versions\": %ld, \"sim_overruns\": %ld, "
          "\"e2e_latency_p50_us\": %s, "
          "\"e2e_latency_p99_us\": %s, \"e2e_latency_max_us\": %s, \"lockstep\": %s, "
          "\"period_s\": %s, \"speed\": %s, \"final_theta\": [%s], \"environment_changes\": "
          "%ld}\n",
          exit_code == 0 ? "true" : "false", exit_code, steps, xs.c_str(), num(x.norm()).c_str(),
          mode_switches_, pushes_, pushes_refused_, outside_steps_, missing_, late_, bad_messages_,
          unknown_versions_, sim_overruns_, num(p50).c_str(), num(p99).c_str(), num(mx).c_str(),
          o_.lockstep ? "true" : "false", num(o_.period_s).c_str(), num(o_.speed).c_str(),
          ts.c_str(), environment_changes_);
      std::fflush(stdout);
    }
  }

  const Options& o_;
  std::shared_ptr<const modemap::ModeSequenceMap> map_;
  modemap::PwaModel model_;
  lcm::LCM* lc_;
  int n_ = 0, m_ = 0, p_ = 0, nx_ = 0;  // stored state n = nx_ + p_ (p_ = the map's n_theta)
  Eigen::VectorXd u_hold_;
  Eigen::VectorXd theta_;  // the world's parameters now (parametric map)
  std::int64_t environment_seq_ = 0;
  long environment_changes_ = 0;
  std::int64_t awaiting_seq_ = -1;
  std::optional<modemap_lcm::command_t> answer_;
  std::int64_t answer_ns_ = 0;
  std::vector<std::vector<double>> received_pushes_;
  // Percentiles over the last 2^16 answered steps (bounded memory however long the run), the
  // maximum over all of them.
  mp::LatencyWindow latencies_{1 << 16};
  bool heard_controller_ = false, was_outside_ = false;
  // The loop's state (Run): the mode of the last step, whether (x, u) was outside every domain,
  // commands missing in a row, the real-time schedule's origin and period.
  int mode_ = -1;
  bool outside_ = false;
  long consecutive_missing_ = 0;
  std::int64_t t0_ = 0;
  double period_ = 0.0;
  long missing_ = 0, late_ = 0, outside_steps_ = 0, mode_switches_ = 0, pushes_ = 0,
       pushes_refused_ = 0;
  double push_bound_ = 0.0;  // |x_i| after a push (kPushBoundFactor x the domains' scale)
  long bad_messages_ = 0, sim_overruns_ = 0;
  long unknown_versions_ = 0;  // of bad_messages_: a fingerprint of no known message version
  const mp::ArrayLayout command_layout_ =
      mp::DeriveArrayLayout<modemap_lcm::command_t>([](modemap_lcm::command_t& m, int k) {
        m.m = k;
        m.u.resize(k);
      });
  const mp::ArrayLayout push_layout_ =
      mp::DeriveArrayLayout<modemap_lcm::push_t>([](modemap_lcm::push_t& m, int k) {
        m.n = k;
        m.dx.resize(k);
      });
};

}  // namespace

int main(int argc, char** argv) {
  Options o;
  try {
    o = ParseOptions(argc, argv);
  } catch (const mp::UsageError& e) {
    std::fprintf(stderr, "modemap-sim: error: %s\n", e.what());
    return mp::kExitUsage;
  }
  mp::EnableRealtime(o.rt_priority, "modemap-sim");
  std::shared_ptr<const modemap::ModeSequenceMap> map;
  try {
    map = std::make_shared<const modemap::ModeSequenceMap>(modemap::LoadMap(o.map_path));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "modemap-sim: error: %s\n", e.what());
    return mp::kExitUsage;
  }
  if (o.period_s <= 0) o.period_s = map->sampling_period_s;  // validated by the loader
  if (o.period_s <= 0) o.period_s = 0.01;
  const int nx = map->n - map->n_theta;
  Eigen::VectorXd x0 = Eigen::VectorXd::Zero(map->n);
  if (!o.x0.empty()) {
    if (static_cast<int>(o.x0.size()) != nx) {
      std::fprintf(
          stderr, "modemap-sim: error: --x0 has %zu entries, the map's state dimension is %d%s\n",
          o.x0.size(), nx, map->n_theta > 0 ? " (the physical state; theta is --theta)" : "");
      return mp::kExitUsage;
    }
    x0.head(nx) = Eigen::Map<const Eigen::VectorXd>(o.x0.data(), nx);
  }
  try {
    auto check_theta = [&](const std::vector<double>& t, const std::string& what) {
      if (map->n_theta == 0)
        throw mp::UsageError(what + ": the map is fixed (it has no parameters)");
      if (static_cast<int>(t.size()) != map->n_theta)
        throw mp::UsageError(what + " has " + std::to_string(t.size()) + " entries, the map has " +
                             std::to_string(map->n_theta) + " parameters");
      for (int i = 0; i < map->n_theta; ++i)
        if (!(t[i] >= map->theta_lower[i] && t[i] <= map->theta_upper[i]))
          throw mp::UsageError(what + ": theta" + std::to_string(i + 1) + " (" +
                               map->parameter_names[i] + ") = " + mp::Shown(t[i]) +
                               " is outside [" + mp::Shown(map->theta_lower[i]) + ", " +
                               mp::Shown(map->theta_upper[i]) + "]");
    };
    if (!o.theta.empty()) check_theta(o.theta, "--theta");
    for (const auto& [step, t] : o.environment)
      check_theta(t, "--environment " + std::to_string(step));
  } catch (const mp::UsageError& e) {
    std::fprintf(stderr, "modemap-sim: error: %s\n", e.what());
    return mp::kExitUsage;
  }
  for (const auto& [step, dx] : o.pushes) {
    if (static_cast<int>(dx.size()) != nx) {
      std::fprintf(stderr,
                   "modemap-sim: error: --push %ld has %zu entries, the state dimension is %d\n",
                   step, dx.size(), nx);
      return mp::kExitUsage;
    }
  }
  mp::InstallStopHandlers();
  lcm::LCM lc(o.lcm_url);
  if (!lc.good()) {
    std::fprintf(stderr,
                 "modemap-sim: error: LCM initialisation failed for URL '%s'. For udpm on a "
                 "machine without a network, loopback needs a multicast route (see docs/lcm.md)\n",
                 o.lcm_url.c_str());
    return mp::kExitLcm;
  }
  Sim sim(o, map, &lc);
  return sim.Run(x0);
}
