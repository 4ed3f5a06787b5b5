#include "modemap/latency_window.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "hot_path.hpp"

namespace modemap {

LatencyWindow::LatencyWindow(int capacity) {
  if (capacity < 1)
    throw std::invalid_argument("LatencyWindow: capacity must be >= 1, got " +
                                std::to_string(capacity));
  ring_.assign(static_cast<std::size_t>(capacity), 0.0);
  scratch_.assign(static_cast<std::size_t>(capacity), 0.0);
}

MODEMAP_HOT void LatencyWindow::Add(double sample) {
  ring_[next_] = sample;
  next_ = (next_ + 1) % ring_.size();
  count_ = std::min(count_ + 1, ring_.size());
  max_ = std::max(max_, sample);
}

void LatencyWindow::Clear() {
  next_ = 0;
  count_ = 0;
  max_ = 0.0;
}

double LatencyWindow::Percentile(double q) {
  if (count_ == 0) return 0.0;
  std::copy(ring_.begin(), ring_.begin() + count_, scratch_.begin());
  std::size_t k = static_cast<std::size_t>(std::ceil(q * count_));
  k = std::clamp<std::size_t>(k, 1, count_) - 1;
  std::nth_element(scratch_.begin(), scratch_.begin() + k, scratch_.begin() + count_);
  return scratch_[k];
}

}  // namespace modemap
