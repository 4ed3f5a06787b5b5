#include "modemap/candidate_scan.hpp"

#include <algorithm>
#include <stdexcept>

#include "hot_path.hpp"

namespace modemap {

const char* CandidateOrderName(CandidateOrder order) {
  switch (order) {
    case CandidateOrder::kMap:
      return "map";
    case CandidateOrder::kCost:
      return "cost";
    case CandidateOrder::kInterval:
      return "interval";
  }
  return "unknown";
}

CandidateOrder ParseCandidateOrder(const std::string& name) {
  if (name == "map") return CandidateOrder::kMap;
  if (name == "cost") return CandidateOrder::kCost;
  if (name == "interval") return CandidateOrder::kInterval;
  throw std::invalid_argument("unknown candidate order '" + name +
                              "' (expected 'map', 'cost' or 'interval')");
}

CandidateScan::CandidateScan(const RegionIndex& index, SequenceQpStore* store, CandidateOrder order,
                             std::vector<Eigen::VectorXd> vertex_costs)
    : index_(index),
      store_(store),
      order_(order),
      cache_(index, /*record_weights=*/order == CandidateOrder::kInterval),
      vertex_costs_(std::move(vertex_costs)) {
  const int nseq = index.size();
  candidates_.reserve(nseq);
  regions_in_.reserve(nseq);
  bound_.assign(nseq, 0.0);
  seen_.assign(nseq, 0);
  surv_stamp_.assign(nseq, 0);
  sep_stamp_.assign(nseq, 0);
  order_buf_.reserve(nseq);
  if (order == CandidateOrder::kInterval) {
    if (static_cast<int>(vertex_costs_.size()) != nseq)
      throw std::invalid_argument("CandidateScan: the interval order needs the vertex costs of " +
                                  std::to_string(nseq) + " regions, got " +
                                  std::to_string(vertex_costs_.size()));
    upper_.assign(nseq, kInf);
    int max_vertices = 1;
    for (int k = 0; k < nseq; ++k)
      max_vertices = std::max(max_vertices, static_cast<int>(index.vertices(k).rows()));
    env_ws_.Reserve(index.dim(), max_vertices);
  }
}

// The exact test of region k; kInterval: its upper bound U_z(x) from the fresh query's weights.
MODEMAP_HOT bool CandidateScan::Contains(int k, const Eigen::VectorXd& x) {
  if (!cache_.Contains(k, x, counters_)) return false;
  if (order_ == CandidateOrder::kInterval) {
    const int count = cache_.weights_count(k);
    upper_[k] = count > 0
                    ? UpperFromWeights(vertex_costs_[k], cache_.corral(k), cache_.weights(k), count)
                    : kInf;
  }
  return true;
}

MODEMAP_HOT void CandidateScan::Membership(const Eigen::VectorXd& x, std::vector<int>* out,
                                           double below, HullCounters* counters) {
  counters_ = counters;
  out->clear();
  for (int k = 0; k < index_.size(); ++k) {
    if (deadline_.Expired()) break;
    if (index_.BoxOutside(k, x)) continue;
    if (below < kInf && !(store_->stored(k)->Bound(x, below) < below)) continue;
    if (!cache_.SeparatedOutside(k, x, counters_) && Contains(k, x)) out->push_back(k);
  }
}

MODEMAP_HOT bool CandidateScan::AnyContaining(const Eigen::VectorXd& x, double tested_below,
                                              HullCounters* counters) {
  counters_ = counters;
  const int nseq = index_.size();
  auto contains = [&](int k) {
    if (index_.BoxOutside(k, x) || store_->stored(k)->Bound(x, tested_below) < tested_below ||
        cache_.SeparatedOutside(k, x, counters_) || !Contains(k, x))
      return false;
    last_any_ = k;
    return true;
  };
  if (last_any_ >= 0 && last_any_ < nseq && contains(last_any_)) return true;
  for (int k = 0; k < nseq && !deadline_.Expired(); ++k)
    if (k != last_any_ && contains(k)) return true;
  return false;
}

MODEMAP_HOT void CandidateScan::NextStamp() {
  if (++stamp_ == 0) {  // wrapped: clear the stamps
    std::fill(seen_.begin(), seen_.end(), 0u);
    std::fill(surv_stamp_.begin(), surv_stamp_.end(), 0u);
    std::fill(sep_stamp_.begin(), sep_stamp_.end(), 0u);
    stamp_ = 1;
  }
}

// The first region (map order) of the sequence owned by region o that contains x, among those
// that passed both prefilters this stamp (sep_stamp_: SeparatedSurvivors ran); -1 if none.
MODEMAP_HOT int CandidateScan::FirstContaining(int o, const Eigen::VectorXd& x) {
  for (int k : store_->regions_of(o))
    if (sep_stamp_[k] == stamp_ && Contains(k, x)) return k;
  return -1;
}

// Whether a region of the sequence owned by o that passed the box this stamp also passes
// SeparatedOutside (those get sep_stamp_).
MODEMAP_HOT bool CandidateScan::SeparatedSurvivors(int o, const Eigen::VectorXd& x) {
  bool any = false;
  for (int k : store_->regions_of(o)) {
    if (surv_stamp_[k] != stamp_) continue;
    if (sep_stamp_[k] != stamp_) {  // (else tested already, before the bound)
      if (cache_.SeparatedOutside(k, x, counters_)) continue;
      sep_stamp_[k] = stamp_;
    }
    any = true;
  }
  return any;
}

// Same for the shifted sequence (every prefilter applied here); -1 if not stored or not there.
MODEMAP_HOT int CandidateScan::ShiftedContaining(const SequenceQp* shifted,
                                                 const Eigen::VectorXd& x) {
  if (!shifted || shifted->owner_region < 0) return -1;
  for (int k : store_->regions_of(shifted->owner_region))
    if (!CheapOutside(k, x) && Contains(k, x)) return k;
  return -1;
}

MODEMAP_HOT int CandidateScan::Lazy(const Eigen::VectorXd& x, const SequenceQp* shifted, int need,
                                    bool* complete, double below, HullCounters* counters,
                                    CandidateSink* sink) {
  counters_ = counters;
  NextStamp();
  candidates_.clear();
  const int want = std::max(need, 1);
  const int shifted_owner = shifted ? shifted->owner_region : -1;
  if (need == 0 && ShiftedContaining(shifted, x) >= 0) {
    *complete = false;  // the others are not tested
    return 1;
  }
  if (order_ == CandidateOrder::kInterval) {  // every key needs its hull query: the full scan
    Full(x, below, need, shifted, counters);
    *complete = true;
    return static_cast<int>(candidates_.size());
  }
  const bool stopped = order_ == CandidateOrder::kMap
                           ? LazyMapOrder(x, shifted_owner, want, below, sink)
                           : LazyCostOrder(x, shifted_owner, want, below, sink);
  int found_shifted = 0;
  if (!stopped && need > 0) found_shifted = ShiftedContaining(shifted, x) >= 0 ? 1 : 0;
  *complete = !stopped;
  return static_cast<int>(candidates_.size()) + found_shifted;
}

// kMap: the regions in map order until `want` candidates are found. Returns whether it stopped.
MODEMAP_HOT bool CandidateScan::LazyMapOrder(const Eigen::VectorXd& x, int shifted_owner, int want,
                                             double below, CandidateSink* sink) {
  bool stopped = false;
  for (int k = 0; k < index_.size() && !stopped && !deadline_.Expired(); ++k) {
    const int o = store_->owner(k);
    if (o == shifted_owner || seen_[o] == stamp_) continue;
    if (index_.BoxOutside(k, x)) continue;
    const double lo = store_->stored(k)->Bound(x);
    if (!(lo < below) || cache_.SeparatedOutside(k, x, counters_) || !Contains(k, x)) continue;
    seen_[o] = stamp_;
    candidates_.push_back(k);
    bound_[k] = lo;
    if (sink) sink->OnFinal();
    stopped = static_cast<int>(candidates_.size()) >= want;
  }
  return stopped;
}

// kCost: the box of every region; the bound of every sequence with a survivor; then sequence by
// sequence in the order (tight, bound) the other prefilters and the exact tests, a group of an
// exactly equal bound at once. Returns whether it stopped.
MODEMAP_HOT bool CandidateScan::LazyCostOrder(const Eigen::VectorXd& x, int shifted_owner, int want,
                                              double below, CandidateSink* sink) {
  order_buf_.clear();
  // Without a bound (tau = 0) every cut of a bound is evaluated: the separators, cheaper, go
  // first then (with one, the bound's J_z(x) >= below skips the cuts: the bound first).
  const bool separated_first = !(below < kInf);
  for (int k = 0; k < index_.size(); ++k) {
    const int o = store_->owner(k);
    if (o == shifted_owner || index_.BoxOutside(k, x)) continue;
    if (separated_first && cache_.SeparatedOutside(k, x, counters_)) continue;
    surv_stamp_[k] = stamp_;
    if (separated_first) sep_stamp_[k] = stamp_;
    if (seen_[o] == stamp_) continue;
    seen_[o] = stamp_;
    const double lo = store_->stored(k)->Bound(x, below);  // (the cuts only where J_z < below)
    if (lo < below) order_buf_.push_back(OrderKey{false, lo, o});
  }
  std::sort(order_buf_.begin(), order_buf_.end());  // by bound (all loose = false here)
  // Pass 1 the tight sequences, pass 2 (only if pass 1 did not stop) the loose ones, each by
  // bound: the order (tight, bound). Tightness (O(rows n)) is computed in pass 1 in bound
  // order, only until the scan stops. A group of an exactly equal bound is tested whole and
  // sorted by first region, as the full order does.
  const double tol = index_.tol();
  const std::size_t nk = order_buf_.size();
  bool stopped = false;
  for (int pass = 0; pass < 2 && !stopped; ++pass) {
    for (std::size_t i = 0; i < nk && !stopped && !deadline_.Expired();) {
      std::size_t j = i + 1;
      while (j < nk && order_buf_[j].bound == order_buf_[i].bound) ++j;
      const std::size_t group = candidates_.size();
      for (std::size_t g = i; g < j; ++g) {
        OrderKey& key = order_buf_[g];
        if (pass == 0) {
          // (a sequence whose regions the separators rule out needs no tightness test; it
          // stays loose = false, so pass 2 skips it too)
          if (!SeparatedSurvivors(key.index, x)) continue;
          key.loose = !store_->stored(key.index)->Tight(x, tol);
        }
        if (key.loose != (pass == 1)) continue;
        const int k = FirstContaining(key.index, x);
        if (k < 0) continue;
        candidates_.push_back(k);
        bound_[k] = key.bound;
      }
      if (candidates_.size() - group > 1) std::sort(candidates_.begin() + group, candidates_.end());
      if (sink) sink->OnFinal();  // the group is final
      stopped = static_cast<int>(candidates_.size()) >= want;
      i = j;
    }
  }
  return stopped;
}

MODEMAP_HOT void CandidateScan::Full(const Eigen::VectorXd& x, double below, int need,
                                     const SequenceQp* shifted, HullCounters* counters) {
  Membership(x, &regions_in_, below, counters);
  NextStamp();
  candidates_.clear();
  for (int k : regions_in_) {
    const int o = store_->owner(k);
    if (seen_[o] == stamp_) continue;  // an earlier region of this sequence contains x
    seen_[o] = stamp_;
    candidates_.push_back(k);
    bound_[k] = store_->stored(k)->Bound(x);
  }
  if (candidates_.size() < 2) return;
  if (order_ == CandidateOrder::kCost) SortByCost(x);
  if (order_ == CandidateOrder::kInterval) SortByInterval(x, need, shifted);
}

// kCost: the tight candidates (J_z(x) is their cost) first, each group by bound, ties by index.
MODEMAP_HOT void CandidateScan::SortByCost(const Eigen::VectorXd& x) {
  order_buf_.clear();
  for (int k : candidates_)
    order_buf_.push_back(OrderKey{!store_->stored(k)->Tight(x, index_.tol()), bound_[k], k});
  std::sort(order_buf_.begin(), order_buf_.end());
  for (std::size_t i = 0; i < order_buf_.size(); ++i) candidates_[i] = order_buf_[i].index;
}

MODEMAP_HOT void CandidateScan::SortByInterval(const Eigen::VectorXd& x, int need,
                                               const SequenceQp* shifted) {
  int others = 0;
  for (int k : candidates_) others += store_->stored(k) != shifted;
  if (others > need)
    for (int k : candidates_)
      if (cache_.weights_count(k) > 0) upper_[k] = UpperByEnvelope(k, x);
  order_buf_.clear();
  for (int k : candidates_) order_buf_.push_back(IntervalKey(k, x));
  std::sort(order_buf_.begin(), order_buf_.end());
  for (std::size_t i = 0; i < order_buf_.size(); ++i) candidates_[i] = order_buf_[i].index;
}

// kInterval's key of candidate region k: the cost lies in [L_z(x), U_z(x)]; by the geometric
// mean IntervalMidpoint(L_z(x), U_z(x)), or J_z(x), the cost itself, when the unconstrained
// minimizer is feasible; without a finite U_z(x) (OrderKey::loose): after the others, by L_z(x).
MODEMAP_HOT CandidateScan::OrderKey CandidateScan::IntervalKey(int k, const Eigen::VectorXd& x) {
  const double lo = bound_[k];
  if (store_->stored(k)->Tight(x, index_.tol())) return OrderKey{false, lo, k};
  if (std::isfinite(upper_[k])) return OrderKey{false, IntervalMidpoint(lo, upper_[k]), k};
  return OrderKey{true, lo, k};
}

// The tightest upper bound, the convex envelope of the vertex costs at x (a simplex from the
// kept corral, convex_envelope.hpp).
MODEMAP_HOT double CandidateScan::UpperByEnvelope(int k, const Eigen::VectorXd& x) {
  return ConvexEnvelopeAt(index_.vertices(k), vertex_costs_[k], x, cache_.corral(k),
                          cache_.weights(k), cache_.weights_count(k),
                          kEnvelopePivotsPerRow * (index_.dim() + 1), env_ws_);
}

}  // namespace modemap
