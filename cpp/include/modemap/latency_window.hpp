// Latency statistics over a fixed window of the latest samples: the controller's statistics and
// the LCM programs' status messages use this one implementation.
#pragma once

#include <cstddef>
#include <vector>

namespace modemap {

/// The last `capacity` samples in a ring buffer sized at construction (Add, Percentile and Clear
/// never allocate), their nearest-rank percentiles, and the maximum since construction or Clear().
class LatencyWindow {
 public:
  /// @throws std::invalid_argument if capacity < 1.
  explicit LatencyWindow(int capacity);

  void Add(double sample);
  /// Forgets every sample (the window and the maximum).
  void Clear();
  /// Nearest-rank percentile q in [0, 1] of the window (q = 1: its largest sample); 0 when empty.
  /// Reorders a scratch copy of the window: not const, no allocation.
  double Percentile(double q);
  /// Largest sample since construction or Clear() (not only the window's); 0 when none.
  double Max() const { return max_; }
  std::size_t count() const { return count_; }
  std::size_t capacity() const { return ring_.size(); }

 private:
  std::vector<double> ring_, scratch_;
  std::size_t next_ = 0, count_ = 0;
  double max_ = 0.0;
};

}  // namespace modemap
