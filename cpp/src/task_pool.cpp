#include "modemap/task_pool.hpp"

#include <algorithm>

#include "hot_path.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define MODEMAP_PAUSE() _mm_pause()
#else
#define MODEMAP_PAUSE() std::this_thread::yield()
#endif

namespace modemap {
namespace {

double Seconds(TaskPool::Clock::duration d) { return std::chrono::duration<double>(d).count(); }

}  // namespace

TaskPool::TaskPool(int threads, double worker_spin_s, bool bound_pruning, int capacity)
    : threads_(threads), worker_spin_s_(worker_spin_s), bound_pruning_(bound_pruning) {
  task_qp_.assign(capacity, nullptr);
  task_index_.assign(capacity, 0);
  task_status_.assign(capacity, QpStatus::kNotSolved);
  task_cost_.assign(capacity, std::numeric_limits<double>::infinity());
  task_time_.assign(capacity, 0.0);
  task_bound_.assign(capacity, 0.0);
  task_pruned_.assign(capacity, 0);
  task_done_.reset(new std::atomic<std::uint32_t>[capacity]);
  for (int i = 0; i < capacity; ++i) task_done_[i].store(0);
  for (int t = 1; t < threads; ++t) workers_.emplace_back([this] { WorkerLoop(); });
}

TaskPool::~TaskPool() {
  stop_.store(true);
  { std::lock_guard<std::mutex> lock(mu_); }
  cv_.notify_all();
  for (auto& t : workers_) t.join();
}

MODEMAP_HOT void TaskPool::NewStep(const Eigen::VectorXd* x, Clock::time_point start,
                                   double budget_s) {
  x_ = x;
  step_start_ = start;
  budget_s_ = budget_s;
  n_tasks_ = 0;
  first_task_ = 0;
}

MODEMAP_HOT void TaskPool::RunFirst(SequenceQp* qp, double bound) {
  task_qp_[0] = qp;
  task_index_[0] = -1;
  task_bound_[0] = bound;
  PruneScan scan;
  RunTaskBody(0, &scan);
  first_task_ = 1;
}

MODEMAP_HOT void TaskPool::BeginList(SequenceQp* shifted, int limit) {
  n_tasks_ = 0;
  if (shifted) {
    if (first_task_ == 0) {
      task_qp_[0] = shifted;
      task_index_[0] = -1;
      task_bound_[0] = shifted->Bound(*x_);
    }
    ++n_tasks_;
  }
  limit_ = limit;
}

// Task i may be skipped when its bound is >= the cheapest cost of tasks 0 .. i - threads (a
// fixed set, so the decision does not depend on timing): waits until they are finished.
MODEMAP_HOT bool TaskPool::Pruned(int i, PruneScan* scan) {
  if (!bound_pruning_) return false;
  const int upto = i - threads_;
  for (; scan->next <= upto; ++scan->next) {
    const int j = scan->next;
    // Spin, yielding now and then: on a shared machine the thread finishing task j may be
    // preempted, and a pure spin would hold its core.
    for (int spins = 1; task_done_[j].load(std::memory_order_acquire) != run_token_; ++spins) {
      MODEMAP_PAUSE();
      if (spins % 256 == 0) std::this_thread::yield();
    }
    scan->best = std::min(scan->best, task_cost_[j]);
  }
  const double best = scan->best;
  return std::isfinite(best) && task_bound_[i] >= PruneThreshold(best);
}

// Runs task i (claimed by this thread).
MODEMAP_HOT void TaskPool::RunTask(int i, PruneScan* scan) {
  RunTaskBody(i, scan);
  task_done_[i].store(run_token_, std::memory_order_release);
}

MODEMAP_HOT void TaskPool::RunTaskBody(int i, PruneScan* scan) {
  task_pruned_[i] = 0;
  if (Pruned(i, scan)) {
    task_pruned_[i] = 1;
    task_status_[i] = QpStatus::kNotSolved;
    task_cost_[i] = std::numeric_limits<double>::infinity();
    task_time_[i] = 0.0;
    return;
  }
  auto t0 = Clock::now();
  if (budget_s_ > 0.0 && Seconds(t0 - step_start_) > budget_s_) {
    task_status_[i] = QpStatus::kNotSolved;
    task_cost_[i] = std::numeric_limits<double>::infinity();
    task_time_[i] = 0.0;
    return;
  }
  QpWorkspace* ws = task_qp_[i]->ws.get();
  const double limit =
      budget_s_ > 0.0 ? std::max(1e-6, budget_s_ - Seconds(t0 - step_start_)) : 0.0;
  const QpStatus st = ws->Solve(*x_, limit);
  task_status_[i] = st;
  task_cost_[i] = st == QpStatus::kSolved ? ws->cost() : std::numeric_limits<double>::infinity();
  task_time_[i] = Seconds(Clock::now() - t0);
}

// Claims and runs tasks of generation `gen` until none is left.
MODEMAP_HOT void TaskPool::Drain(std::uint32_t gen) {
  PruneScan scan;
  std::uint64_t v = claim_.load(std::memory_order_acquire);
  for (unsigned waits = 0;;) {
    if (static_cast<std::uint32_t>(v >> 32) != gen) return;
    std::uint32_t idx = static_cast<std::uint32_t>(v);
    if (idx >= static_cast<std::uint32_t>(published_tasks_.load(std::memory_order_acquire))) {
      // Overlapped membership: more tasks may come until the scan ends (the caller drains
      // whatever is left after it, so returning early loses nothing).
      if (!publishing_.load(std::memory_order_acquire)) return;
      // Yield now and then: with fewer free cores than threads the scan needs this one.
      MODEMAP_PAUSE();
      if (++waits % 256 == 0) std::this_thread::yield();
      v = claim_.load(std::memory_order_acquire);
      continue;
    }
    if (claim_.compare_exchange_weak(v, v + 1, std::memory_order_acq_rel)) {
      RunTask(static_cast<int>(idx), &scan);
      done_.fetch_add(1, std::memory_order_release);
      v = claim_.load(std::memory_order_acquire);
    }
  }
}

void TaskPool::WorkerLoop() {
  std::uint32_t seen_gen = 0;
  const auto spin =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(worker_spin_s_));
  while (!stop_.load(std::memory_order_acquire)) {
    std::uint64_t v = claim_.load(std::memory_order_acquire);
    std::uint32_t gen = static_cast<std::uint32_t>(v >> 32);
    if (gen != seen_gen) {
      seen_gen = gen;
      Drain(gen);
      continue;
    }
    auto spin_start = Clock::now();
    bool changed = false;
    std::uint32_t seen_wake = wake_.load(std::memory_order_acquire);
    while (Clock::now() - spin_start < spin) {
      for (int k = 0; k < 64; ++k) MODEMAP_PAUSE();
      if (static_cast<std::uint32_t>(claim_.load(std::memory_order_acquire) >> 32) != seen_gen ||
          stop_.load(std::memory_order_acquire)) {
        changed = true;
        break;
      }
      // A Wake() while spinning restarts the spin.
      std::uint32_t w = wake_.load(std::memory_order_acquire);
      if (w != seen_wake) {
        seen_wake = w;
        spin_start = Clock::now();
      }
    }
    if (changed) continue;
    std::unique_lock<std::mutex> lock(mu_);
    sleepers_.fetch_add(1);
    cv_.wait(lock, [&] {
      return stop_.load() || static_cast<std::uint32_t>(claim_.load() >> 32) != seen_gen ||
             wake_.load() != seen_wake;
    });
    sleepers_.fetch_sub(1);
  }
}

MODEMAP_HOT void TaskPool::Wake() {
  if (workers_.empty()) return;
  wake_.fetch_add(1, std::memory_order_seq_cst);
  if (sleepers_.load() > 0) {
    { std::lock_guard<std::mutex> lock(mu_); }
    cv_.notify_all();
  }
}

MODEMAP_HOT void TaskPool::Run() {
  if (n_tasks_ <= first_task_) return;
  NextRunToken();
  if (n_tasks_ - first_task_ == 1 || workers_.empty()) {
    // One QP (the common case once a plan exists): waking a worker would only add latency.
    PruneScan scan;
    for (int i = first_task_; i < n_tasks_; ++i) RunTask(i, &scan);
    return;
  }
  StartTasks(/*more_to_come=*/false);
  Finish();
}

MODEMAP_HOT void TaskPool::Start() {
  NextRunToken();
  StartTasks(/*more_to_come=*/true);
}

// A new run_token_ (task_done_[i] == run_token_: task i of this run is finished); the tasks
// before first_task_ count as finished.
MODEMAP_HOT void TaskPool::NextRunToken() {
  ++run_token_;
  if (run_token_ == 0) {
    for (int i = 0; i < static_cast<int>(task_pruned_.size()); ++i) task_done_[i].store(0);
    run_token_ = 1;
  }
  for (int i = 0; i < first_task_; ++i) task_done_[i].store(run_token_, std::memory_order_release);
}

// Publishes tasks [first_task_, n_tasks_) to the workers as a new generation; with
// `more_to_come` (overlapped membership) they wait for Publish() to add more until Finish().
MODEMAP_HOT void TaskPool::StartTasks(bool more_to_come) {
  done_.store(first_task_, std::memory_order_relaxed);
  published_tasks_.store(n_tasks_, std::memory_order_relaxed);
  publishing_.store(more_to_come, std::memory_order_relaxed);
  ++generation_;
  // seq_cst: ordered before the read of `sleepers_` (a worker between its check and its wait
  // then sees the new generation).
  claim_.store(
      (static_cast<std::uint64_t>(generation_) << 32) | static_cast<std::uint32_t>(first_task_),
      std::memory_order_seq_cst);
  if (!workers_.empty() && sleepers_.load() > 0) {
    { std::lock_guard<std::mutex> lock(mu_); }
    cv_.notify_all();
  }
}

// Ends the publishing, runs what is left on the calling thread too and waits for every task.
MODEMAP_HOT void TaskPool::Finish() {
  publishing_.store(false, std::memory_order_release);
  Drain(generation_);
  // Every task is claimed (Drain returned): close the generation so that no late worker can
  // claim against the next step's task count, then wait for the claimed tasks.
  claim_.store((static_cast<std::uint64_t>(generation_) << 32) | 0xFFFFFFFFull,
               std::memory_order_release);
  while (done_.load(std::memory_order_acquire) < n_tasks_) MODEMAP_PAUSE();
}

}  // namespace modemap
