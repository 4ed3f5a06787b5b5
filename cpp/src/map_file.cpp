// Map file reader: docs/map-format.md, the same rules and messages as python/modemap/map_file.py.
#include "modemap/map_file.hpp"

#include <sys/stat.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <sstream>
#include <utility>

extern "C" {
#include "api.h"
#include "constants.h"
}

namespace modemap {
namespace {

constexpr std::size_t kHeaderSize = 48;
// Map format versions (docs/versioning.md): one integer, raised on any change a previous reader
// would misread; this reader reads 1..kFormatVersion and refuses a newer one, naming it.
constexpr std::uint32_t kVersion = 1;            // every region by halfspaces (and vertices)
constexpr std::uint32_t kVersionVertexForm = 2;  // a region may be conv(vertices) alone (0 rows)
constexpr std::uint32_t kFormatVersion = kVersionVertexForm;  // the newest this reader reads
constexpr char kMagic[8] = {'M', 'O', 'D', 'E', 'M', 'A', 'P', '\0'};
constexpr double kVertexTol = 1e-6;
// The bounds of docs/map-format.md, "Validation"; python/modemap/map_file.py has the same.
constexpr double kMaxMagnitude = 1e12;  // |v| of every stored number
constexpr std::uint64_t kMaxFileSize = 1ull << 30;
constexpr int kMaxJsonDepth = 64;
constexpr std::size_t kMaxJsonNumberLength = 64;
constexpr double kMinSamplingPeriod = 1e-6, kMaxSamplingPeriod = 10.0;
constexpr std::size_t kMaxCoordinateName = 64;  // metadata state_names / input_names entries
constexpr double kSymmetryTol = 1e-9;           // relative to max(1, max |M|)
constexpr double kPsdTol = 1e-9;                // lambda_min >= -kPsdTol max(1, lambda_max)
constexpr double kPdMinRatio = 1e-12;           // R: lambda_min > kPdMinRatio lambda_max > 0
constexpr double kVertexWorkPerByte = 256;      // rows x vertices x n <= this x region bytes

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

// Metadata rules shared with the Python reader (docs/map-format.md, "Metadata rules"): a lexical
// pre-scan bounds the nesting depth and the length of every number before the JSON parser runs.
// Returns an empty string when the text passes, else the reason.
std::string ScanMetadata(const std::string& s) {
  int depth = 0;
  bool in_string = false;
  for (std::size_t i = 0; i < s.size(); ++i) {
    const char c = s[i];
    if (in_string) {
      if (c == '\\')
        ++i;
      else if (c == '"')
        in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '{' || c == '[') {
      if (++depth > kMaxJsonDepth)
        return "metadata nested deeper than " + std::to_string(kMaxJsonDepth) + " levels";
    } else if (c == '}' || c == ']') {
      --depth;
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      std::size_t j = i;
      while (j < s.size() && (std::isdigit(static_cast<unsigned char>(s[j])) || s[j] == '-' ||
                              s[j] == '+' || s[j] == '.' || s[j] == 'e' || s[j] == 'E'))
        ++j;
      if (j - i > kMaxJsonNumberLength)
        return "metadata has a number of " + std::to_string(j - i) + " characters (at most " +
               std::to_string(kMaxJsonNumberLength) + ")";
      i = j - 1;
    }
  }
  return "";
}

// True when j is a JSON number (not a bool).
bool IsNumber(const nlohmann::json& j) { return j.is_number(); }

std::string CheckFiniteNumbers(const nlohmann::json& j) {
  if (j.is_number_float() && !std::isfinite(j.get<double>()))
    return "metadata has a number out of range";
  if (j.is_structured())
    for (const auto& v : j) {
      std::string e = CheckFiniteNumbers(v);  // depth <= kMaxJsonDepth (pre-scan)
      if (!e.empty()) return e;
    }
  return "";
}

// Characters of a UTF-8 string (code points: the bytes that do not continue a sequence).
std::size_t CodePoints(const std::string& v) {
  std::size_t chars = 0;
  for (unsigned char c : v) chars += (c & 0xC0) != 0x80;
  return chars;
}

// metadata "parameters" (docs/parametric.md): names (1 to n - 1 strings of 1 to 64 bytes),
// lower, upper, nominal (that many numbers each, lower < upper, nominal inside); "" when valid
// or absent, and then the map's parameter fields are set.
std::string CheckParameters(const nlohmann::json& j, std::uint32_t n, ModeSequenceMap* map) {
  auto it = j.find("parameters");
  if (it == j.end() || it->is_null()) return "";
  const nlohmann::json& par = *it;
  if (!par.is_object())
    return "metadata \"parameters\" is not an object {\"names\", \"lower\", \"upper\", "
           "\"nominal\"}";
  auto names = par.find("names");
  if (names == par.end() || !names->is_array() || names->empty() || names->size() >= n)
    return "metadata \"parameters\" needs \"names\": a list of 1 to " + std::to_string(n - 1) +
           " strings";
  for (const auto& v : *names)
    if (!v.is_string() || CodePoints(v.get<std::string>()) < 1 ||
        CodePoints(v.get<std::string>()) > kMaxCoordinateName)
      return "metadata \"parameters\" \"names\" must be strings of 1 to " +
             std::to_string(kMaxCoordinateName) + " characters";
  const std::size_t p = names->size();
  Eigen::VectorXd vals[3];
  const char* keys[3] = {"lower", "upper", "nominal"};
  for (int k = 0; k < 3; ++k) {
    auto v = par.find(keys[k]);
    bool ok = v != par.end() && v->is_array() && v->size() == p;
    if (ok)
      for (const auto& e : *v) ok = ok && IsNumber(e);
    if (!ok)
      return std::string("metadata \"parameters\" needs \"") + keys[k] + "\": a list of " +
             std::to_string(p) + " numbers";
    vals[k].resize(static_cast<Eigen::Index>(p));
    for (std::size_t i = 0; i < p; ++i) vals[k][i] = (*v)[i].get<double>();
  }
  for (std::size_t i = 0; i < p; ++i)
    if (!(vals[0][i] < vals[1][i] && vals[0][i] <= vals[2][i] && vals[2][i] <= vals[1][i]))
      return "metadata \"parameters\": parameter " + std::to_string(i + 1) +
             " needs lower < upper and the nominal value inside";
  map->n_theta = static_cast<int>(p);
  map->parameter_names.clear();
  for (const auto& v : *names) map->parameter_names.push_back(v.get<std::string>());
  map->theta_lower = vals[0];
  map->theta_upper = vals[1];
  map->theta_nominal = vals[2];
  return "";
}

// Schema of the keys the readers use; "" when valid. Sets *period (0 when absent).
std::string CheckMetadataSchema(const nlohmann::json& j, std::uint32_t n, std::uint32_t m,
                                double* period) {
  *period = 0.0;
  if (!j.is_object()) return "metadata is not a JSON object";
  std::string e = CheckFiniteNumbers(j);
  if (!e.empty()) return e;
  auto it = j.find("system");
  if (it != j.end() && !it->is_null() && !it->is_string())
    return "metadata \"system\" is not a string";
  it = j.find("sampling_period_s");
  if (it != j.end() && !it->is_null()) {
    if (!IsNumber(*it)) return "metadata \"sampling_period_s\" is not a number";
    const double h = it->get<double>();
    if (!(h >= kMinSamplingPeriod && h <= kMaxSamplingPeriod)) {
      char buf[160];
      std::snprintf(buf, sizeof buf,
                    "metadata \"sampling_period_s\" = %.6g s is outside [%g, %g] s", h,
                    kMinSamplingPeriod, kMaxSamplingPeriod);
      return buf;
    }
    *period = h;
  }
  it = j.find("sample_box");
  if (it != j.end() && !it->is_null()) {
    const nlohmann::json& box = *it;
    if (!box.is_object())
      return "metadata \"sample_box\" is not an object {\"lower\": [...], \"upper\": [...]}";
    for (const char* key : {"lower", "upper"}) {
      auto k = box.find(key);
      if (k == box.end() || !k->is_array() || k->size() != n)
        return std::string("metadata \"sample_box\" needs \"") + key + "\": a list of " +
               std::to_string(n) + " numbers";
      for (const auto& v : *k)
        if (!IsNumber(v))
          return std::string("metadata \"sample_box\" \"") + key + "\" holds a non-number";
    }
    for (std::uint32_t i = 0; i < n; ++i)
      if (!(box["lower"][i].get<double>() <= box["upper"][i].get<double>()))
        return "metadata \"sample_box\" has lower > upper in coordinate " + std::to_string(i + 1);
  }
  // The coordinates' names ("q [rad]"): dim strings of 1 to kMaxCoordinateName code points.
  for (const auto& [key, dim] : {std::pair<const char*, std::uint32_t>{"state_names", n},
                                 std::pair<const char*, std::uint32_t>{"input_names", m}}) {
    it = j.find(key);
    if (it == j.end() || it->is_null()) continue;
    bool strings = it->is_array() && it->size() == dim;
    for (std::size_t i = 0; strings && i < it->size(); ++i) strings = (*it)[i].is_string();
    if (!strings)
      return std::string("metadata \"") + key + "\" is not a list of " + std::to_string(dim) +
             " strings";
    for (std::size_t i = 0; i < it->size(); ++i) {
      const std::string& v = (*it)[i].get_ref<const std::string&>();
      const std::size_t chars = CodePoints(v);
      if (chars < 1 || chars > kMaxCoordinateName)
        return std::string("metadata \"") + key + "\" entry " + std::to_string(i + 1) + " has " +
               std::to_string(chars) + " characters (1 to " + std::to_string(kMaxCoordinateName) +
               ")";
    }
  }
  return "";
}

// max |M - M^T| <= tol (relative to max(1, max|M|)).
bool IsSymmetric(const Eigen::MatrixXd& M) {
  const double scale = std::max(1.0, M.cwiseAbs().maxCoeff());
  return (M - M.transpose()).cwiseAbs().maxCoeff() <= kSymmetryTol * scale;
}

// Smallest and largest eigenvalue of a symmetric matrix.
std::pair<double, double> EigenRange(const Eigen::MatrixXd& M) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(0.5 * (M + M.transpose()),
                                                    Eigen::EigenvaluesOnly);
  return {es.eigenvalues().minCoeff(), es.eigenvalues().maxCoeff()};
}

// {x | A x <= b} nonempty: min 0.5 |x|^2 s.t. A x <= b solved by DAQP (the controller's own QP
// solver); refused only when DAQP proves infeasibility. The cost is one small dense QP.
bool PolytopeFeasible(const Polytope& p) {
  const int rows = p.rows(), dim = p.dim();
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> A = p.A;
  Eigen::MatrixXd H = Eigen::MatrixXd::Identity(dim, dim);
  Eigen::VectorXd f = Eigen::VectorXd::Zero(dim);
  Eigen::VectorXd bu = p.b;
  Eigen::VectorXd bl = Eigen::VectorXd::Constant(rows, -1e30);
  std::vector<int> sense(rows, 0);
  Eigen::VectorXd x(dim), lam(rows);
  DAQPProblem qp{};
  qp.n = dim;
  qp.m = rows;
  qp.ms = 0;
  qp.H = H.data();
  qp.f = f.data();
  qp.A = A.data();
  qp.bupper = bu.data();
  qp.blower = bl.data();
  qp.sense = sense.data();
  DAQPResult res{};
  res.x = x.data();
  res.lam = lam.data();
  daqp_quadprog(&res, &qp, nullptr);
  return res.exitflag != DAQP_EXIT_INFEASIBLE;  // other failures: not proven empty
}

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
      if (std::abs(out[k]) > kMaxMagnitude) {
        char buf[64];
        std::snprintf(buf, sizeof buf, "%.3g", out[k]);
        Fail(MapError::kMagnitude, at,
             "number " + std::string(buf) + " in " + what + " exceeds the bound 1e12 in magnitude");
      }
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

  // vertex_form (a version-2 region): 0 rows are allowed and give a 0 x dim polytope.
  Polytope ReadPolytope(const std::string& what, std::uint64_t dim, bool vertex_form = false) {
    std::size_t at = pos_;
    std::uint32_t r = U32(what + " dimensions");
    std::uint32_t c = U32(what + " dimensions");
    if (c != dim) {
      Fail(MapError::kDimensions, at,
           what + " is a polytope in R^" + std::to_string(c) + ", expected R^" +
               std::to_string(dim));
    }
    if (r == 0 && !vertex_form)
      Fail(MapError::kEmptyPolytope, at, what + " is empty (no inequalities)");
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

bool StoredSequence::Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol,
                              HullWorkspace& ws) const {
  if (!vertex_form()) return region.Contains(x, tol);
  return NearestInHull(vertices, x, tol, /*nearest=*/false, ws).inside;
}

bool StoredSequence::Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol) const {
  if (!vertex_form()) return region.Contains(x, tol);
  HullWorkspace ws(static_cast<int>(vertices.cols()), static_cast<int>(vertices.rows()));
  return Contains(x, tol, ws);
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
    case MapError::kMagnitude:
      return "number out of range";
    case MapError::kReserved:
      return "reserved field not zero";
    case MapError::kCost:
      return "cost matrix not positive (semi)definite";
    case MapError::kTooLarge:
      return "exceeds a size limit";
  }
  return "unknown map error";
}

std::uint32_t Crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc) {
  static const std::array<std::uint32_t, 256> table = MakeCrcTable();
  crc = ~crc;
  for (std::size_t i = 0; i < size; ++i) crc = table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

namespace {

// Why a format version is refused: the Python reader's words (map_file.version_refusal).
std::string VersionRefusal(std::uint32_t version) {
  const std::string k = std::to_string(kFormatVersion);
  if (version == 0)
    return "map format version 0 does not exist (versions start at 1; this modemap reads 1.." + k +
           ")";
  return "map format version " + std::to_string(version) +
         " is newer than this modemap reads (1.." + k + "); upgrade modemap";
}

// The fixed header (kHeaderSize bytes) and the checksum, checked before anything is read.
struct Header {
  std::uint32_t version, n, m, s, N, nseq;
};

Header CheckHeader(const std::uint8_t* data, std::size_t size) {
  if (size < kHeaderSize + 4) {
    throw MapFileError(MapError::kTruncated, 0,
                       "map file truncated at byte 0: " + std::to_string(size) +
                           " bytes, the header and checksum alone need " +
                           std::to_string(kHeaderSize + 4));
  }
  if (std::memcmp(data, kMagic, 8) != 0)
    Fail(MapError::kMagic, 0, "wrong magic, expected \"MODEMAP\\0\"");
  std::uint32_t version = ReadU32(data + 8);
  if (version < 1 || version > kFormatVersion) Fail(MapError::kVersion, 8, VersionRefusal(version));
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
  if (ReadU32(data + 12) != 0)
    Fail(MapError::kReserved, 12, "flags = " + std::to_string(ReadU32(data + 12)) + ", must be 0");
  if (ReadU32(data + 44) != 0)
    Fail(MapError::kReserved, 44,
         "reserved = " + std::to_string(ReadU32(data + 44)) + ", must be 0");
  const std::pair<std::size_t, const char*> fields[] = {
      {24, "n"}, {28, "m"}, {32, "n_modes"}, {36, "horizon"}};
  for (const auto& [off, name] : fields) {
    std::uint32_t v = ReadU32(data + off);
    if (v < 1)
      Fail(MapError::kDimensions, off,
           std::string(name) + " = " + std::to_string(v) + ", must be >= 1");
  }
  return Header{version, n, m, s, N, nseq};
}

// The metadata JSON: its characters, its syntax, its schema (sampling_period_s).
void ReadMetadata(Reader& rd, std::uint32_t n, std::uint32_t m, ModeSequenceMap* map) {
  map->metadata_json = rd.String("metadata");
  const std::size_t at = kHeaderSize + 4;
  std::string why = ScanMetadata(map->metadata_json);
  if (!why.empty()) Fail(MapError::kMetadata, at, why);
  nlohmann::json meta;
  try {
    meta = nlohmann::json::parse(map->metadata_json);
  } catch (const nlohmann::json::out_of_range&) {
    Fail(MapError::kMetadata, at, "metadata has a number out of range");
  } catch (const nlohmann::json::exception& e) {
    std::string detail = e.what();  // may quote a cut multi-byte character: keep it ASCII
    for (char& ch : detail)
      if (static_cast<unsigned char>(ch) >= 0x80 || static_cast<unsigned char>(ch) < 0x20) ch = '?';
    Fail(MapError::kMetadata, at, "metadata is not JSON (" + detail + ")");
  }
  why = CheckMetadataSchema(meta, n, m, &map->sampling_period_s);
  if (why.empty()) why = CheckParameters(meta, n, map);
  if (!why.empty()) Fail(MapError::kMetadata, at, why);
}

// The modes (dynamics and nonempty domains); `body` bounds the reservation (every mode needs
// more than 8 bytes: counts are not trusted for allocation).
void ReadModes(Reader& rd, const Header& h, std::size_t body, ModeSequenceMap* map) {
  const long long ln = h.n, lm = h.m;
  map->modes.reserve(std::min<std::size_t>(h.s, body / 8));
  for (std::uint32_t i = 0; i < h.s; ++i) {
    const std::string tag = "mode " + std::to_string(i + 1);
    Mode md;
    md.name = rd.String(tag + " name");
    md.A = rd.Matrix(tag + " A", ln, ln);
    md.B = rd.Matrix(tag + " B", ln, lm);
    md.c = rd.Matrix(tag + " c", ln, 1);
    const std::size_t dat = rd.pos();
    md.domain = rd.ReadPolytope(tag + " domain", static_cast<std::uint64_t>(h.n) + h.m);
    if (!PolytopeFeasible(md.domain))
      Fail(MapError::kEmptyPolytope, dat, tag + " domain is empty (infeasible inequalities)");
    map->modes.push_back(std::move(md));
  }
}

// The cost (2a), the LQR gain and X_g. The guarantees rest on a convex cost: Q, P symmetric
// PSD, R symmetric PD.
void ReadCostAndTerminalSet(Reader& rd, const Header& h, ModeSequenceMap* map) {
  const long long ln = h.n, lm = h.m;
  auto cost_matrix = [&](const char* what, long long dim, bool definite) {
    const std::size_t at = rd.pos();
    Eigen::MatrixXd M = rd.Matrix(what, dim, dim);
    if (!IsSymmetric(M)) Fail(MapError::kCost, at, std::string(what) + " is not symmetric");
    auto [lo, hi] = EigenRange(M);
    char buf[160];
    if (definite && !(lo > 0 && lo > kPdMinRatio * hi)) {
      std::snprintf(buf, sizeof buf, "%s is not positive definite (smallest eigenvalue %.3g)", what,
                    lo);
      Fail(MapError::kCost, at, buf);
    }
    if (!definite && lo < -kPsdTol * std::max(1.0, hi)) {
      std::snprintf(buf, sizeof buf, "%s is not positive semidefinite (smallest eigenvalue %.3g)",
                    what, lo);
      Fail(MapError::kCost, at, buf);
    }
    return M;
  };
  map->Q = cost_matrix("Q", ln, false);
  map->R = cost_matrix("R", lm, true);
  map->P = cost_matrix("P", ln, false);
  map->K = rd.Matrix("K", lm, ln);
  const std::size_t gat = rd.pos();
  map->terminal_set = rd.ReadPolytope("terminal set", h.n);
  if (!PolytopeFeasible(map->terminal_set))
    Fail(MapError::kEmptyPolytope, gat, "terminal set is empty (infeasible inequalities)");
}

// One stored sequence: its modes, its region (halfspace or vertex form) and vertices; a
// halfspace region must hold its vertices (within kVertexTol), at a bounded cost.
StoredSequence ReadSequence(Reader& rd, const Header& h, std::uint32_t k) {
  const std::uint32_t n = h.n, s = h.s, N = h.N;
  const long long ln = n;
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
  const std::size_t rat = rd.pos();
  seq.region = rd.ReadPolytope(tag + " region", n, h.version >= kVersionVertexForm);
  std::size_t vat = rd.pos();
  seq.vertices = rd.Matrix(tag + " vertices", -1, ln);
  if (seq.vertices.rows() == 0)
    Fail(MapError::kEmptyPolytope, vat, tag + " region has no vertices");
  if (seq.vertex_form()) return seq;  // conv(vertices), nonempty by its >= 1 vertex
  // Bounded cost: the vertex check multiplies every vertex by every row.
  const double work = double(seq.region.rows()) * double(seq.vertices.rows()) * n;
  const double region_bytes = double(rd.pos() - rat);
  if (work > kVertexWorkPerByte * region_bytes) {
    Fail(MapError::kTooLarge, rat,
         tag + " region: " + std::to_string(seq.region.rows()) + " rows x " +
             std::to_string(seq.vertices.rows()) + " vertices x n = " + std::to_string(n) +
             " exceeds the check budget of 256 multiply-adds per byte of the region");
  }
  double viol = -INFINITY;  // one vertex at a time: no rows x vertices temporary
  for (Eigen::Index v = 0; v < seq.vertices.rows(); ++v) {
    const Eigen::VectorXd x = seq.vertices.row(v).transpose();
    viol = std::max(viol, (seq.region.A * x - seq.region.b).maxCoeff());
  }
  if (viol > kVertexTol) {
    char buf[48];
    std::snprintf(buf, sizeof buf, "%.3g", viol);
    Fail(MapError::kEmptyPolytope, vat,
         tag + " region is empty or inconsistent: a vertex violates it by " + buf);
  }
  return seq;
}

}  // namespace

ModeSequenceMap ParseMap(const std::uint8_t* data, std::size_t size) {
  const Header h = CheckHeader(data, size);
  // Counts are not trusted for allocation: every mode needs > 8 bytes, every sequence > 4 N.
  const std::size_t body = size - 4 - kHeaderSize;
  ModeSequenceMap map;
  map.n = static_cast<int>(h.n);
  map.m = static_cast<int>(h.m);
  map.horizon = static_cast<int>(h.N);
  Reader rd(data, size - 4);
  ReadMetadata(rd, h.n, h.m, &map);
  ReadModes(rd, h, body, &map);
  ReadCostAndTerminalSet(rd, h, &map);
  map.sequences.reserve(std::min<std::size_t>(h.nseq, body / (4 * static_cast<std::size_t>(h.N))));
  for (std::uint32_t k = 0; k < h.nseq; ++k) map.sequences.push_back(ReadSequence(rd, h, k));
  if (rd.pos() != size - 4) {
    Fail(MapError::kTrailingBytes, rd.pos(),
         std::to_string(size - 4 - rd.pos()) + " unexpected bytes before the checksum");
  }
  return map;
}

ModeSequenceMap LoadMap(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0)
    throw MapFileError(MapError::kIo, 0,
                       "map file " + path + " cannot be opened (" + std::strerror(errno) + ")");
  if (!S_ISREG(st.st_mode))
    throw MapFileError(MapError::kIo, 0, "map file " + path + " is not a regular file");
  if (static_cast<std::uint64_t>(st.st_size) > kMaxFileSize)
    throw MapFileError(MapError::kTooLarge, 0,
                       "map file " + path + " has " + std::to_string(st.st_size) +
                           " bytes, more than the limit of 1 GiB");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw MapFileError(MapError::kIo, 0, "map file " + path + " cannot be opened");
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(st.st_size));
  in.read(reinterpret_cast<char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (in.gcount() != static_cast<std::streamsize>(bytes.size()) || in.peek() != EOF)
    throw MapFileError(MapError::kIo, 0, "map file " + path + " changed while it was read");
  try {
    return ParseMap(bytes.data(), bytes.size());
  } catch (const MapFileError& e) {
    throw MapFileError(e.error(), e.offset(), path + ": " + e.what());
  }
}

}  // namespace modemap
