#include "modemap/sequence_qp_store.hpp"

#include <algorithm>
#include <exception>
#include <mutex>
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
      owned_.push_back(Prepare(map.sequences[k].modes));
      workspace_bytes_ += EstimateBytes(map.sequences[k].modes.data());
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
  if (settings_.prepare_shifts) PrepareShifts();
  cache_.reserve(settings_.cache_size);
}

// Breadth first: shift^1 of every stored sequence, then shift^2, ... within the budget.
void SequenceQpStore::PrepareShifts() {
  const double budget = settings_.workspace_memory_mb * 1e6;
  std::vector<int> z(N_);
  const std::size_t distinct = owned_.size();
  for (int step = 1; step <= N_; ++step) {
    for (std::size_t k = 0; k < distinct; ++k) {
      ShiftSequence(owned_[k]->z().data(), N_, step, z.data());
      if (Find(z.data())) continue;
      const double bytes = EstimateBytes(z.data());
      if (workspace_bytes_ + bytes > budget) {
        ++shifts_not_prepared_;
        continue;
      }
      owned_.push_back(Prepare(z));
      AddIndex(owned_.back().get());
      workspace_bytes_ += bytes;
    }
  }
}

// Estimated memory of the prepared QP of z: condensed matrices (G, E, T, H, F, ...), the
// solver's copies (DAQP: M = G R^-1, bounds, factors; OSQP: the KKT system, about twice).
double SequenceQpStore::EstimateBytes(const int* z) const {
  const int n = map_.n, m = map_.m;
  double rows = map_.terminal_set.rows(), nu = static_cast<double>(N_) * m;
  for (int t = 0; t < N_; ++t) rows += map_.modes[z[t]].domain.rows();
  double doubles =
      2.0 * rows * nu + 2.0 * rows * n + 3.0 * nu * nu + 2.0 * nu * n + 8.0 * rows + n * n;
  if (settings_.backend == QpBackend::kOsqp) doubles *= 2.0;
  return 8.0 * doubles + 1024.0;
}

std::unique_ptr<SequenceQp> SequenceQpStore::Prepare(const std::vector<int>& z) const {
  auto qp = std::make_shared<CondensedQp>(Condense(map_, z));
  auto p = std::make_unique<SequenceQp>();
  p->ws = MakeQpWorkspace(settings_.backend, std::move(qp), settings_.qp);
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
  workspace_bytes_ += EstimateBytes(z);
  auto p = Prepare(std::vector<int>(z, z + N_));
  if (static_cast<int>(cache_.size()) < settings_.cache_size) {
    cache_.push_back(std::move(p));
    AddIndex(cache_.back().get());
    return cache_.back().get();
  }
  RemoveIndex(cache_[cache_next_].get());
  workspace_bytes_ -= EstimateBytes(cache_[cache_next_]->z().data());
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
  auto work = [&](int t) {
    try {
      std::vector<const Eigen::MatrixXd*> vertices;
      std::vector<Eigen::VectorXd> costs;
      for (int o = t; o < nseq; o += threads) {
        if (owner_[o] != o) continue;  // o is not the first region of its sequence
        vertices.clear();
        for (int k : regions_of_[o]) vertices.push_back(&map_.sequences[k].vertices);
        BuildSequenceBound(stored_[o]->ws->shared_qp(), vertices, settings_.qp, &stored_[o]->bound,
                           vertex_costs ? &costs : nullptr);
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
}

void SequenceQpStore::SetForceFailure(bool on) {
  settings_.qp.force_failure = on;
  for (auto& p : owned_) p->ws->set_force_failure(on);
  for (auto& p : cache_) p->ws->set_force_failure(on);
}

}  // namespace modemap
