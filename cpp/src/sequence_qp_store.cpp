#include "modemap/sequence_qp_store.hpp"

#include <algorithm>
#include <exception>
#include <mutex>
#include <new>
#include <string>
#include <thread>

#include "hot_path.hpp"
#include "modemap/condensing.hpp"
#include "modemap/plan.hpp"

namespace modemap {
namespace {

std::uint64_t HashSequence(const int* z, int n) {
  std::uint64_t h = 1469598103934665603ull;  // FNV-1a
  for (int i = 0; i < n; ++i) {
    h ^= static_cast<std::uint32_t>(z[i]);
    h *= 1099511628211ull;
  }
  return h;
}

}  // namespace

SequenceQpStore::SequenceQpStore(const ModeSequenceMap& map,
                                 const SequenceQpStoreSettings& settings)
    : map_(map), settings_(settings), N_(map.horizon) {
  const int nseq = static_cast<int>(map.sequences.size());
  stored_.assign(nseq, nullptr);
  owner_.assign(nseq, 0);
  std::unordered_map<const SequenceQp*, int> first_region;
  for (int k = 0; k < nseq; ++k) {
    SequenceQp* p = Find(map.sequences[k].modes.data());
    if (!p) {
      try {
        owned_.push_back(Prepare(map.sequences[k].modes));
      } catch (const std::bad_alloc&) {
        throw OutOfMemoryError("out of memory preparing the QP of stored sequence " +
                               std::to_string(k + 1) + " of " + std::to_string(nseq) + " (" +
                               std::to_string(owned_.size()) + " QPs prepared, " +
                               std::to_string(workspace_bytes_ / 1e6) + " MB)");
      }
      workspace_bytes_ += owned_.back()->bytes;
      p = owned_.back().get();
      AddIndex(p);
      first_region[p] = k;
    }
    stored_[k] = p;
    owner_[k] = first_region[p];
    p->owner_region = owner_[k];
  }
  distinct_ = static_cast<int>(owned_.size());
  regions_of_.assign(nseq, {});
  for (int k = 0; k < nseq; ++k) regions_of_[owner_[k]].push_back(k);
  // The per-region tables and the hash index (~4 words a node).
  workspace_bytes_ += static_cast<double>(nseq) *
                          (sizeof(SequenceQp*) + 2 * sizeof(int) + sizeof(std::vector<int>)) +
                      static_cast<double>(settings_.cache_size) * sizeof(void*);
  if (settings_.prepare_shifts) {
    try {
      PrepareShifts();
    } catch (const std::bad_alloc&) {
      throw OutOfMemoryError("out of memory preparing the shifted sequences' QPs (" +
                             std::to_string(owned_.size()) + " QPs prepared, " +
                             std::to_string(workspace_bytes_ / 1e6) + " MB)");
    }
  }
  cache_.reserve(settings_.cache_size);
}

double SequenceQpStore::IndexBytes() const { return 48.0 * static_cast<double>(index_.size()); }

// Breadth first: shift^1 of every stored sequence, then shift^2, ... within the budget.
void SequenceQpStore::PrepareShifts() {
  const double budget = settings_.workspace_memory_mb * 1e6;
  std::vector<int> z(N_);
  const std::size_t distinct = owned_.size();
  for (int step = 1; step <= N_; ++step) {
    for (std::size_t k = 0; k < distinct; ++k) {
      ShiftSequence(owned_[k]->z().data(), N_, step, z.data());
      if (Find(z.data())) continue;
      // EstimateBytes bounds what Prepare keeps: the budget bounds the allocation.
      if (workspace_bytes_ + settings_.reserved_bytes + EstimateBytes(z.data()) + 48.0 > budget) {
        ++shifts_not_prepared_;
        continue;
      }
      owned_.push_back(Prepare(z));
      AddIndex(owned_.back().get());
      workspace_bytes_ += owned_.back()->bytes + 48.0;
    }
  }
}

// An upper bound of what Prepare keeps for z (SequenceQp::bytes): DAQP: the CondensedQp without
// G, E and H (F, K: Nm x 2n; T: rows x n; vectors), the workspace (L: Nm x Nm; DAQP's M:
// rows x Nm before compaction, its O(Nm^2 / 2 + rows) arrays; ours O(Nm + rows)). OSQP: the
// whole CondensedQp, the polish data (L^-1 G', Nm x rows; 3 Nm x Nm) and OSQP's own (its
// estimate, OsqpWorkspace::bytes).
double SequenceQpStore::EstimateBytes(const int* z) const {
  const double n = map_.n, nu = static_cast<double>(N_) * map_.m;
  double rows = map_.terminal_set.rows();
  for (int t = 0; t < N_; ++t) rows += map_.modes[z[t]].domain.rows();
  double doubles =
      rows * nu + rows * n + 1.5 * nu * nu + 3.0 * nu * n + 3.0 * n * n + 16.0 * rows + 16.0 * nu;
  if (settings_.backend == QpBackend::kOsqp) {
    const double nnz = rows * nu + nu * nu;  // dense upper bound of P and A
    doubles = 2.0 * rows * nu + 2.0 * rows * n + 4.0 * nu * nu + 3.0 * nu * n + 3.0 * n * n +
              (2.0 * (5.0 * nnz + 3.0 * rows) + 20.0 * (nu + rows)) + 16.0 * rows + 16.0 * nu;
  }
  return 8.0 * doubles + 4096.0;
}

std::unique_ptr<SequenceQp> SequenceQpStore::Prepare(const std::vector<int>& z) const {
  auto qp = std::make_shared<CondensedQp>(Condense(map_, z));
  auto p = std::make_unique<SequenceQp>();
  p->ws = MakeQpWorkspace(settings_.backend, qp, settings_.qp);
  if (settings_.backend == QpBackend::kDaqp) {
    // The DAQP workspace solves from its own LDP rows and Cholesky factor (qp_daqp.cpp): G, E
    // and H are not read again by it, the bounds (S, s, r, T, t) or the controller.
    qp->G.resize(0, 0);
    qp->E.resize(0, 0);
    qp->H.resize(0, 0);
  }
  p->bytes = static_cast<double>(sizeof(SequenceQp) + qp->bytes() + p->ws->bytes());
  return p;
}

MODEMAP_HOT SequenceQp* SequenceQpStore::Find(const int* z) const {
  auto range = index_.equal_range(HashSequence(z, N_));
  for (auto it = range.first; it != range.second; ++it) {
    if (std::equal(z, z + N_, it->second->z().begin())) return it->second;
  }
  return nullptr;
}

void SequenceQpStore::AddIndex(SequenceQp* p) {
  index_.emplace(HashSequence(p->z().data(), N_), p);
}

void SequenceQpStore::RemoveIndex(SequenceQp* p) {
  auto range = index_.equal_range(HashSequence(p->z().data(), N_));
  for (auto it = range.first; it != range.second; ++it) {
    if (it->second == p) {
      index_.erase(it);
      return;
    }
  }
}

MODEMAP_HOT SequenceQp* SequenceQpStore::Lookup(const int* z, std::int64_t* condensed_online) {
  if (SequenceQp* p = Find(z)) return p;
  ++*condensed_online;
  auto p = Prepare(std::vector<int>(z, z + N_));
  workspace_bytes_ += p->bytes;
  if (static_cast<int>(cache_.size()) < settings_.cache_size) {
    cache_.push_back(std::move(p));
    AddIndex(cache_.back().get());
    return cache_.back().get();
  }
  RemoveIndex(cache_[cache_next_].get());
  workspace_bytes_ -= cache_[cache_next_]->bytes;
  cache_[cache_next_] = std::move(p);
  SequenceQp* out = cache_[cache_next_].get();
  AddIndex(out);
  cache_next_ = (cache_next_ + 1) % settings_.cache_size;
  return out;
}

void SequenceQpStore::BuildBounds(int threads, std::vector<Eigen::VectorXd>* vertex_costs) {
  const int nseq = regions();
  if (vertex_costs) vertex_costs->assign(nseq, Eigen::VectorXd());
  std::exception_ptr error;
  std::mutex error_mu;
  std::vector<SequenceBoundWork> done(threads);
  auto work = [&](int t) {
    try {
      std::vector<const Eigen::MatrixXd*> vertices;
      std::vector<Eigen::VectorXd> costs;
      for (int o = t; o < nseq; o += threads) {
        if (owner_[o] != o) continue;  // o is not the first region of its sequence
        vertices.clear();
        for (int k : regions_of_[o]) vertices.push_back(&map_.sequences[k].vertices);
        SequenceQp* p = stored_[o];
        try {
          if (settings_.backend == QpBackend::kDaqp) {  // its own workspace (reset after)
            BuildSequenceBound(p->ws.get(), vertices, &p->bound, vertex_costs ? &costs : nullptr,
                               &done[t]);
          } else {  // OSQP: a DAQP workspace for the multipliers (G is kept for OSQP)
            BuildSequenceBound(p->ws->shared_qp(), vertices, settings_.qp, &p->bound,
                               vertex_costs ? &costs : nullptr, &done[t]);
          }
        } catch (const std::bad_alloc&) {
          throw OutOfMemoryError("out of memory computing the bounds of stored sequence " +
                                 std::to_string(o + 1));
        }
        if (vertex_costs)
          for (std::size_t r = 0; r < regions_of_[o].size(); ++r)
            (*vertex_costs)[regions_of_[o][r]] = std::move(costs[r]);
      }
    } catch (...) {
      std::lock_guard<std::mutex> lock(error_mu);
      if (!error) error = std::current_exception();
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work, t);
  work(0);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
  for (const SequenceBoundWork& d : done) {
    load_work_.qp_solves += d.qp_solves;
    load_work_.cuts += d.cuts;
  }
  for (const auto& p : owned_) workspace_bytes_ += static_cast<double>(p->bound.bytes());
}

void SequenceQpStore::SetForceFailure(bool on) {
  settings_.qp.force_failure = on;
  for (auto& p : owned_) p->ws->set_force_failure(on);
  for (auto& p : cache_) p->ws->set_force_failure(on);
}

}  // namespace modemap
