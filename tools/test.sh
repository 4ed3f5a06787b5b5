#!/usr/bin/env bash
# The whole test suite: set-up if needed, then pytest (which also runs the C++ tests through ctest).
set -euo pipefail
cd "$(dirname "$0")/.."
tools/setup.sh --tests
exec .venv/bin/python -m pytest -q "$@"
