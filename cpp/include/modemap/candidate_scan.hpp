// The candidates of a step: the distinct mode sequences whose stored regions contain the state,
// in the candidate order, found by a membership scan over RegionIndex/RegionCache -- the full
// scan (every region) or the lazy one that stops once the task list is full -- with a deadline
// (Prewarm's budget). The rules are controller.hpp's and docs/cpp-core.md's.
#pragma once

#include <Eigen/Dense>
#include <chrono>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "modemap/convex_envelope.hpp"
#include "modemap/region_index.hpp"
#include "modemap/sequence_qp_store.hpp"

namespace modemap {

/// Order in which the candidates' QPs are solved (after the shifted previous sequence).
enum class CandidateOrder { kMap = 0, kCost = 1, kInterval = 2 };
/// "map" / "cost" / "interval".
const char* CandidateOrderName(CandidateOrder order);
/// Inverse of CandidateOrderName. @throws std::invalid_argument for any other name.
CandidateOrder ParseCandidateOrder(const std::string& name);

/// A wall-clock deadline; off by default (then never expired).
struct Deadline {
  using Clock = std::chrono::steady_clock;
  bool on = false;
  Clock::time_point at;
  bool Expired() const { return on && Clock::now() >= at; }
};

/// Told by the lazy scan whenever its candidate list has grown by final entries (overlapped
/// membership: the controller publishes them to the workers at once).
class CandidateSink {
 public:
  virtual void OnFinal() = 0;

 protected:
  ~CandidateSink() = default;
};

class CandidateScan {
 public:
  static constexpr double kInf = std::numeric_limits<double>::infinity();

  /// `vertex_costs` (kInterval: the QP cost at each stored vertex of each region, per region;
  /// else empty). Reserves everything: the scans do not allocate.
  CandidateScan(const RegionIndex& index, SequenceQpStore* store, CandidateOrder order,
                std::vector<Eigen::VectorXd> vertex_costs);

  CandidateOrder order() const { return order_; }
  /// Bytes held: the vertex costs, the per-region tables, the region cache (RegionCache::bytes)
  /// and the envelope workspace (estimated like the hull's).
  std::size_t bytes() const {
    std::size_t b = cache_.bytes() +
                    4 * (candidates_.size() + regions_in_.size() + seen_.size() +
                         surv_stamp_.size() + sep_stamp_.size()) +
                    8 * (bound_.size() + upper_.size()) + sizeof(OrderKey) * order_buf_.capacity();
    for (const Eigen::VectorXd& c : vertex_costs_) b += 8 * c.size() + sizeof(c);
    const std::size_t n = index_.dim(), v = index_.max_vertices();
    return b + 16 * (n + 2) * (v + n + 2);
  }
  /// The candidates of the last scan (a region index each: the first region of its sequence
  /// that contains x), in the candidate order.
  const std::vector<int>& candidates() const { return candidates_; }
  /// The bound L_z(x) of candidate region k found by the last scan.
  double bound(int k) const { return bound_[k]; }

  /// Membership scans stop (between regions) once `deadline` has expired.
  void SetDeadline(const Deadline& deadline) { deadline_ = deadline; }

  /// Regions (map order) that contain x, into `out` (reserved by the caller). With a finite
  /// `below`, only the regions whose sequence has L_z(x) < below are tested.
  void Membership(const Eigen::VectorXd& x, std::vector<int>* out, double below,
                  HullCounters* counters);

  /// The full scan: Membership, one candidate per sequence, ordered by the candidate order.
  /// kInterval: the envelope bound replaces the corral's for every candidate when the order
  /// decides which QPs run, i.e. when more candidates other than `shifted` were found than
  /// `need`.
  void Full(const Eigen::VectorXd& x, double below, int need, const SequenceQp* shifted,
            HullCounters* counters);

  /// Lazy membership: the ordered candidates other than `shifted`, tested only until `need` of
  /// them (at least 1) are found. Returns the candidates found, `shifted` included if tested;
  /// *complete = the scan did not stop early (then the count is all of Z_f(x)). `sink` (may be
  /// null) hears of every final group.
  int Lazy(const Eigen::VectorXd& x, const SequenceQp* shifted, int need, bool* complete,
           double below, HullCounters* counters, CandidateSink* sink);

  /// Whether any region contains x (exact; stops at the first), after a scan with bound
  /// `tested_below` found none: the regions whose sequence has L_z(x) < tested_below were tested
  /// then and are skipped. The region that answered last time is tried first (a closed loop's
  /// states move little); the answer never depends on it.
  bool AnyContaining(const Eigen::VectorXd& x, double tested_below, HullCounters* counters);

 private:
  struct OrderKey {
    bool loose;  // the unconstrained minimizer is infeasible: the bound is below the cost
    double bound;
    int index;
    bool operator<(const OrderKey& o) const {
      if (loose != o.loose) return !loose;
      if (bound != o.bound) return bound < o.bound;
      return index < o.index;
    }
  };

  bool CheapOutside(int k, const Eigen::VectorXd& x) const {
    return index_.BoxOutside(k, x) || cache_.SeparatedOutside(k, x, counters_);
  }
  bool Contains(int k, const Eigen::VectorXd& x);
  void NextStamp();
  int FirstContaining(int o, const Eigen::VectorXd& x);
  bool SeparatedSurvivors(int o, const Eigen::VectorXd& x);
  int ShiftedContaining(const SequenceQp* shifted, const Eigen::VectorXd& x);
  bool LazyMapOrder(const Eigen::VectorXd& x, int shifted_owner, int want, double below,
                    CandidateSink* sink);
  bool LazyCostOrder(const Eigen::VectorXd& x, int shifted_owner, int want, double below,
                     CandidateSink* sink);
  void SortByCost(const Eigen::VectorXd& x);
  void SortByInterval(const Eigen::VectorXd& x, int need, const SequenceQp* shifted);
  OrderKey IntervalKey(int k, const Eigen::VectorXd& x);
  double UpperByEnvelope(int k, const Eigen::VectorXd& x);

  const RegionIndex& index_;
  SequenceQpStore* store_;
  CandidateOrder order_;
  RegionCache cache_;
  HullCounters* counters_ = nullptr;  // of the current call
  Deadline deadline_;
  std::vector<int> candidates_;
  std::vector<int> regions_in_;            // Full()'s membership
  std::vector<double> bound_;              // per region (valid for this scan's candidates)
  std::vector<std::uint32_t> seen_;        // per region: stamp of the last scan that listed it
  std::vector<std::uint32_t> surv_stamp_;  // per region: stamp when it passed the box (lazy)
  std::vector<std::uint32_t> sep_stamp_;   // ... and SeparatedOutside (SeparatedSurvivors)
  std::uint32_t stamp_ = 0;
  std::vector<OrderKey> order_buf_;
  int last_any_ = -1;  // see AnyContaining
  // kInterval: per region the vertex costs, and per candidate its upper bound U_z(x).
  std::vector<Eigen::VectorXd> vertex_costs_;
  std::vector<double> upper_;
  EnvelopeWorkspace env_ws_;
};

}  // namespace modemap
