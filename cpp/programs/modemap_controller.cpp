// modemap-controller: Algorithm 1 (modemap::Controller) between MODEMAP_STATE and
// MODEMAP_COMMAND / MODEMAP_STATUS.
//
// Every valid state is answered at once with one command and one status message. The rules of
// docs/reliability.md items 1-3, 5 and 12-16:
//  - before the first valid state only the safe default is sent, once per period, and the status
//    says so (have_state = false); these "no state yet" defaults are counted apart (the stopping
//    summary, the status reason), not as fallbacks;
//  - a state that does not decode is counted (bad_messages) and dropped; a state that is stale
//    (utime older than --max-state-age-ms), out of order (seq or utime not increasing), of the
//    wrong size or non-finite is refused, counted, and answered in the same step by the core's
//    Controller::Fallback (the previous plan while it lasts, else the safe default) -- unless a
//    valid state came in the same burst, whose answer then supersedes it, or a command already went
//    out within the last period (then it is counted, not answered: refused input never multiplies
//    output);
//  - a state that would restart the stream (seq dropping or jumping more than --max-seq-jump)
//    is accepted only once the current stream has been silent for --restart-silence-ms;
//    otherwise it is refused and counted (a flood of forged states cannot take over);
//  - each step has the absolute deadline receipt + --deadline-ms; a step that ends after it is a
//    deadline miss; states that queued up meanwhile are not worked off in a burst: only the newest
//    is used and the others are counted as skipped periods;
//  - when the state stream stops (no valid state for --state-timeout-ms) the fallback runs once
//    per period and the status says so (state_fresh = false);
//  - a parametric map (docs/parametric.md): state_t carries the physical state x (n - n_theta
//    entries) and environment_t on MODEMAP_ENVIRONMENT the parameters theta, accepted by the
//    same rule (StateFilter, with the box Theta); a step uses the latest valid theta whose utime
//    is not after its state's and at most --max-theta-age-ms older, else --theta or the map's
//    nominal theta, and environment_status_t on MODEMAP_ENVIRONMENT_STATUS says which. For a
//    fixed map every environment_t is refused and counted.
#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <lcm/lcm-cpp.hpp>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "lcm_util.hpp"
#include "modemap/controller.hpp"
#include "modemap/map_file.hpp"
#include "modemap_lcm/command_t.hpp"
#include "modemap_lcm/controller_status_t.hpp"
#include "modemap_lcm/environment_status_t.hpp"
#include "modemap_lcm/environment_t.hpp"
#include "modemap_lcm/state_t.hpp"

namespace mp = modemap_programs;

namespace {

// --prewarm-us auto: the prewarm durations the lead follows.
constexpr std::size_t kPrewarmWindow = 32;

constexpr const char* kUsage = R"(usage: modemap-controller --map FILE [options]

Runs Algorithm 1 of Marcucci et al. 2017 on a mode-sequence map: subscribes to MODEMAP_STATE,
publishes MODEMAP_COMMAND and MODEMAP_STATUS (one each per state). Runs until SIGINT/SIGTERM.

options:
  --map FILE               map file (.modemap) (required)
  --threads T              threads solving QPs, this one included (default 2)
  --max-qps K              QPs per step, the shifted sequence included; 0 = all candidates (default 0)
  --no-lazy-membership     test every region at every step (default: with --max-qps K > 0, stop
                           membership once K QPs are found; the same QPs)
  --no-bound-pruning       solve every task (default: skip a QP whose lower bound is >= the cost of
                           an earlier one; the same applied plan)
  --candidate-order NAME   order of the candidates' QPs: cost (by a lower bound: the
                           unconstrained minimum raised by dual cuts solved at load), interval
                           (by a point of [lower bound, upper bound from the vertex costs]), map
                           (the map's order) (default cost)
  --backend NAME           QP solver: daqp or osqp (default daqp)
  --period-ms T            sampling period (default: the map's metadata sampling_period_s, else 10)
  --budget-fraction F      QP time budget per step = F x period, F in [0, 1]; 0 = no time budget,
                           only --max-qps limits the work (deterministic) (default 0.5)
  --deadline-ms T          a step ending later than T after its state arrived is a deadline miss
                           (default: one period)
  --max-state-age-ms T     refuse states whose utime is older than T (wall clock); 0 = no check,
                           e.g. for replaying a recorded log (default 100)
  --max-future-ms T        refuse states whose utime is ahead of this machine's wall clock by more
                           than T ("from the future"; they do not advance the ordering) (default 100)
  --max-seq-jump J         a state not older than the last accepted one whose seq drops below it or
                           jumps more than J ahead is a stream restart (default 1000)
  --restart-silence-ms T   a stream restart is accepted (counted; Algorithm 1 starts over) only
                           when no state was accepted for T; earlier it is refused and counted
                           (default: max(5 periods, 50 ms); 0 = always accepted)
  --state-timeout-ms T     with no valid state for T, run the fallback once per period
                           (default: 3 periods)
  --prewarm-us T|auto      wake the workers and touch the hot data T us before the next state
                           is due (last state + one period; Controller::Prewarm, for at most
                           3/4 T), so the step after a sleep is not a cold one; auto: T adapts
                           to the prewarm's own duration, twice the longest of the last 32 plus
                           100 us, within [300 us, period / 4] (default auto; 0: off)
  --theta V,V,...          parametric map: theta used while no valid environment_t is recent
                           enough (default: the map's nominal theta); inside the map's box
  --max-theta-age-ms T     parametric map: an environment_t older than T before the state (by
                           their utimes) counts as unknown (then --theta or the nominal theta)
                           (default: 5 periods)
  --safe-input V,V,...     the safe default input; (x = 0, u) must lie in a mode's domain
                           (default: zero)
  --max-steps N            exit after N control steps, N >= 0 (default 0 = run until a signal)
  --inject-step-delay-ms T fault injection for tests: every step takes T longer (overruns)
  --rt-priority P          run with SCHED_FIFO priority P (1-99) and locked memory (root); 0 = off
  --lcm-url URL            LCM provider URL (default: LCM's default, or $LCM_DEFAULT_URL)
  --verbose                one line per step on stderr
  --help                   this text

counters and latencies (MODEMAP_STATUS and the stopping summary on stderr):
  fallbacks                commands after the first accepted state that are not a QP solution
                           (source != 0); the safe defaults sent before it ("no state yet") are
                           counted apart: "safe defaults before the first state" in the summary,
                           the running count in the status reason
  step latency             per answered state (accepted, or refused and answered): its receipt
                           to its command published. p50/p99: nearest rank over the last 4096
                           such answers (100 or fewer: p99 = their maximum), as of the step the
                           status describes; max: since start. Periods with no state received
                           are not measured. The summary is the same window at exit (the last
                           status' values); modemap-sim's end-to-end latency (state publish to
                           command receipt) also holds the transport and its wake-up.

exit codes: 0 stopped by SIGINT/SIGTERM or after --max-steps; 2 bad command line or map file
            (the reason and byte offset are printed); 3 LCM failure.
)";

struct Options {
  std::string map_path;
  int threads = 2;
  int max_qps = 0;
  bool lazy_membership = modemap::ControllerSettings::kDefaultLazyMembership;
  bool bound_pruning = modemap::ControllerSettings::kDefaultBoundPruning;
  modemap::CandidateOrder candidate_order = modemap::ControllerSettings::kDefaultCandidateOrder;
  std::string backend = "daqp";
  double period_s = 0.0;
  double budget_fraction = 0.5;
  double deadline_s = 0.0;
  double max_state_age_s = 0.1;
  double max_future_s = 0.1;
  long max_seq_jump = 1000;
  double restart_silence_s = -1.0;  // < 0: max(5 periods, 50 ms)
  double state_timeout_s = 0.0;
  double prewarm_s = -1.0;  // < 0: auto
  std::vector<double> safe_input;
  std::vector<double> theta;
  double max_theta_age_s = -1.0;  // < 0: 5 periods
  long max_steps = 0;
  double inject_delay_s = 0.0;
  std::string lcm_url;
  int rt_priority = 0;
  bool verbose = false;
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
    } else if (name == "--threads") {
      o.threads = static_cast<int>(mp::ParseInt(a.Value(), "--threads"));
      if (o.threads < 1) throw mp::UsageError("--threads must be >= 1");
    } else if (name == "--max-qps") {
      o.max_qps = static_cast<int>(mp::ParseInt(a.Value(), "--max-qps"));
      if (o.max_qps < 0) throw mp::UsageError("--max-qps must be >= 0");
    } else if (name == "--no-lazy-membership") {
      o.lazy_membership = false;
    } else if (name == "--no-bound-pruning") {
      o.bound_pruning = false;
    } else if (name == "--candidate-order") {
      try {
        o.candidate_order = modemap::ParseCandidateOrder(a.Value());
      } catch (const std::invalid_argument& e) {
        throw mp::UsageError(std::string("--candidate-order: ") + e.what());
      }
    } else if (name == "--backend") {
      o.backend = a.Value();
    } else if (name == "--period-ms") {
      o.period_s = mp::ParseDouble(a.Value(), "--period-ms") * 1e-3;
      if (!(o.period_s >= 1e-6 && o.period_s <= 10))
        throw mp::UsageError("--period-ms must be in [0.001, 10000] (1 us to 10 s)");
    } else if (name == "--budget-fraction") {
      o.budget_fraction = mp::ParseDouble(a.Value(), "--budget-fraction");
      if (!(o.budget_fraction >= 0 && o.budget_fraction <= 1))
        throw mp::UsageError(
            "--budget-fraction must be in [0, 1] (a fraction of the period; 0 = "
            "no time budget), got " +
            mp::Shown(o.budget_fraction));
    } else if (name == "--deadline-ms") {
      o.deadline_s = mp::ParseDouble(a.Value(), "--deadline-ms") * 1e-3;
      if (!(o.deadline_s > 0 && o.deadline_s <= 3600))
        throw mp::UsageError("--deadline-ms must be in (0, 3600000]");
    } else if (name == "--max-state-age-ms") {
      o.max_state_age_s = mp::ParseDouble(a.Value(), "--max-state-age-ms") * 1e-3;
      if (!(o.max_state_age_s >= 0 && o.max_state_age_s <= 3600))
        throw mp::UsageError("--max-state-age-ms must be in [0, 3600000]");
    } else if (name == "--max-future-ms") {
      o.max_future_s = mp::ParseDouble(a.Value(), "--max-future-ms") * 1e-3;
      if (!(o.max_future_s >= 0 && o.max_future_s <= 3600))
        throw mp::UsageError("--max-future-ms must be in [0, 3600000]");
    } else if (name == "--max-seq-jump") {
      o.max_seq_jump = mp::ParseInt(a.Value(), "--max-seq-jump");
      if (o.max_seq_jump < 1) throw mp::UsageError("--max-seq-jump must be >= 1");
    } else if (name == "--restart-silence-ms") {
      o.restart_silence_s = mp::ParseDouble(a.Value(), "--restart-silence-ms") * 1e-3;
      if (!(o.restart_silence_s >= 0 && o.restart_silence_s <= 3600))
        throw mp::UsageError("--restart-silence-ms must be in [0, 3600000]");
    } else if (name == "--state-timeout-ms") {
      o.state_timeout_s = mp::ParseDouble(a.Value(), "--state-timeout-ms") * 1e-3;
      if (!(o.state_timeout_s > 0 && o.state_timeout_s <= 3600))
        throw mp::UsageError("--state-timeout-ms must be in (0, 3600000]");
    } else if (name == "--prewarm-us") {
      const std::string value = a.Value();
      if (value == "auto") {
        o.prewarm_s = -1.0;
      } else {
        o.prewarm_s = mp::ParseDouble(value, "--prewarm-us") * 1e-6;
        if (!(o.prewarm_s >= 0 && o.prewarm_s <= 1.0))
          throw mp::UsageError("--prewarm-us must be in [0, 1000000] or auto");
      }
    } else if (name == "--theta") {
      o.theta = mp::ParseVector(a.Value(), "--theta");
    } else if (name == "--max-theta-age-ms") {
      o.max_theta_age_s = mp::ParseDouble(a.Value(), "--max-theta-age-ms") * 1e-3;
      if (!(o.max_theta_age_s >= 0 && o.max_theta_age_s <= 3600))
        throw mp::UsageError("--max-theta-age-ms must be in [0, 3600000]");
    } else if (name == "--safe-input") {
      o.safe_input = mp::ParseVector(a.Value(), "--safe-input");
    } else if (name == "--inject-step-delay-ms") {
      o.inject_delay_s = mp::ParseDouble(a.Value(), "--inject-step-delay-ms") * 1e-3;
      if (!(o.inject_delay_s >= 0 && o.inject_delay_s <= 60))
        throw mp::UsageError("--inject-step-delay-ms must be in [0, 60000]");
    } else if (name == "--max-steps") {
      o.max_steps = mp::ParseInt(a.Value(), "--max-steps");
      if (o.max_steps < 0)
        throw mp::UsageError("--max-steps must be >= 0 (0 = run until a signal), got " +
                             std::to_string(o.max_steps));
    } else if (name == "--rt-priority") {
      o.rt_priority = static_cast<int>(mp::ParseInt(a.Value(), "--rt-priority"));
      if (o.rt_priority < 0 || o.rt_priority > 99)
        throw mp::UsageError("--rt-priority must be in 0..99");
    } else if (name == "--lcm-url") {
      o.lcm_url = a.Value();
    } else if (name == "--verbose") {
      o.verbose = true;
      a.Skip();
    } else {
      throw mp::UsageError("unknown option '" + name + "' (see --help)");
    }
  }
  if (o.map_path.empty()) throw mp::UsageError("--map FILE is required (see --help)");
  return o;
}

// command_t.source / controller_status_t.source.
int SourceOf(modemap::Fallback f) {
  switch (f) {
    case modemap::Fallback::kNone:
      return 0;
    case modemap::Fallback::kShiftedPlan:
      return 1;
    case modemap::Fallback::kLqr:
      return 2;
    case modemap::Fallback::kSafeDefault:
      return 3;
  }
  return 3;
}

class ControllerNode {
 public:
  ControllerNode(const Options& o, std::shared_ptr<const modemap::ModeSequenceMap> map,
                 modemap::Controller* controller, lcm::LCM* lc)
      : o_(o),
        map_(std::move(map)),
        controller_(controller),
        lc_(lc),
        latency_(modemap::ControllerSettings::kLatencyWindow) {
    n_ = map_->n;
    m_ = map_->m;
    p_ = map_->n_theta;
    theta_ = Eigen::VectorXd::Constant(p_, NAN);
    default_theta_ = p_ > 0 ? map_->theta_nominal : Eigen::VectorXd();
    default_source_ = 2;
    if (!o_.theta.empty()) {
      default_theta_ = Eigen::Map<const Eigen::VectorXd>(o_.theta.data(), p_);
      default_source_ = 1;
    }
    env_status_.p = p_;
    env_status_.theta.resize(p_);
    safe_input_ = Eigen::VectorXd::Zero(m_);
    if (!o_.safe_input.empty())
      safe_input_ = Eigen::Map<const Eigen::VectorXd>(o_.safe_input.data(), m_);
    command_.m = m_;
    command_.u.resize(m_);
    status_.sequence.reserve(map_->horizon);
    status_.reason.reserve(256);
    // LCM drops silently beyond 30 queued messages by default: a burst of garbage (or a stall)
    // must be counted message by message, not lost uncounted.
    lc_->subscribe(mp::kStateChannel, &ControllerNode::OnState, this)
        ->setQueueCapacity(mp::kQueueCapacity);
    lc_->subscribe(mp::kEnvironmentChannel, &ControllerNode::OnEnvironment, this)
        ->setQueueCapacity(mp::kQueueCapacity);
  }

  int Run() {
    const std::int64_t period_ns = static_cast<std::int64_t>(o_.period_s * 1e9);
    const std::int64_t timeout_ns = static_cast<std::int64_t>(o_.state_timeout_s * 1e9);
    std::int64_t next_idle_ns = mp::SteadyNs();  // first safe-default message at once
    // Prewarm: a lead shorter than half a period (else the warm-up would come right after a step);
    // auto: twice the longest of the last kPrewarmWindow prewarm durations plus 100 us, within
    // [300 us, period / 4] (a prewarm cut short by its budget counts as long as the budget, so
    // the lead grows until the warm-up fits).
    const bool auto_lead = o_.prewarm_s < 0.0;
    const std::int64_t min_lead_ns = 300000, max_lead_ns = period_ns / 4;
    std::int64_t prewarm_ns =
        auto_lead ? min_lead_ns : static_cast<std::int64_t>(o_.prewarm_s * 1e9);
    const bool prewarm = prewarm_ns > 0 && 2 * prewarm_ns < period_ns;
    std::int64_t prewarm_at_ns = -1;            // armed after each processed valid state
    std::int64_t prewarm_lead_ns = prewarm_ns;  // the lead of the armed prewarm
    std::array<std::int64_t, kPrewarmWindow> durations{};
    std::size_t duration_next = 0;
    while (!mp::StopRequested()) {
      if (o_.max_steps > 0 && steps_ >= o_.max_steps) break;
      std::int64_t now = mp::SteadyNs();
      std::int64_t wake_ns = next_idle_ns;
      if (prewarm_at_ns > now) wake_ns = std::min(wake_ns, prewarm_at_ns);
      if (mp::HandleFor(*lc_, wake_ns - now) < 0) {
        std::fprintf(stderr, "modemap-controller: LCM failed\n");
        return mp::kExitLcm;
      }
      if (prewarm_at_ns >= 0 && !gate_.pending() && mp::SteadyNs() >= prewarm_at_ns) {
        // allocation-free; done a quarter of the lead before the state is due (less if this
        // wake-up came late); the workers then spin until the state
        const std::int64_t due_ns = prewarm_at_ns + prewarm_lead_ns;
        const std::int64_t start_ns = mp::SteadyNs();
        controller_->Prewarm(1e-9 * static_cast<double>(due_ns - prewarm_lead_ns / 4 - start_ns));
        prewarm_at_ns = -1;
        if (auto_lead) {
          durations[duration_next++ % kPrewarmWindow] = mp::SteadyNs() - start_ns;
          const std::int64_t longest = *std::max_element(durations.begin(), durations.end());
          prewarm_ns = std::clamp<std::int64_t>(2 * longest + 100000, min_lead_ns,
                                                std::max(min_lead_ns, max_lead_ns));
        }
      }
      if (gate_.pending()) {
        // HandleFor drained the queue: only the newest valid state of a burst is used; refused
        // states were counted on arrival and the newest gets its own (fallback) answer only when
        // no valid state came with it and no command went out within the last period (at most
        // one command per period answers refused input: a flood is counted, not answered).
        // (state_filter.hpp, AnswerGate)
        const auto answer = gate_.Decide(mp::SteadyNs(), last_publish_ns_, period_ns);
        if (answer == Gate::Answer::kValid) {
          Process(gate_.valid(), gate_.valid_recv_ns(), nullptr);
          if (prewarm) {
            prewarm_lead_ns = prewarm_ns;
            prewarm_at_ns = gate_.valid_recv_ns() + period_ns - prewarm_ns;
          }
        } else if (answer == Gate::Answer::kRefused) {
          Process(gate_.refused(), gate_.refused_recv_ns(), gate_.refused_reason());
        }
        gate_.Clear();
        if (answer != Gate::Answer::kNone)
          next_idle_ns = mp::SteadyNs() + (filter_.have_state() ? timeout_ns : period_ns);
      } else if (mp::SteadyNs() >= next_idle_ns) {
        Idle();
        // Absolute schedule: one period later; after a stall, restart from now (no burst).
        next_idle_ns += period_ns;
        std::int64_t t = mp::SteadyNs();
        if (next_idle_ns < t) {
          periods_skipped_ += (t - next_idle_ns) / period_ns;
          next_idle_ns = t + period_ns;
        }
      }
    }
    auto s = controller_->Statistics();
    std::fprintf(
        stderr,
        "modemap-controller: stopping after %ld steps: %ld safe defaults before the first state "
        "(no state yet; not fallbacks), %ld fallbacks after it, %ld deadline misses, %ld periods "
        "skipped, %ld states outside the map, refused %ld stale / %ld from the "
        "future / %ld out of order / %ld wrong size / %ld non-finite, %ld bad messages (%ld of "
        "no known message version), %ld "
        "stream restarts (%ld refused: the stream was not silent for %.1f ms), %ld refused states "
        "not answered (a command went out within the period); step latency (state receipt to "
        "command published) of the last %zu of %ld answered states (as the status): p50 %.1f us, "
        "p99 %.1f us, max %.1f us (since start); QPs solved %ld\n",
        steps_, no_state_defaults_, fallbacks_, misses_, PeriodsSkipped(), outside_map_,
        filter_.stale(), filter_.future(), filter_.out_of_order(), filter_.wrong_size(),
        filter_.nonfinite(), bad_messages_, unknown_versions_, filter_.restarts(),
        filter_.restarts_refused(), o_.restart_silence_s * 1e3, gate_.refused_unanswered(),
        latency_.count(), answered_, latency_.Percentile(0.5), latency_.Percentile(0.99),
        latency_.Max(), static_cast<long>(s.qps_solved));
    if (p_ > 0 || env_fixed_map_ > 0 || env_bad_ > 0)
      std::fprintf(stderr,
                   "modemap-controller: environment: %ld accepted, refused %ld stale / %ld from "
                   "the future / %ld out of order / %ld wrong size / %ld non-finite / %ld outside "
                   "the box / %ld on a fixed map, %ld bad messages; %ld steps at an unknown theta "
                   "(--theta or nominal), %ld theta changes, %ld fresh starts\n",
                   env_filter_.accepted(), env_filter_.stale(), env_filter_.future(),
                   env_filter_.out_of_order() + env_filter_.restarts_refused(),
                   env_filter_.wrong_size(), env_filter_.nonfinite(), env_filter_.outside(),
                   env_fixed_map_, env_bad_, steps_theta_unknown_,
                   static_cast<long>(s.theta_changes), static_cast<long>(s.fresh_starts));
    return mp::kExitOk;
  }

 private:
  void OnState(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    std::int64_t recv = mp::SteadyNs();
    modemap_lcm::state_t st;
    auto err = mp::DecodeStrict(rbuf->data, rbuf->data_size, state_layout_, &st);
    if (err != mp::DecodeError::kOk) {
      ++bad_messages_;
      if (mp::IsUnknownVersion(err)) {  // docs/versioning.md: named by channel and fingerprint
        ++unknown_versions_;
        mp::ReportUnknownVersion("modemap-controller", mp::kStateChannel, "state_t", rbuf->data,
                                 static_cast<int>(rbuf->data_size), unknown_versions_, o_.verbose);
      } else if (o_.verbose)
        std::fprintf(stderr,
                     "modemap-controller: dropped a bad MODEMAP_STATE message of %u bytes (%s)\n",
                     rbuf->data_size, mp::DecodeErrorMessage(err));
      return;
    }
    const long restarts_refused = filter_.restarts_refused();
    const std::int64_t previous_seq = filter_.last_seq();
    const mp::StateVerdict v =
        filter_.Check(st.seq, st.utime, st.n, st.x.data(), st.x.size(), mp::WallUs(), recv);
    if (v.refused) {
      if (filter_.restarts_refused() > restarts_refused &&
          (filter_.restarts_refused() <= 20 || o_.verbose))
        std::fprintf(
            stderr,
            "modemap-controller: refused a stream restart (seq %ld after %ld): %s "
            "(silent for %.1f ms, --restart-silence-ms %.1f)\n",
            static_cast<long>(st.seq), static_cast<long>(filter_.last_seq()),
            filter_.last_silence_ns() < static_cast<std::int64_t>(o_.restart_silence_s * 1e9)
                ? "the stream was not silent long enough"
                : "a new stream must show two consecutive states",
            filter_.last_silence_ns() * 1e-6, o_.restart_silence_s * 1e3);
      gate_.OfferRefused(std::move(st), recv, v.refused);
      return;
    }
    if (v.restart) {
      if (filter_.restarts() <= 20 || o_.verbose)
        std::fprintf(stderr, "modemap-controller: state stream restarted (seq %ld after %ld)\n",
                     static_cast<long>(st.seq), static_cast<long>(previous_seq));
      reset_pending_ = true;
    }
    gate_.OfferValid(std::move(st), recv);
  }

  // environment_t: decoded strictly, refused on a fixed map, else the state rule with the box.
  void OnEnvironment(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    const std::int64_t recv = mp::SteadyNs();
    modemap_lcm::environment_t env;
    auto err = mp::DecodeStrict(rbuf->data, rbuf->data_size, env_layout_, &env);
    if (err != mp::DecodeError::kOk) {
      ++env_bad_;
      if (mp::IsUnknownVersion(err)) {
        ++unknown_versions_;
        mp::ReportUnknownVersion("modemap-controller", mp::kEnvironmentChannel, "environment_t",
                                 rbuf->data, static_cast<int>(rbuf->data_size), unknown_versions_,
                                 o_.verbose);
      } else if (o_.verbose)
        std::fprintf(stderr,
                     "modemap-controller: dropped a bad MODEMAP_ENVIRONMENT message of %u bytes "
                     "(%s)\n",
                     rbuf->data_size, mp::DecodeErrorMessage(err));
      return;
    }
    if (p_ == 0) {
      if (++env_fixed_map_ <= 20 || o_.verbose)
        std::fprintf(stderr,
                     "modemap-controller: environment_t refused: the map is fixed (no "
                     "parameters)\n");
      return;
    }
    const mp::StateVerdict v = env_filter_.Check(env.seq, env.utime, env.p, env.theta.data(),
                                                 env.theta.size(), mp::WallUs(), recv);
    if (v.refused) {
      if (env_filter_.checked() - env_filter_.accepted() <= 20 || o_.verbose)
        std::fprintf(stderr, "modemap-controller: environment_t seq %ld refused: %s\n",
                     static_cast<long>(env.seq), v.refused);
      return;
    }
    theta_history_.Add(env.seq, env.utime, env.theta.data());
  }

  // The theta of a step at a state of this utime: the newest accepted environment_t not after it
  // and at most --max-theta-age-ms older, else the default (--theta or nominal).
  void ChooseTheta(std::int64_t state_utime) {
    const auto e = theta_history_.Select(state_utime, max_theta_age_us_);
    if (e) {
      theta_ = Eigen::Map<const Eigen::VectorXd>(e->theta, p_);
      theta_source_ = 0;
      env_seq_ = e->seq;
      theta_age_us_ = static_cast<double>(mp::SatSub(state_utime, e->utime));
    } else {
      theta_ = default_theta_;
      theta_source_ = default_source_;
      env_seq_ = -1;
      theta_age_us_ = NAN;
      ++steps_theta_unknown_;
    }
  }

  // Answers one state: Algorithm 1 if it was accepted (refused == nullptr; the filter checked its
  // size and finiteness, so Step does not throw), else Controller::Fallback in the same step (or
  // the safe default while no state was ever accepted).
  void Process(const modemap_lcm::state_t& st, std::int64_t recv_ns, const char* refused) {
    const modemap::StepResult* r = nullptr;
    if (!refused) {
      if (reset_pending_) controller_->Reset();
      reset_pending_ = false;
      if (p_ > 0) {
        ChooseTheta(st.utime);
        r = &controller_->Step(Eigen::Map<const Eigen::VectorXd>(st.x.data(), n_ - p_), theta_,
                               st.utime);
      } else {
        r = &controller_->Step(Eigen::Map<const Eigen::VectorXd>(st.x.data(), n_), st.utime);
      }
      if (o_.inject_delay_s > 0)
        mp::SleepUntilNs(mp::SteadyNs() + static_cast<std::int64_t>(o_.inject_delay_s * 1e9));
    } else if (filter_.have_state()) {
      NoTheta();
      r = &controller_->Fallback(st.utime);
    } else {
      NoTheta();
    }
    Publish(r, st.seq, st.utime, recv_ns, !refused, refused);
  }

  void NoTheta() {
    theta_.setConstant(NAN);
    theta_source_ = -1;
    env_seq_ = -1;
    theta_age_us_ = NAN;
  }

  void Idle() {
    NoTheta();
    if (!filter_.have_state()) {
      Publish(nullptr, -1, 0, mp::SteadyNs(), false, "no state yet");
    } else {
      const modemap::StepResult& r = controller_->Fallback(0);
      Publish(&r, -1, 0, mp::SteadyNs(), false, "no state received (stream stopped?)");
    }
  }

  // One command and one status. r == nullptr: the safe default (no state yet).
  void Publish(const modemap::StepResult* r, std::int64_t state_seq, std::int64_t state_utime,
               std::int64_t recv_ns, bool fresh, const char* reason) {
    ++steps_;
    int source = r ? SourceOf(r->fallback) : 3;
    command_.seq = seq_;
    command_.state_seq = state_seq;
    command_.state_utime = state_utime;
    if (r)
      Eigen::Map<Eigen::VectorXd>(command_.u.data(), m_) = r->u;
    else
      Eigen::Map<Eigen::VectorXd>(command_.u.data(), m_) = safe_input_;
    command_.source = source;
    command_.utime = mp::WallUs();
    lc_->publish(mp::kCommandChannel, &command_);
    std::int64_t done = mp::SteadyNs();
    last_publish_ns_ = done;
    controller_->FinishReport();  // the report-only work, after the command (report_after_command)

    double latency_us = (done - recv_ns) * 1e-3;
    const bool measured = fresh || state_seq >= 0;  // answered a received message
    if (measured) {
      latency_.Add(latency_us);
      ++answered_;
      if (done - recv_ns > static_cast<std::int64_t>(o_.deadline_s * 1e9)) ++misses_;
    }
    // A fallback is a command after the first accepted state that is no QP solution; before it
    // only the safe default exists ("no state yet"), counted apart.
    if (!r)
      ++no_state_defaults_;
    else if (source != 0)
      ++fallbacks_;
    if (r && r->uncovered && fresh) ++outside_map_;

    status_.utime = mp::WallUs();
    status_.seq = seq_;
    status_.state_seq = filter_.have_state() ? filter_.last_seq() : -1;
    status_.have_state = filter_.have_state();
    status_.state_fresh = fresh;
    status_.source = source;
    status_.chosen_index = r ? r->chosen_index : -1;
    status_.reason.clear();
    if (reason) status_.reason += reason;
    if (r && fresh && r->uncovered) status_.reason += "state in no stored polytope";
    if (r && source != 0) {
      if (!status_.reason.empty()) status_.reason += "; ";
      status_.reason += "fallback ";
      status_.reason += modemap::FallbackName(r->fallback);
      if (fresh && r->qps_solved > 0) {
        status_.reason += " (no QP solved: ";
        status_.reason += modemap::QpStatusMessage(r->status);
        status_.reason += ")";
      }
    } else if (!r) {
      // (the reason's capacity is reserved: no allocation)
      char count[96];
      std::snprintf(count, sizeof count,
                    "safe default (%ld before the first state, not counted in fallbacks)",
                    no_state_defaults_);
      if (!status_.reason.empty()) status_.reason += "; ";
      status_.reason += count;
    }
    status_.cost = (r && source == 0) ? r->cost : NAN;
    status_.sequence.clear();
    if (r) status_.sequence.assign(r->sequence.begin(), r->sequence.end());
    status_.horizon = static_cast<int>(status_.sequence.size());
    status_.candidates = r ? r->candidates : 0;
    status_.qps_solved = r ? r->qps_solved : 0;
    status_.solve_time_us = r ? r->total_time_s * 1e6 : 0.0;
    status_.step_latency_us = latency_us;
    status_.latency_p50_us = latency_.Percentile(0.5);
    status_.latency_p99_us = latency_.Percentile(0.99);
    status_.latency_max_us = latency_.Max();
    status_.steps = steps_;
    status_.deadline_misses = misses_;
    status_.periods_skipped = PeriodsSkipped();
    status_.fallbacks = fallbacks_;
    status_.outside_map = outside_map_;
    status_.states_stale = filter_.stale() + filter_.future();  // one counter for both
    // (a refused restart is a seq that does not continue the stream: counted as out of order; the
    // stopping summary has the two apart)
    status_.states_out_of_order = filter_.out_of_order() + filter_.restarts_refused();
    status_.states_wrong_size = filter_.wrong_size();
    status_.states_nonfinite = filter_.nonfinite();
    status_.bad_messages = bad_messages_;
    lc_->publish(mp::kStatusChannel, &status_);
    if (p_ > 0) {
      env_status_.utime = mp::WallUs();
      env_status_.seq = seq_;
      env_status_.environment_seq = env_seq_;
      env_status_.theta_source = theta_source_;
      env_status_.theta_age_us = theta_age_us_;
      env_status_.theta_changed = r && fresh && r->theta_changed;
      env_status_.fresh_start = r && fresh && r->fresh_start;
      Eigen::Map<Eigen::VectorXd>(env_status_.theta.data(), p_) = theta_;
      env_status_.environments_accepted = env_filter_.accepted();
      env_status_.environments_stale = env_filter_.stale() + env_filter_.future();
      env_status_.environments_out_of_order =
          env_filter_.out_of_order() + env_filter_.restarts_refused();
      env_status_.environments_wrong_size = env_filter_.wrong_size();
      env_status_.environments_nonfinite = env_filter_.nonfinite();
      env_status_.environments_outside = env_filter_.outside();
      env_status_.environments_bad = env_bad_;
      env_status_.steps_theta_unknown = steps_theta_unknown_;
      const auto s = controller_->Statistics();
      env_status_.theta_changes = s.theta_changes;
      env_status_.fresh_starts = s.fresh_starts;
      lc_->publish(mp::kEnvironmentStatusChannel, &env_status_);
    }
    if (o_.verbose)
      std::fprintf(stderr,
                   "modemap-controller: step %ld state %ld source %d u0 %.6g cost %.6g qps %d "
                   "latency %.1f us%s%s\n",
                   steps_, static_cast<long>(state_seq), source, command_.u[0], status_.cost,
                   status_.qps_solved, latency_us, status_.reason.empty() ? "" : " ",
                   status_.reason.c_str());
    ++seq_;
  }

  const Options& o_;
  std::shared_ptr<const modemap::ModeSequenceMap> map_;
  modemap::Controller* controller_;
  lcm::LCM* lc_;
  int n_ = 0, m_ = 0, p_ = 0;  // p_: the map's n_theta
  Eigen::VectorXd safe_input_;
  // Parametric maps: the theta of the current step and where it came from (environment_status_t).
  Eigen::VectorXd theta_, default_theta_;
  int theta_source_ = -1, default_source_ = 2;
  std::int64_t env_seq_ = -1;
  double theta_age_us_ = NAN;
  long steps_theta_unknown_ = 0, env_bad_ = 0, env_fixed_map_ = 0;
  // Idle periods skipped after a stall, and valid states superseded in a burst before their use.
  long PeriodsSkipped() const { return periods_skipped_ + gate_.superseded(); }

  using Gate = mp::AnswerGate<modemap_lcm::state_t>;
  mp::StateFilter filter_{mp::StateFilterOptions{
      map_->n - map_->n_theta, o_.max_state_age_s, o_.max_future_s, o_.max_seq_jump,
      static_cast<std::int64_t>(o_.restart_silence_s * 1e9)}};
  // environment_t: the same rule, with the box Theta (one implementation, state_filter.hpp)
  mp::StateFilter env_filter_{
      mp::StateFilterOptions{map_->n_theta, o_.max_state_age_s, o_.max_future_s, o_.max_seq_jump,
                             static_cast<std::int64_t>(o_.restart_silence_s * 1e9),
                             map_->theta_lower.data(), map_->theta_upper.data()}};
  mp::ThetaHistory theta_history_{map_->n_theta, 64};
  const std::int64_t max_theta_age_us_ = static_cast<std::int64_t>(o_.max_theta_age_s * 1e6);
  modemap_lcm::environment_status_t env_status_;
  const mp::ArrayLayout env_layout_ =
      mp::DeriveArrayLayout<modemap_lcm::environment_t>([](modemap_lcm::environment_t& m, int k) {
        m.p = k;
        m.theta.resize(k);
      });
  Gate gate_;
  bool reset_pending_ = false;
  std::int64_t seq_ = 0;
  long steps_ = 0, misses_ = 0, periods_skipped_ = 0, fallbacks_ = 0, outside_map_ = 0;
  long no_state_defaults_ = 0;  // safe defaults sent before the first accepted state
  long answered_ = 0;           // received states answered (the latency samples since start)
  // CLOCK_MONOTONIC of the last published command
  std::int64_t last_publish_ns_ = INT64_MIN / 2;
  const mp::ArrayLayout state_layout_ =
      mp::DeriveArrayLayout<modemap_lcm::state_t>([](modemap_lcm::state_t& m, int k) {
        m.n = k;
        m.x.resize(k);
      });
  long bad_messages_ = 0;
  long unknown_versions_ = 0;  // of bad_messages_: a fingerprint of no known state_t version
  modemap_lcm::command_t command_;
  modemap_lcm::controller_status_t status_;
  mp::LatencyWindow latency_;
};

}  // namespace

int main(int argc, char** argv) {
  Options o;
  try {
    o = ParseOptions(argc, argv);
  } catch (const mp::UsageError& e) {
    std::fprintf(stderr, "modemap-controller: error: %s\n", e.what());
    return mp::kExitUsage;
  }
  mp::EnableRealtime(o.rt_priority, "modemap-controller");
  std::shared_ptr<const modemap::ModeSequenceMap> map;
  std::unique_ptr<modemap::Controller> controller;
  try {
    map = std::make_shared<const modemap::ModeSequenceMap>(modemap::LoadMap(o.map_path));
    if (o.period_s <= 0) o.period_s = map->sampling_period_s;  // validated by the loader
    if (o.period_s <= 0) o.period_s = 0.01;
    if (o.deadline_s <= 0) o.deadline_s = o.period_s;
    if (o.state_timeout_s <= 0) o.state_timeout_s = 3 * o.period_s;
    if (o.restart_silence_s < 0) o.restart_silence_s = std::max(5 * o.period_s, 0.05);
    if (o.max_theta_age_s < 0) o.max_theta_age_s = 5 * o.period_s;
    if (!o.theta.empty()) {
      if (map->n_theta == 0)
        throw mp::UsageError("--theta: the map is fixed (it has no parameters)");
      if (static_cast<int>(o.theta.size()) != map->n_theta)
        throw mp::UsageError("--theta has " + std::to_string(o.theta.size()) +
                             " entries, the map has " + std::to_string(map->n_theta) +
                             " parameters");
      for (int i = 0; i < map->n_theta; ++i)
        if (!(o.theta[i] >= map->theta_lower[i] && o.theta[i] <= map->theta_upper[i]))
          throw mp::UsageError("--theta: theta" + std::to_string(i + 1) + " (" +
                               map->parameter_names[i] + ") = " + mp::Shown(o.theta[i]) +
                               " is outside [" + mp::Shown(map->theta_lower[i]) + ", " +
                               mp::Shown(map->theta_upper[i]) + "]");
    }
    if (!o.safe_input.empty() && static_cast<int>(o.safe_input.size()) != map->m)
      throw mp::UsageError("--safe-input has " + std::to_string(o.safe_input.size()) +
                           " entries, the map's input dimension is " + std::to_string(map->m));
    if (!o.safe_input.empty()) {
      // The safe default is sent whenever nothing better is known: it must be an input the
      // system admits at the equilibrium, i.e. (x = 0, u) in some mode's domain.
      // (A parametric map: at the theta a step without one uses, --theta or the nominal.)
      Eigen::VectorXd xu = Eigen::VectorXd::Zero(map->n + map->m);
      xu.tail(map->m) = Eigen::Map<const Eigen::VectorXd>(o.safe_input.data(), map->m);
      if (map->n_theta > 0)
        xu.segment(map->n - map->n_theta, map->n_theta) =
            o.theta.empty()
                ? map->theta_nominal
                : Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(o.theta.data(), map->n_theta));
      bool admitted = false;
      for (const auto& md : map->modes) admitted = admitted || md.domain.Contains(xu, 1e-9);
      if (!admitted)
        throw mp::UsageError(
            "--safe-input is outside the input bounds of the map: (x = 0, u) lies "
            "in no mode's domain");
    }
    modemap::ControllerSettings s;
    s.threads = o.threads;
    s.max_qps = o.max_qps;
    s.lazy_membership = o.lazy_membership;
    s.bound_pruning = o.bound_pruning;
    s.report_after_command = true;  // Publish() finishes the report after the command is out
    s.candidate_order = o.candidate_order;
    s.backend = modemap::ParseQpBackend(o.backend);
    s.time_budget_s = o.budget_fraction * o.period_s;
    if (!o.safe_input.empty())
      s.safe_input = Eigen::Map<const Eigen::VectorXd>(o.safe_input.data(), map->m);
    controller = std::make_unique<modemap::Controller>(map, s);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "modemap-controller: error: %s\n", e.what());
    return mp::kExitUsage;
  }
  mp::InstallStopHandlers();
  lcm::LCM lc(o.lcm_url);
  if (!lc.good()) {
    std::fprintf(
        stderr,
        "modemap-controller: error: LCM initialisation failed for URL '%s'. For udpm on "
        "a machine without a network, loopback needs a multicast route (see docs/lcm.md)\n",
        o.lcm_url.c_str());
    return mp::kExitLcm;
  }
  std::fprintf(stderr,
               "modemap-controller: %s: %zu sequences, n = %d, m = %d, N = %d; %d threads, "
               "max %d QPs, %s, period %.3f ms, QP budget %.3f ms\n",
               o.map_path.c_str(), map->sequences.size(), map->n, map->m, map->horizon, o.threads,
               o.max_qps, o.backend.c_str(), o.period_s * 1e3,
               o.budget_fraction * o.period_s * 1e3);
  ControllerNode node(o, map, controller.get(), &lc);
  return node.Run();
}
