#!/usr/bin/env bash
# Fetch the OSQP 0.6 and DAQP C sources from their pinned PyPI sdists (sha256-checked, never
# committed) and build static, position-independent libraries into .cache/deps/install.
# Idempotent; a no-op when done. The work is cmake/modemap_deps.cmake, the same code the CMake build
# runs by itself when no such prefix exists (pip install .); CMake uses this prefix when it is
# current (MODEMAP_DEPS_PREFIX overrides).
set -euo pipefail
cd "$(dirname "$0")/.."
CACHE=$PWD/.cache/deps
exec cmake -DPREFIX="$CACHE/install" -DWORK="$CACHE" -DDOWNLOAD_DIRS="$CACHE" \
  -DJOBS="${MODEMAP_JOBS:-2}" -P cmake/modemap_deps.cmake
