// The prepared QPs of the controller: one solver workspace per distinct stored mode sequence,
// the shifts of the stored sequences prepared at load within a memory budget, and a FIFO cache
// of shifted sequences condensed on first use; found by a hash index on the sequence.
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <memory>
#include <new>
#include <string>
#include <unordered_map>
#include <vector>

#include "modemap/map_file.hpp"
#include "modemap/qp_solver.hpp"
#include "modemap/sequence_bound.hpp"

namespace modemap {

/// A prepared QP: the solver workspace of one sequence and the bound of its cost.
struct SequenceQp {
  std::unique_ptr<QpWorkspace> ws;
  /// A stored sequence's first region in map order; -1: not a stored sequence (a shift).
  int owner_region = -1;
  SequenceBound bound;  // dual cuts only for stored sequences (SequenceQpStore::BuildBounds)
  /// What the QP holds: its CondensedQp and workspace (QpWorkspace::bytes), without the cuts.
  double bytes = 0.0;

  const std::vector<int>& z() const { return ws->qp().z; }
  /// L_z(x) (SequenceBound::Evaluate).
  double Bound(const Eigen::VectorXd& x,
               double below = std::numeric_limits<double>::infinity()) const {
    return bound.Evaluate(ws->qp(), x, below);
  }
  /// The unconstrained minimizer is feasible at x (SequenceBound::Tight).
  bool Tight(const Eigen::VectorXd& x, double tol) { return bound.Tight(ws->qp(), x, tol); }
};

/// An allocation failure at load, with what was being done (Python: MemoryError).
class OutOfMemoryError : public std::bad_alloc {
 public:
  explicit OutOfMemoryError(std::string what) : what_(std::move(what)) {}
  const char* what() const noexcept override { return what_.c_str(); }

 private:
  std::string what_;
};

/// Settings of the store (the controller's, ControllerSettings).
struct SequenceQpStoreSettings {
  QpBackend backend = QpBackend::kDaqp;
  QpSettings qp;
  /// Prepare the QPs of shift^k(z), k = 1..N, of every stored z (breadth first) while the
  /// estimated memory stays under workspace_memory_mb.
  bool prepare_shifts = true;
  double workspace_memory_mb = 128.0;  // (ControllerSettings::kDefaultWorkspaceMemoryMb)
  /// Bytes the rest of the load will keep (the controller's bound of them): the shifts are
  /// prepared while the prepared QPs + these stay within workspace_memory_mb.
  double reserved_bytes = 0.0;
  /// Shifted sequences condensed on demand kept (FIFO eviction); >= 1.
  int cache_size = 256;
};

class SequenceQpStore {
 public:
  /// Condenses and sets up the QP of every distinct stored sequence (regions of one sequence
  /// share it) and, with prepare_shifts, of their shifts; reserves the cache.
  /// @throws std::runtime_error if a solver setup fails.
  SequenceQpStore(const ModeSequenceMap& map, const SequenceQpStoreSettings& settings);

  /// The QP of region k's sequence.
  SequenceQp* stored(int k) const { return stored_[k]; }
  /// The first region (map order) of region k's sequence.
  int owner(int k) const { return owner_[k]; }
  /// The regions of the sequence whose first region is `owner`, in map order (empty for a
  /// region that is not a first one).
  const std::vector<int>& regions_of(int owner) const { return regions_of_[owner]; }
  int regions() const { return static_cast<int>(stored_.size()); }

  /// The prepared QP of sequence z (N entries), or nullptr. Never allocates.
  SequenceQp* Find(const int* z) const;
  /// The QP of z, condensed and cached when unknown (allocates only then; counted in
  /// *condensed_online). @throws std::runtime_error if that setup fails.
  SequenceQp* Lookup(const int* z, std::int64_t* condensed_online);

  /// At load: the dual cuts of every stored sequence (BuildSequenceBound) and, with
  /// `vertex_costs`, the QP cost at each stored vertex of each region ((*vertex_costs)[k]), on
  /// `threads` threads (a sequence's regions on one thread: a function of the map and the QP
  /// settings only). @throws what BuildSequenceBound throws.
  void BuildBounds(int threads, std::vector<Eigen::VectorXd>* vertex_costs);

  /// The testing hook (QpSettings::force_failure) on every workspace, present and future.
  void SetForceFailure(bool on);

  int prepared() const { return static_cast<int>(owned_.size() + cache_.size()); }
  int distinct() const { return distinct_; }
  /// Bytes held by the prepared QPs (SequenceQp::bytes), their cuts, the hash index and the
  /// per-region tables.
  double workspace_bytes() const { return workspace_bytes_ + IndexBytes(); }
  /// The QP solves and dual cuts of BuildBounds.
  const SequenceBoundWork& load_work() const { return load_work_; }
  /// An upper bound of the bytes Prepare keeps for sequence z (the budget's test).
  double EstimateBytes(const int* z) const;
  int shifts_not_prepared() const { return shifts_not_prepared_; }

 private:
  double IndexBytes() const;
  std::unique_ptr<SequenceQp> Prepare(const std::vector<int>& z) const;
  void AddIndex(SequenceQp* p);
  void RemoveIndex(SequenceQp* p);
  void PrepareShifts();

  const ModeSequenceMap& map_;
  SequenceQpStoreSettings settings_;
  int N_;
  std::vector<std::unique_ptr<SequenceQp>> owned_;  // stored sequences, then prepared shifts
  std::vector<SequenceQp*> stored_;                 // per region
  std::vector<int> owner_;                          // per region
  std::vector<std::vector<int>> regions_of_;        // per owner region
  std::vector<std::unique_ptr<SequenceQp>> cache_;  // condensed online, FIFO
  int cache_next_ = 0;
  std::unordered_multimap<std::uint64_t, SequenceQp*> index_;
  int distinct_ = 0;
  double workspace_bytes_ = 0.0;
  int shifts_not_prepared_ = 0;
  SequenceBoundWork load_work_;
};

}  // namespace modemap
