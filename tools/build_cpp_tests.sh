#!/usr/bin/env bash
# Configure and build the C++ tests (tests/cpp, gtest; the programs and the library with them) in
# build/ctest, Release, without the Python module. Incremental: a no-op when nothing changed.
# tools/test.sh runs it as part of the set-up (tools/setup.sh --tests), so that the suite's time
# is the tests' own; tests/test_core_ctest.py runs it again (after a C++ edit) and then ctest.
#   tools/build_cpp_tests.sh            (MODEMAP_JOBS: parallel jobs, default 2)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${MODEMAP_CTEST_BUILD:-$PWD/build/ctest}
mkdir -p "$(dirname "$BUILD")"
if [ ! -f "$BUILD/CMakeCache.txt" ]; then
  cmake -S . -B "$BUILD" -DMODEMAP_BUILD_TESTS=ON -DMODEMAP_BUILD_PYTHON=OFF \
    -DCMAKE_BUILD_TYPE=Release > "$BUILD.configure.log" 2>&1 \
    || { tail -40 "$BUILD.configure.log" >&2; exit 1; }
fi
cmake --build "$BUILD" -j "${MODEMAP_JOBS:-2}"
