// The binary map file (docs/map-format.md, format versions 1 and 2): loader and in-memory map.
#pragma once

#include <Eigen/Dense>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "modemap/hull_distance.hpp"

namespace modemap {

/// The H-polytope {x | A x <= b}.
struct Polytope {
  Eigen::MatrixXd A;
  Eigen::VectorXd b;

  int dim() const { return static_cast<int>(A.cols()); }
  int rows() const { return static_cast<int>(A.rows()); }
  /// True when A x <= b + tol row by row. Precondition: x.size() == dim().
  bool Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol = 1e-9) const;
};

/// One affine piece of the PWA system (1): x+ = A x + B u + c on the polytope `domain` of (x, u).
struct Mode {
  std::string name;
  Eigen::MatrixXd A;  // n x n
  Eigen::MatrixXd B;  // n x m
  Eigen::VectorXd c;  // n
  Polytope domain;    // in R^{n+m}, variables (x, u)
};

/// One entry of the mode-sequence map: a mode sequence z (0-based mode indices, length N) with
/// the inner approximation of its feasible set X_f^z and the region's vertices. Halfspace form:
/// the region is {x | region.A x <= region.b}. Vertex form (format version 2, region with 0
/// rows): the region is conv(vertices).
struct StoredSequence {
  std::vector<int> modes;
  Polytope region;           // 0 x n in vertex form
  Eigen::MatrixXd vertices;  // count x n, count >= 1

  bool vertex_form() const { return region.rows() == 0; }
  /// Halfspace form: region.A x <= region.b + tol row by row; vertex form: the Euclidean
  /// distance from x to conv(vertices) <= tol (NearestInHull as a membership query; `ws` is
  /// resized if it is smaller than the vertex count, else no allocation).
  /// Precondition: x.size() == vertices.cols().
  bool Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol, HullWorkspace& ws) const;
  /// Same with a workspace of its own (allocates in vertex form).
  bool Contains(const Eigen::Ref<const Eigen::VectorXd>& x, double tol = 1e-9) const;
};

/// Everything a map file holds. Mode 1 of the paper is modes[0].
struct ModeSequenceMap {
  int n = 0;        // state dimension
  int m = 0;        // input dimension
  int horizon = 0;  // N
  std::string metadata_json;
  double sampling_period_s = 0.0;  // metadata "sampling_period_s" in [1e-6, 10] s; 0 if absent
  /// A parametric map (metadata "parameters", docs/parametric.md): the stored state is
  /// (x, theta) with the n_theta parameters last, theta in [theta_lower, theta_upper]; 0 and
  /// empty for a fixed map.
  int n_theta = 0;
  std::vector<std::string> parameter_names;
  Eigen::VectorXd theta_lower, theta_upper, theta_nominal;
  std::vector<Mode> modes;
  Eigen::MatrixXd Q, R, P, K;  // cost (2a), DARE solution, LQR gain u = K x
  Polytope terminal_set;       // X_g
  std::vector<StoredSequence> sequences;

  int n_modes() const { return static_cast<int>(modes.size()); }
};

/// Why a map file was refused (the message table is MapErrorMessage()).
enum class MapError {
  kIo = 1,         // the file cannot be opened or read
  kTruncated,      // fewer bytes than a field needs, or fewer than the header says
  kTrailingBytes,  // more bytes than the header says, or bytes left before the checksum
  kMagic,          // wrong magic
  kVersion,        // unsupported format version
  kChecksum,       // CRC-32 mismatch
  kDimensions,     // a matrix/polytope whose size differs from the one implied by n, m, N
  kNonFinite,      // NaN or Inf
  kModeIndex,      // a sequence uses a mode index >= n_modes
  kEmptyPolytope,  // a polytope with no rows (a region: in version 1), a region without
                   // vertices or violated by one
  kMetadata,       // invalid UTF-8, not a JSON object, or breaks the metadata rules
  kMagnitude,      // a number above 1e12 in magnitude
  kReserved,       // flags or reserved not zero
  kCost,           // Q or P not symmetric PSD, R not symmetric PD
  kTooLarge,       // over a documented size or work limit
};

/// A short, fixed description of each MapError value ("wrong magic", ...).
const char* MapErrorMessage(MapError error);

/// Thrown by the loader. what() reads "map file invalid at byte 1234: <details>" or
/// "map file truncated: ...", like the Python reader's MapFileError.
class MapFileError : public std::runtime_error {
 public:
  MapFileError(MapError error, std::size_t offset, const std::string& message)
      : std::runtime_error(message), error_(error), offset_(offset) {}
  MapError error() const { return error_; }
  /// Byte offset of the offending field (0 when the whole file is at fault).
  std::size_t offset() const { return offset_; }

 private:
  MapError error_;
  std::size_t offset_;
};

/// CRC-32 exactly as zlib.crc32 (IEEE 802.3, reflected 0xEDB88320, init/xorout 0xFFFFFFFF).
std::uint32_t Crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc = 0);

/// Parses and validates a map held in memory (docs/map-format.md, "Validation").
/// @throws MapFileError naming the reason and the byte offset for any malformed input.
ModeSequenceMap ParseMap(const std::uint8_t* data, std::size_t size);

/// Reads and validates the file at `path`.
/// @throws MapFileError (also for I/O errors, MapError::kIo); the message starts with the path.
ModeSequenceMap LoadMap(const std::string& path);

}  // namespace modemap
