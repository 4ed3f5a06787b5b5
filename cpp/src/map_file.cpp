// Map file reader: docs/map-format.md, the same rules and messages as python/modemap/map_file.py.
#include "modemap/map_file.hpp"

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <sstream>

namespace modemap {
namespace {

constexpr std::size_t kHeaderSize = 48;
constexpr std::uint32_t kVersion = 1;
constexpr char kMagic[8] = {'M', 'O', 'D', 'E', 'M', 'A', 'P', '\0'};
constexpr double kVertexTol = 1e-6;

std::array<std::uint32_t, 256> MakeCrcTable() {
  std::array<std::uint32_t, 256> table{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    table[i] = c;
  }
  return table;
}

std::uint32_t ReadU32(const std::uint8_t* p) {
  return static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
}

std::uint64_t ReadU64(const std::uint8_t* p) {
  return static_cast<std::uint64_t>(ReadU32(p)) |
         (static_cast<std::uint64_t>(ReadU32(p + 4)) << 32);
}

double ReadF64(const std::uint8_t* p) {
  std::uint64_t bits = ReadU64(p);
  double v;
  std::memcpy(&v, &bits, sizeof v);
  return v;
}

[[noreturn]] void Fail(MapError error, std::size_t offset, const std::string& what) {
  throw MapFileError(error, offset,
                     "map file invalid at byte " + std::to_string(offset) + ": " + what);
}

// Strict UTF-8 check (no overlongs, no surrogates, <= U+10FFFF), like Python's decoder.
bool IsValidUtf8(const std::uint8_t* s, std::size_t n) {
  std::size_t i = 0;
  while (i < n) {
    std::uint8_t c = s[i];
    int len;
    std::uint32_t cp;
    if (c < 0x80) {
      ++i;
      continue;
    }
    if ((c & 0xE0) == 0xC0) {
      len = 2;
      cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3;
      cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4;
      cp = c & 0x07;
    } else
      return false;
    if (i + len > n) return false;
    for (int k = 1; k < len; ++k) {
      if ((s[i + k] & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (s[i + k] & 0x3F);
    }
    if ((len == 2 && cp < 0x80) || (len == 3 && cp < 0x800) || (len == 4 && cp < 0x10000))
      return false;
    if (cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += len;
  }
  return true;
}

// Minimal JSON validator: is `s` exactly one JSON object (RFC 8259, as Python's json.loads
// accepts it, including NaN/Infinity literals)?
class JsonChecker {
 public:
  JsonChecker(const char* s, std::size_t n) : s_(s), n_(n) {}
  bool IsObject() {
    Ws();
    if (i_ >= n_ || s_[i_] != '{') return false;
    if (!Value(0)) return false;
    Ws();
    return i_ == n_;
  }

 private:
  void Ws() {
    while (i_ < n_ && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  bool Lit(const char* w) {
    std::size_t k = std::strlen(w);
    if (n_ - i_ < k || std::strncmp(s_ + i_, w, k) != 0) return false;
    i_ += k;
    return true;
  }
  bool String() {
    if (i_ >= n_ || s_[i_] != '"') return false;
    ++i_;
    while (i_ < n_) {
      unsigned char c = static_cast<unsigned char>(s_[i_]);
      if (c == '"') {
        ++i_;
        return true;
      }
      if (c < 0x20) return false;
      if (c == '\\') {
        if (++i_ >= n_) return false;
        char e = s_[i_];
        if (e == 'u') {
          for (int k = 0; k < 4; ++k) {
            if (++i_ >= n_ || !std::isxdigit(static_cast<unsigned char>(s_[i_]))) return false;
          }
        } else if (!std::strchr("\"\\/bfnrt", e) || e == '\0') {
          return false;
        }
      }
      ++i_;
    }
    return false;
  }
  bool Number() {
    std::size_t start = i_;
    if (i_ < n_ && s_[i_] == '-') ++i_;
    if (Lit("Infinity")) return true;
    if (i_ >= n_ || !std::isdigit(static_cast<unsigned char>(s_[i_]))) return false;
    if (s_[i_] == '0')
      ++i_;
    else
      while (i_ < n_ && std::isdigit(static_cast<unsigned char>(s_[i_]))) ++i_;
    if (i_ < n_ && s_[i_] == '.') {
      ++i_;
      if (i_ >= n_ || !std::isdigit(static_cast<unsigned char>(s_[i_]))) return false;
      while (i_ < n_ && std::isdigit(static_cast<unsigned char>(s_[i_]))) ++i_;
    }
    if (i_ < n_ && (s_[i_] == 'e' || s_[i_] == 'E')) {
      ++i_;
      if (i_ < n_ && (s_[i_] == '+' || s_[i_] == '-')) ++i_;
      if (i_ >= n_ || !std::isdigit(static_cast<unsigned char>(s_[i_]))) return false;
      while (i_ < n_ && std::isdigit(static_cast<unsigned char>(s_[i_]))) ++i_;
    }
    return i_ > start;
  }
  bool Value(int depth) {
    if (depth > 200) return false;
    Ws();
    if (i_ >= n_) return false;
    char c = s_[i_];
    if (c == '{') {
      ++i_;
      Ws();
      if (i_ < n_ && s_[i_] == '}') {
        ++i_;
        return true;
      }
      while (true) {
        Ws();
        if (!String()) return false;
        Ws();
        if (i_ >= n_ || s_[i_] != ':') return false;
        ++i_;
        if (!Value(depth + 1)) return false;
        Ws();
        if (i_ < n_ && s_[i_] == ',') {
          ++i_;
          continue;
        }
        if (i_ < n_ && s_[i_] == '}') {
          ++i_;
          return true;
        }
        return false;
      }
    }
    if (c == '[') {
      ++i_;
      Ws();
      if (i_ < n_ && s_[i_] == ']') {
        ++i_;
        return true;
      }
      while (true) {
        if (!Value(depth + 1)) return false;
        Ws();
        if (i_ < n_ && s_[i_] == ',') {
          ++i_;
          continue;
        }
        if (i_ < n_ && s_[i_] == ']') {
          ++i_;
          return true;
        }
        return false;
      }
    }
    if (c == '"') return String();
    if (Lit("true") || Lit("false") || Lit("null") || Lit("NaN")) return true;
    return Number();
  }
  const char* s_;
  std::size_t n_;
  std::size_t i_ = 0;
};

class Reader {
 public:
  Reader(const std::uint8_t* data, std::size_t end) : data_(data), pos_(kHeaderSize), end_(end) {}
  std::size_t pos() const { return pos_; }

  const std::uint8_t* Take(std::uint64_t nbytes, const std::string& what) {
    if (nbytes > end_ - pos_) {
      Fail(MapError::kTruncated, pos_,
           "truncated: " + what + " needs " + std::to_string(nbytes) + " bytes, " +
               std::to_string(end_ - pos_) + " remain");
    }
    const std::uint8_t* p = data_ + pos_;
    pos_ += static_cast<std::size_t>(nbytes);
    return p;
  }
  std::uint32_t U32(const std::string& what) { return ReadU32(Take(4, what)); }

  void F64s(double* out, std::uint64_t count, const std::string& what) {
    std::size_t at = pos_;
    if (count > (end_ - pos_) / 8) Take(count * 8, what);  // throws "truncated"
    const std::uint8_t* p = Take(count * 8, what);
    for (std::uint64_t k = 0; k < count; ++k) {
      out[k] = ReadF64(p + 8 * k);
      if (!std::isfinite(out[k])) Fail(MapError::kNonFinite, at, "non-finite number in " + what);
    }
  }

  // Row-major storage into a column-major Eigen matrix. rows/cols < 0: any.
  Eigen::MatrixXd Matrix(const std::string& what, long long rows, long long cols) {
    std::size_t at = pos_;
    std::uint32_t r = U32(what + " dimensions");
    std::uint32_t c = U32(what + " dimensions");
    if ((rows >= 0 && r != rows) || (cols >= 0 && c != cols)) {
      Fail(MapError::kDimensions, at,
           what + " is " + std::to_string(r) + "x" + std::to_string(c) + ", expected " +
               (rows >= 0 ? std::to_string(rows) : "*") + "x" +
               (cols >= 0 ? std::to_string(cols) : "*"));
    }
    return ReadRowMajor(r, c, what);
  }

  Polytope ReadPolytope(const std::string& what, std::uint64_t dim) {
    std::size_t at = pos_;
    std::uint32_t r = U32(what + " dimensions");
    std::uint32_t c = U32(what + " dimensions");
    if (c != dim) {
      Fail(MapError::kDimensions, at,
           what + " is a polytope in R^" + std::to_string(c) + ", expected R^" +
               std::to_string(dim));
    }
    if (r == 0) Fail(MapError::kEmptyPolytope, at, what + " is empty (no inequalities)");
    Polytope p;
    p.A = ReadRowMajor(r, c, what);
    p.b.resize(r);
    F64s(p.b.data(), r, what);
    return p;
  }

  std::string String(const std::string& what) {
    std::uint32_t k = U32(what + " length");
    std::size_t at = pos_;
    const std::uint8_t* raw = Take(k, what);
    if (!IsValidUtf8(raw, k)) Fail(MapError::kMetadata, at, what + " is not valid UTF-8");
    return std::string(reinterpret_cast<const char*>(raw), k);
  }

 private:
  Eigen::MatrixXd ReadRowMajor(std::uint32_t r, std::uint32_t c, const std::string& what) {
    std::uint64_t count = static_cast<std::uint64_t>(r) * c;
    if (count > (end_ - pos_) / 8) Take(count * 8, what);  // truncated before allocating
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> m(r, c);
    F64s(m.data(), count, what);
    return m;
  }

  const std::uint8_t* data_;
  std::size_t pos_;
  std::size_t end_;
};

}  // namespace

bool Polytope::Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol) const {
  for (Eigen::Index i = 0; i < A.rows(); ++i) {
    if (A.row(i).dot(x) > b[i] + tol) return false;
  }
  return true;
}

const char* MapErrorMessage(MapError error) {
  switch (error) {
    case MapError::kIo:
      return "cannot read the file";
    case MapError::kTruncated:
      return "truncated";
    case MapError::kTrailingBytes:
      return "trailing bytes";
    case MapError::kMagic:
      return "wrong magic";
    case MapError::kVersion:
      return "unsupported format version";
    case MapError::kChecksum:
      return "checksum mismatch";
    case MapError::kDimensions:
      return "inconsistent dimensions";
    case MapError::kNonFinite:
      return "non-finite number";
    case MapError::kModeIndex:
      return "mode index out of range";
    case MapError::kEmptyPolytope:
      return "empty polytope";
    case MapError::kMetadata:
      return "invalid metadata";
  }
  return "unknown map error";
}

std::uint32_t Crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc) {
  static const std::array<std::uint32_t, 256> table = MakeCrcTable();
  crc = ~crc;
  for (std::size_t i = 0; i < size; ++i) crc = table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

ModeSequenceMap ParseMap(const std::uint8_t* data, std::size_t size) {
  if (size < kHeaderSize + 4) {
    throw MapFileError(MapError::kTruncated, 0,
                       "map file truncated: " + std::to_string(size) +
                           " bytes, the header and checksum alone need " +
                           std::to_string(kHeaderSize + 4));
  }
  if (std::memcmp(data, kMagic, 8) != 0)
    Fail(MapError::kMagic, 0, "wrong magic, expected \"MODEMAP\\0\"");
  std::uint32_t version = ReadU32(data + 8);
  if (version != kVersion) {
    Fail(MapError::kVersion, 8,
         "format version " + std::to_string(version) + ", this reader supports " +
             std::to_string(kVersion));
  }
  std::uint64_t file_size = ReadU64(data + 16);
  if (file_size != size) {
    bool truncated = size < file_size;
    throw MapFileError(truncated ? MapError::kTruncated : MapError::kTrailingBytes, 16,
                       std::string("map file ") + (truncated ? "truncated" : "has trailing bytes") +
                           ": header at byte 16 says " + std::to_string(file_size) +
                           " bytes, file has " + std::to_string(size));
  }
  std::uint32_t stored_crc = ReadU32(data + size - 4);
  std::uint32_t actual_crc = Crc32(data, size - 4);
  if (stored_crc != actual_crc) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "checksum mismatch (stored %08x, computed %08x)", stored_crc,
                  actual_crc);
    Fail(MapError::kChecksum, size - 4, buf);
  }
  const std::uint32_t n = ReadU32(data + 24), m = ReadU32(data + 28), s = ReadU32(data + 32),
                      N = ReadU32(data + 36), nseq = ReadU32(data + 40);
  const std::pair<std::size_t, const char*> fields[] = {
      {24, "n"}, {28, "m"}, {32, "n_modes"}, {36, "horizon"}};
  for (const auto& [off, name] : fields) {
    std::uint32_t v = ReadU32(data + off);
    if (v < 1)
      Fail(MapError::kDimensions, off,
           std::string(name) + " = " + std::to_string(v) + ", must be >= 1");
  }
  // Counts are not trusted for allocation: every mode needs > 8 bytes, every sequence > 4 N.
  const std::size_t body = size - 4 - kHeaderSize;
  ModeSequenceMap map;
  map.n = static_cast<int>(n);
  map.m = static_cast<int>(m);
  map.horizon = static_cast<int>(N);
  Reader rd(data, size - 4);
  map.metadata_json = rd.String("metadata");
  if (!JsonChecker(map.metadata_json.data(), map.metadata_json.size()).IsObject()) {
    Fail(MapError::kMetadata, kHeaderSize + 4, "metadata is not a JSON object");
  }
  const long long ln = n, lm = m;
  map.modes.reserve(std::min<std::size_t>(s, body / 8));
  for (std::uint32_t i = 0; i < s; ++i) {
    const std::string tag = "mode " + std::to_string(i + 1);
    Mode md;
    md.name = rd.String(tag + " name");
    md.A = rd.Matrix(tag + " A", ln, ln);
    md.B = rd.Matrix(tag + " B", ln, lm);
    md.c = rd.Matrix(tag + " c", ln, 1);
    md.domain = rd.ReadPolytope(tag + " domain", static_cast<std::uint64_t>(n) + m);
    map.modes.push_back(std::move(md));
  }
  map.Q = rd.Matrix("Q", ln, ln);
  map.R = rd.Matrix("R", lm, lm);
  map.P = rd.Matrix("P", ln, ln);
  map.K = rd.Matrix("K", lm, ln);
  map.terminal_set = rd.ReadPolytope("terminal set", n);
  map.sequences.reserve(std::min<std::size_t>(nseq, body / (4 * static_cast<std::size_t>(N))));
  for (std::uint32_t k = 0; k < nseq; ++k) {
    const std::string tag = "sequence " + std::to_string(k);
    std::size_t at = rd.pos();
    StoredSequence seq;
    const std::uint8_t* zp = rd.Take(4ull * N, tag + " modes");  // all N at once, as Python
    seq.modes.resize(N);
    std::uint32_t max_mode = 0;
    for (std::uint32_t t = 0; t < N; ++t) {
      std::uint32_t z = ReadU32(zp + 4 * t);
      max_mode = std::max(max_mode, z);
      seq.modes[t] = static_cast<int>(std::min<std::uint32_t>(z, 0x7FFFFFFF));
    }
    if (max_mode >= s) {
      Fail(MapError::kModeIndex, at,
           tag + " uses mode index " + std::to_string(max_mode) + ", the system has " +
               std::to_string(s) + " modes");
    }
    seq.region = rd.ReadPolytope(tag + " region", n);
    std::size_t vat = rd.pos();
    seq.vertices = rd.Matrix(tag + " vertices", -1, ln);
    if (seq.vertices.rows() == 0)
      Fail(MapError::kEmptyPolytope, vat, tag + " region has no vertices");
    double viol =
        ((seq.vertices * seq.region.A.transpose()).rowwise() - seq.region.b.transpose()).maxCoeff();
    if (viol > kVertexTol) {
      char buf[48];
      std::snprintf(buf, sizeof buf, "%.3g", viol);
      Fail(MapError::kEmptyPolytope, vat,
           tag + " region is empty or inconsistent: a vertex violates it by " + buf);
    }
    map.sequences.push_back(std::move(seq));
  }
  if (rd.pos() != size - 4) {
    Fail(MapError::kTrailingBytes, rd.pos(),
         std::to_string(size - 4 - rd.pos()) + " unexpected bytes before the checksum");
  }
  (void)nseq;
  return map;
}

ModeSequenceMap LoadMap(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw MapFileError(MapError::kIo, 0, "map file " + path + " cannot be opened");
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)),
                                  std::istreambuf_iterator<char>());
  if (in.bad()) throw MapFileError(MapError::kIo, 0, "map file " + path + " cannot be read");
  try {
    return ParseMap(bytes.data(), bytes.size());
  } catch (const MapFileError& e) {
    throw MapFileError(e.error(), e.offset(), path + ": " + e.what());
  }
}

}  // namespace modemap
