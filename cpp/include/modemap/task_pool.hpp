// The QPs of one controller step (the task list) and the persistent worker pool that solves
// them: the calling thread and threads - 1 workers claim tasks in list order; bound pruning
// skips a task whose bound is >= the cheapest cost of tasks 0 .. i - threads (a fixed set: which
// tasks are pruned is a function of the input, not of timing); with overlapped membership the
// list grows (Publish) while the workers run. Sized at construction: nothing allocates after.
#pragma once

#include <Eigen/Dense>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "modemap/qp_solver.hpp"
#include "modemap/sequence_qp_store.hpp"

namespace modemap {

/// Bound pruning skips a task when bound >= best + kPruneMargin * (1 + |best|): rounding of the
/// bound or of a solver's cost cannot turn a near-tie into a different choice.
constexpr double kPruneMargin = 1e-9;

/// Bound pruning and shifted first: a task whose bound is >= this can neither win nor tie
/// against a solved task of cost `best`.
inline double PruneThreshold(double best) { return best + kPruneMargin * (1.0 + std::abs(best)); }

class TaskPool {
 public:
  using Clock = std::chrono::steady_clock;

  /// `threads` - 1 workers (they spin `worker_spin_s` after their last task, then sleep);
  /// room for `capacity` tasks; with `bound_pruning` the pruning above.
  TaskPool(int threads, double worker_spin_s, bool bound_pruning, int capacity);
  ~TaskPool();
  TaskPool(const TaskPool&) = delete;
  TaskPool& operator=(const TaskPool&) = delete;

  bool has_workers() const { return !workers_.empty(); }

  /// A new step: the QPs solve at *x (kept by pointer), no new QP starts `budget_s` (> 0) after
  /// `start`. The list is empty.
  void NewStep(const Eigen::VectorXd* x, Clock::time_point start, double budget_s);
  /// Task 0 = `qp` (index -1: the shifted sequence), solved now on the calling thread, before
  /// the list is built (shifted first).
  void RunFirst(SequenceQp* qp, double bound);
  /// Starts the list: task 0 = `shifted` if not null (already set when RunFirst ran), at most
  /// `limit` tasks.
  void BeginList(SequenceQp* shifted, int limit);
  /// Whether another task fits the list.
  bool HasRoom() const { return n_tasks_ < limit_; }
  /// Appends a task: the QP of stored region `index` with its bound. Precondition: HasRoom().
  void Append(SequenceQp* qp, int index, double bound) {
    task_qp_[n_tasks_] = qp;
    task_index_[n_tasks_] = index;
    task_bound_[n_tasks_] = bound;
    ++n_tasks_;
  }

  /// Solves the tasks not solved yet (the calling thread included); returns when all are done.
  void Run();
  /// Overlapped membership: the tasks so far go to the workers now; Publish() adds the ones
  /// appended since, Finish() ends the list and waits.
  void Start();
  void Publish() { published_tasks_.store(n_tasks_, std::memory_order_release); }
  void Finish();
  /// Sleeping workers wake and spinning ones restart their spin (Prewarm).
  void Wake();

  int size() const { return n_tasks_; }
  SequenceQp* qp(int i) const { return task_qp_[i]; }
  int index(int i) const { return task_index_[i]; }
  QpStatus status(int i) const { return task_status_[i]; }
  double cost(int i) const { return task_cost_[i]; }
  double time(int i) const { return task_time_[i]; }
  double bound(int i) const { return task_bound_[i]; }
  bool pruned(int i) const { return task_pruned_[i] != 0; }

 private:
  // Bound pruning's view of the finished tasks of one thread within one run: the cheapest cost
  // of tasks [0, next). A thread's claims increase, so it only extends it.
  struct PruneScan {
    int next = 0;
    double best = std::numeric_limits<double>::infinity();
  };
  bool Pruned(int i, PruneScan* scan);
  void RunTask(int i, PruneScan* scan);
  void RunTaskBody(int i, PruneScan* scan);
  void Drain(std::uint32_t gen);
  void WorkerLoop();
  void NextRunToken();
  void StartTasks(bool more_to_come);

  const int threads_;
  const double worker_spin_s_;
  const bool bound_pruning_;
  // The step.
  const Eigen::VectorXd* x_ = nullptr;
  Clock::time_point step_start_;
  double budget_s_ = 0.0;
  // The task list.
  std::vector<SequenceQp*> task_qp_;
  std::vector<int> task_index_;
  std::vector<QpStatus> task_status_;
  std::vector<double> task_cost_, task_time_, task_bound_;
  std::vector<char> task_pruned_;
  std::unique_ptr<std::atomic<std::uint32_t>[]> task_done_;  // == run_token_: finished
  std::uint32_t run_token_ = 0;  // written before the tasks are published
  int n_tasks_ = 0;
  int first_task_ = 0;  // tasks before it were run before the list (RunFirst)
  int limit_ = 0;
  std::atomic<int> published_tasks_{0};
  std::atomic<bool> publishing_{false};  // overlapped membership: more tasks may be published
  // The pool. claim = (generation << 32) | next task index.
  std::vector<std::thread> workers_;
  std::atomic<std::uint64_t> claim_{0};
  std::atomic<int> done_{0};
  std::atomic<bool> stop_{false};
  std::atomic<int> sleepers_{0};
  std::atomic<std::uint32_t> wake_{0};  // bumped by Wake(): sleeping workers start spinning
  std::mutex mu_;
  std::condition_variable cv_;
  std::uint32_t generation_ = 0;
};

}  // namespace modemap
