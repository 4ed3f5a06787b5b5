// Encodes a state_t with the installed C++ bindings (modemap_lcm), decodes it back, and prints
// the fingerprint so the test can compare it with the Python bindings'.
#include <cinttypes>
#include <cstdio>
#include <vector>

#include "modemap_lcm/state_t.hpp"

int main() {
  modemap_lcm::state_t s;
  s.utime = 123;
  s.seq = 7;
  s.step = 7;
  s.x = {0.1, -0.25};
  s.n = 2;
  s.mode = 1;
  s.outside = 0;
  s.pushed = 1;
  std::vector<char> buf(s.getEncodedSize());
  if (s.encode(buf.data(), 0, static_cast<int>(buf.size())) != static_cast<int>(buf.size()))
    return 1;
  modemap_lcm::state_t back;
  if (back.decode(buf.data(), 0, static_cast<int>(buf.size())) != static_cast<int>(buf.size()))
    return 1;
  std::printf("fingerprint %016" PRIx64 " x %.2f %.2f mode %d pushed %d\n",
              static_cast<std::uint64_t>(modemap_lcm::state_t::getHash()), back.x[0], back.x[1],
              back.mode, back.pushed);
  return back.x == s.x && back.mode == 1 && back.pushed ? 0 : 1;
}
