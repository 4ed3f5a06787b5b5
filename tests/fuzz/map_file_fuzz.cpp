// libFuzzer target: the C++ map loader (modemap::ParseMap) on arbitrary bytes. Any input must
// either load or throw MapFileError; a crash, a sanitizer report, a timeout or an allocation above
// -rss_limit_mb is a bug. The checksum is repaired first (when the input is long enough) so that
// the fuzzer reaches the parser instead of stopping at the CRC. Built and run by tools/fuzz.py.
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "modemap/map_file.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  std::vector<std::uint8_t> buf(data, data + size);
  if (buf.size() >= 52) {
    const std::uint64_t n = buf.size();
    for (int i = 0; i < 8; ++i) buf[16 + i] = static_cast<std::uint8_t>(n >> (8 * i));
    const std::uint32_t crc = modemap::Crc32(buf.data(), buf.size() - 4);
    for (int i = 0; i < 4; ++i) buf[buf.size() - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
  }
  try {
    modemap::ModeSequenceMap m = modemap::ParseMap(buf.data(), buf.size());
    // A loaded map honours what the format promises.
    if (m.n < 1 || m.m < 1 || m.horizon < 1 || m.n_modes() < 1) __builtin_trap();
    modemap::HullWorkspace ws;
    bool vertex_form = false;
    for (const auto& s : m.sequences) {
      vertex_form = vertex_form || s.vertex_form();
      if (static_cast<int>(s.modes.size()) != m.horizon || s.vertices.rows() < 1) __builtin_trap();
      if (s.region.dim() != m.n || s.vertices.cols() != m.n) __builtin_trap();
      // A region of either form (version 2: vertex form) contains its first vertex.
      if (!s.Contains(s.vertices.row(0).transpose(), 1e-6 * (1.0 + s.vertices.cwiseAbs().maxCoeff()), ws))
        __builtin_trap();
    }
    if (vertex_form) {  // format version 2 reached: counted, printed at 1, 2, 4, ... (fuzz.py)
      static long loaded = 0;
      if ((++loaded & (loaded - 1)) == 0)
        std::fprintf(stderr, "[reached] vertex-form map loaded: %ld\n", loaded);
    }
    if (!(m.sampling_period_s == 0.0 || (m.sampling_period_s >= 1e-6 && m.sampling_period_s <= 10)))
      __builtin_trap();
  } catch (const modemap::MapFileError&) {
  }
  return 0;
}
