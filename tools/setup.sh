#!/usr/bin/env bash
# Install everything modemap needs on a fresh Debian 12 machine (as root), idempotently:
# Debian packages, the virtual environment .venv with the project installed (editable), and the
# C dependencies built from their PyPI sdists (tools/build_deps.sh). Fast when already done.
#   tools/setup.sh [--tests]     (--tests: also build the C++ tests, tools/build_cpp_tests.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
log() { echo "[setup] $*" >&2; }

APT_PACKAGES=(build-essential cmake pkg-config libeigen3-dev liblcm-dev liblcm-bin libglib2.0-dev
              libgtest-dev iproute2 python3-venv python3-dev curl nlohmann-json3-dev
              clang libclang-rt-14-dev clang-format)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    log "missing Debian packages: ${missing[*]}; run this script as root (or install them)"; exit 1
  fi
  log "installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating virtual environment .venv"
  "$PY" -m venv .venv
fi
VPY=$ROOT/.venv/bin/python
# Exactly the versions the suite was run with (tools/constraints.txt; refresh: tools/refresh_pins.sh),
# also in any isolated build environment pip makes from here on.
PINS=$ROOT/tools/constraints.txt
export PIP_CONSTRAINT=$PINS
stamp=.venv/.modemap-deps
want=$(cat pyproject.toml tools/requirements-dev.txt "$PINS" | sha256sum | cut -c1-16)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing the pinned Python dependencies (tools/constraints.txt)"
  "$VPY" -m pip install -q -c "$PINS" --upgrade pip >/dev/null
  "$VPY" -m pip install -q -c "$PINS" -r tools/requirements-dev.txt
  # atheris (the Python fuzz target, tools/fuzz.py): optional, a wheel from PyPI.
  "$VPY" -m pip install -q -c "$PINS" atheris >/dev/null 2>&1 \
    || log "atheris not installable: tools/fuzz.py python is unavailable"
  bad=$("$VPY" - "$PINS" <<'PYEOF'
import sys
from importlib import metadata
want = {}
for line in open(sys.argv[1]):
    line = line.split("#")[0].strip()
    if "==" in line:
        name, version = line.split("==", 1)
        want[name.strip().lower().replace("_", "-")] = version.strip()
have = {d.metadata["Name"].lower().replace("_", "-"): d.version for d in metadata.distributions()}
print(" ".join(f"{n}=={v} (installed: {have[n]})" for n, v in sorted(want.items())
               if n in have and have[n] != v and n != "atheris"))
PYEOF
)
  if [ -n "$bad" ]; then log "installed versions differ from tools/constraints.txt: $bad"; exit 1; fi
  echo "$want" > "$stamp"
fi

if [ -x tools/build_deps.sh ]; then
  tools/build_deps.sh
fi

# Editable install (re-run when the C++ sources or the build description change, or a Python
# module is added or removed: the editable finder knows the files it was installed with).
src_hash=$( (cat pyproject.toml CMakeLists.txt; find cpp lcm_types cmake -type f \( -name '*.cpp' -o -name '*.hpp' -o -name '*.h' -o -name '*.lcm' -o -name 'CMakeLists.txt' -o -name '*.cmake' -o -name '*.in' \) -print0 2>/dev/null | sort -z | xargs -0 -r cat; find python maps -type f \( -name '*.py' -o -name '*.modemap' \) | sort) | sha256sum | cut -c1-16)
istamp=.venv/.modemap-install
if [ "$(cat "$istamp" 2>/dev/null)" != "$src_hash" ] || ! "$VPY" -c "import modemap" 2>/dev/null; then
  log "building and installing modemap (editable)"
  "$VPY" -m pip install -q --no-build-isolation --no-deps -e . >/dev/null
  echo "$src_hash" > "$istamp"
fi
# --tests (tools/test.sh): the C++ tests' build too, so that the suite's time is the tests' own
if [ "${1:-}" = "--tests" ]; then
  log "building the C++ tests (build/ctest)"
  mkdir -p build
  MODEMAP_JOBS=${MODEMAP_JOBS:-2} tools/build_cpp_tests.sh > build/ctest.build.log 2>&1 \
    || { tail -40 build/ctest.build.log >&2; log "the C++ tests do not build"; exit 1; }
fi
log "ready: $ROOT/.venv/bin/modemap"
